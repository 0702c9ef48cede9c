"""A tiny in-test autopilot on the pymavlink codec, and an in-memory pair with the Link.

Only what the link tests need: heartbeats, COMMAND_LONG -> COMMAND_ACK (with scripted drops
and refusals), modes, arming, a crude climb toward the streamed setpoint, origin replies.
Not the mock vehicle (sim_vehicle/server.py is); this one exists so the tests can script
faults precisely.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from companion.wire import link as L
from companion.wire.codec import Codec, SigningConfig, dialect


@dataclass
class Refusal:
    result: int
    text: str | None
    text_after_ack: bool = False


@dataclass
class FakeAutopilot:
    autopilot: L.Autopilot
    system_id: int = 1
    component_id: int = 1
    signing: SigningConfig | None = None
    heartbeats_on: bool = True
    drop_commands: int = 0
    refuse: dict[int, Refusal] = field(default_factory=dict)
    climb_rate_m_s: float = 3.0
    received: list[Any] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.codec = Codec(self.system_id, self.component_id, signing=self.signing)
        self.custom_mode = (
            L.px4_custom_mode(L.PX4_MAIN_POSCTL) if self.autopilot is L.Autopilot.PX4 else 0
        )
        self.armed = False
        self.down_m = 0.0
        self.target_down_m: float | None = None
        self._outbox: list[Any] = []
        self._next_hb_s = 0.0
        self._next_pos_s = 0.0
        self._last_s = 0.0

    # --------------------------------------------------------------- from companion
    def receive_bytes(self, data: bytes, now_s: float) -> None:
        for msg in self.codec.feed(data):
            self.received.append(msg)
            self._handle(msg, now_s)

    def commands(self, command: int | None = None) -> list[Any]:
        return [
            m for m in self.received
            if m.get_type() == "COMMAND_LONG" and (command is None or m.command == command)
        ]

    def _handle(self, msg: Any, now_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self.target_down_m = float(msg.z)
        elif mtype == "COMMAND_LONG":
            if self.drop_commands > 0:
                self.drop_commands -= 1
                return
            refusal = self.refuse.get(int(msg.command))
            if refusal is not None:
                if refusal.text is not None and not refusal.text_after_ack:
                    self.statustext(refusal.text)
                self._ack(msg, refusal.result)
                if refusal.text is not None and refusal.text_after_ack:
                    self.statustext(refusal.text)
                return
            self._execute(msg)
            self._ack(msg, L.MAV_RESULT_ACCEPTED)

    def _execute(self, msg: Any) -> None:
        cmd = int(msg.command)
        if cmd == L.MAV_CMD_DO_SET_MODE:
            if self.autopilot is L.Autopilot.PX4:
                self.custom_mode = L.px4_custom_mode(int(msg.param2), int(msg.param3))
            else:
                self.custom_mode = int(msg.param2)
        elif cmd == L.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
        elif cmd == L.MAV_CMD_NAV_TAKEOFF:
            self.target_down_m = -float(msg.param7)
        elif cmd == L.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == 49:
            self.send(dialect.MAVLink_gps_global_origin_message(
                int(38.5e7), int(-121.0e7), 150_000))

    def _ack(self, msg: Any, result: int) -> None:
        self.send(dialect.MAVLink_command_ack_message(
            int(msg.command), result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # ----------------------------------------------------------------- to companion
    def send(self, msg: Any) -> None:
        self._outbox.append(msg)

    def statustext(self, text: str, severity: int = 2) -> None:
        self.send(dialect.MAVLink_statustext_message(severity, text.encode()))

    def set_mode(self, custom_mode: int) -> None:
        """What a second client (a pilot, a ground station) would do."""
        self.custom_mode = custom_mode

    def step(self, now_s: float) -> bytes:
        dt, self._last_s = now_s - self._last_s, now_s
        flying_mode = L.decode_mode(self.autopilot, 1, self.custom_mode).is_external_control
        if self.armed and flying_mode and self.target_down_m is not None:
            err = self.target_down_m - self.down_m
            stepv = max(-self.climb_rate_m_s * dt, min(self.climb_rate_m_s * dt, err))
            self.down_m += stepv
        if self.heartbeats_on and now_s >= self._next_hb_s:
            self._next_hb_s = now_s + 1.0
            mav_autopilot = (L.MAV_AUTOPILOT_PX4 if self.autopilot is L.Autopilot.PX4
                             else L.MAV_AUTOPILOT_ARDUPILOTMEGA)
            base = L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                L.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            self.send(dialect.MAVLink_heartbeat_message(2, mav_autopilot, base, self.custom_mode,
                                                        4, 3))
        if now_s >= self._next_pos_s:
            self._next_pos_s = now_s + 0.1
            self.send(dialect.MAVLink_local_position_ned_message(
                int(now_s * 1000), 0.0, 0.0, self.down_m, 0.0, 0.0, 0.0))
        out = b"".join(self.codec.encode(m) for m in self._outbox)
        self._outbox.clear()
        return out


class Pair:
    """Companion (codec + Link) joined to a FakeAutopilot through bytes, stepped in time."""

    def __init__(
        self,
        fake: FakeAutopilot,
        config: L.LinkConfig | None = None,
        signing: SigningConfig | None = None,
    ) -> None:
        self.fake = fake
        self.config = config or L.LinkConfig(own_system_id=1, vehicle_system_id=1)
        self.codec = Codec(self.config.own_system_id, self.config.own_component_id,
                           signing=signing)
        self.link = L.Link(self.config)
        self.now_s = 0.0
        self.events: list[Any] = []
        self.sent: list[Any] = []
        self.planner_ok = False
        self.on_step: list[Any] = []
        self.listeners: list[Any] = []

    def step(self, dt_s: float = 0.05) -> None:
        self.now_s = round(self.now_s + dt_s, 9)
        now = self.now_s
        if self.planner_ok:
            self.link.planner_alive(now)
        for hook in self.on_step:
            hook(self)
        for msg in self.codec.feed(self.fake.step(now)):
            self.link.receive(msg, now)
        beat = self.link.heartbeat(now)
        for msg in [*self.link.poll(now), *([beat] if beat is not None else [])]:
            self.sent.append(msg)
            self.fake.receive_bytes(self.codec.encode(msg), now)
        for event in self.link.events():
            self.events.append(event)
            for listener in self.listeners:
                listener(event, now)

    def run(self, duration_s: float, dt_s: float = 0.05) -> None:
        end = self.now_s + duration_s
        while self.now_s < end - 1e-9:
            self.step(dt_s)

    def of_type(self, cls: type) -> list[Any]:
        return [e for e in self.events if isinstance(e, cls)]
