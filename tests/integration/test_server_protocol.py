"""The mock's MAVLink protocol, seen by a bare MAVLink 2 client over loopback sockets.

One behaviour per test: commands (COMMAND_INT like COMMAND_LONG, unknown commands, rejections
explained), the SET_MODE message, body-frame setpoints, the mission, time sync, parameter and
message-request protocols, and a clean TCP shutdown. PX4 is reached over UDP, ArduPilot over
TCP, as their SITLs are; every socket binds port 0 and each test closes what it opens.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import struct
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import CopterMode, Personality, Px4Mode, Vehicle, px4_mode

pytestmark = pytest.mark.integration

SPEED = 4.0
GCS_SYSTEM, GCS_COMPONENT = 255, 190
UNKNOWN_COMMAND = 4242  # no MAV_CMD has this id
NOT_STREAMED = mavlink.MAVLINK_MSG_ID_SCALED_IMU  # a real message the mock never builds
BOTH = pytest.mark.parametrize("personality", [Personality.PX4, Personality.ARDUPILOT])

# POSITION_TARGET_TYPEMASK bits ("ignore").
def _px4(vehicle: Vehicle) -> bool:
    return vehicle.personality is Personality.PX4


IGNORE_POSITION = 0b0000_0000_0111
IGNORE_ACCEL = 0b0001_1100_0000
IGNORE_YAW = 0b0100_0000_0000
IGNORE_YAW_RATE = 0b1000_0000_0000
POSITION_AND_YAW = 0b1001_1111_1000


class Client:
    """A bare ground station (system 255, component 190) with pymavlink's codec.

    Every decoded message is kept in ``log`` in arrival order; ``expect`` waits for the first
    one of a kind (and predicate) at or after a log position, so a test can ask for "the next
    HEARTBEAT after this ACK" or for a reply and its ACK in either order.
    """

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self.mav.robust_parsing = True
        self.log: list[Any] = []
        self.bad = 0
        self.eof = asyncio.Event()
        self.target = 1  # the vehicle's system id
        self._sock: socket.socket | None = None
        self._address: tuple[str, int] | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task[None] | None = None

    def _feed(self, data: bytes) -> None:
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                self.bad += 1
            else:
                self.log.append(msg)

    def _poll(self) -> None:
        if self._sock is None:
            return  # TCP: the reader task feeds the log
        while True:
            try:
                data = self._sock.recv(65536)
            except BlockingIOError:
                return
            self._feed(data)

    async def _read_tcp(self, reader: asyncio.StreamReader) -> None:
        while data := await reader.read(65536):
            self._feed(data)
        self.eof.set()

    def send(self, msg: Any) -> None:
        data = msg.pack(self.mav)
        if self._writer is not None:
            self._writer.write(data)
        else:
            assert self._sock is not None
            assert self._address is not None
            self._sock.sendto(data, self._address)

    def command_long(self, command: int, *params: float) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.send(mavlink.MAVLink_command_long_message(self.target, 1, command, 0, *p))

    def command_int(self, command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0,
                    p4: float = 0.0, x: int = 0, y: int = 0, z: float = 0.0) -> None:
        self.send(mavlink.MAVLink_command_int_message(
            self.target, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, command, 0, 0,
            p1, p2, p3, p4, x, y, z))

    def mark(self) -> int:
        """The log position after everything received so far."""
        self._poll()
        return len(self.log)

    def after(self, msg: Any) -> int:
        return next(i for i, m in enumerate(self.log) if m is msg) + 1

    def seen(self, kind: str, since: int = 0) -> list[Any]:
        self._poll()
        return [m for m in self.log[since:] if m.get_type() == kind]

    async def expect(self, kind: str, predicate: Callable[[Any], bool] = lambda _m: True, *,
                     since: int = 0, timeout_s: float = 3.0) -> Any:
        async with asyncio.timeout(timeout_s):
            checked = since
            while True:
                self._poll()
                for msg in self.log[checked:]:
                    if msg.get_type() == kind and predicate(msg):
                        return msg
                checked = max(checked, len(self.log))
                await asyncio.sleep(0.005)

    async def ack(self, command: int, *, since: int = 0) -> Any:
        return await self.expect("COMMAND_ACK", lambda m: m.command == command, since=since)


@contextlib.asynccontextmanager
async def connect(server: MockVehicleServer, index: int = 0) -> AsyncIterator[Client]:
    """PX4: UDP from port 0 (a first frame makes us a peer); ArduPilot: a TCP connection."""
    client = Client()
    client.target = server.vehicles[index].system_id
    host, port = server.address(index)
    try:
        if _px4(server.vehicles[index]):
            client._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            client._sock.bind(("127.0.0.1", 0))
            client._sock.setblocking(False)
            client._address = (host, port)
            client.send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        else:
            reader, client._writer = await asyncio.open_connection(host, port)
            client._reader_task = asyncio.create_task(client._read_tcp(reader))
        await client.expect("HEARTBEAT")  # streaming to us
        yield client
    finally:
        if client._reader_task is not None:
            client._reader_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await client._reader_task
        if client._writer is not None:
            client._writer.close()
            with contextlib.suppress(ConnectionError):
                await client._writer.wait_closed()
        if client._sock is not None:
            client._sock.close()


async def _wait(server: MockVehicleServer, predicate: Callable[[], bool], timeout_s: float) -> None:
    """Wait for predicate, checked after every physics step through the server's step hook."""
    done = asyncio.Event()

    def hook(_now_s: float) -> None:
        if predicate():
            done.set()

    server.add_step_hook(hook)
    try:
        async with asyncio.timeout(timeout_s):
            await done.wait()
    finally:
        server.remove_step_hook(hook)


def _text(msg: Any) -> str:
    text = msg.text
    return text.decode("utf-8", "replace") if isinstance(text, bytes) else str(text)


def _param_name(msg: Any) -> str:
    raw = msg.param_id
    raw = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return raw.split("\x00", 1)[0]


def _for_client(msg: Any) -> bool:
    return (msg.target_system, msg.target_component) == (GCS_SYSTEM, GCS_COMPONENT)


# ---------------------------------------------------------------------- commands
@BOTH
@pytest.mark.asyncio
async def test_command_int_is_handled_like_command_long(personality: Personality) -> None:
    """DO_SET_MODE, NAV_TAKEOFF (altitude from z) and NAV_LAND as COMMAND_INT: acked, acted."""
    vehicle = Vehicle(personality, startup_s=0.0)
    px4 = _px4(vehicle)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server, \
            connect(server) as client:
        # PX4: Position mode (main 3); ArduPilot: GUIDED (4).
        client.command_int(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                           3 if px4 else 4, 0)
        ack = await client.ack(mavlink.MAV_CMD_DO_SET_MODE)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert _for_client(ack)
        expected = Px4Mode.POSCTL if px4 else CopterMode.GUIDED
        assert vehicle.mode == expected
        heartbeat = await client.expect("HEARTBEAT", since=client.after(ack))
        assert heartbeat.custom_mode == expected

        client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert (await client.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)).result == 0
        # NAV_TAKEOFF's altitude is param7, z in COMMAND_INT (PX4: AMSL; ArduPilot: above home).
        up_m = 4.0 + (vehicle.home_geodetic().alt_amsl_m if px4 else 0.0)
        client.command_int(mavlink.MAV_CMD_NAV_TAKEOFF, z=up_m)
        ack = await client.ack(mavlink.MAV_CMD_NAV_TAKEOFF)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert vehicle.takeoff_alt_m == pytest.approx(4.0, abs=0.01)
        await _wait(server, lambda: vehicle.altitude_m > 1.0, 10.0)

        client.command_int(mavlink.MAV_CMD_NAV_LAND)
        ack = await client.ack(mavlink.MAV_CMD_NAV_LAND)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert vehicle.mode == (Px4Mode.AUTO_LAND if px4 else CopterMode.LAND)


@BOTH
@pytest.mark.asyncio
async def test_unknown_command_is_unsupported_as_long_and_as_int(
        personality: Personality) -> None:
    vehicles = [Vehicle(personality, startup_s=0.0)]
    async with MockVehicleServer(vehicles, ports=0, speed=SPEED) as server, \
            connect(server) as client:
        start = client.mark()
        client.command_long(UNKNOWN_COMMAND, 1, 2, 3)
        long_ack = await client.ack(UNKNOWN_COMMAND, since=start)
        client.command_int(UNKNOWN_COMMAND, 1, 2, 3)
        int_ack = await client.ack(UNKNOWN_COMMAND, since=client.after(long_ack))
        for ack in (long_ack, int_ack):
            assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
            assert _for_client(ack)
        # As on the real autopilots, no STATUSTEXT for a command the vehicle simply lacks.
        assert client.seen("STATUSTEXT", since=start) == []


@BOTH
@pytest.mark.asyncio
async def test_each_rejection_says_why_as_its_autopilot_does(personality: Personality) -> None:
    """SET_MESSAGE_INTERVAL denied, DO_SET_MODE / SET_MODE without the custom-mode flag and
    REQUEST_MESSAGE of a message the mock lacks: on ArduPilot each ACK has a STATUSTEXT saying
    why; PX4 sends none (it reports through its events protocol)."""
    vehicles = [Vehicle(personality, startup_s=0.0)]
    async with MockVehicleServer(vehicles, ports=0, speed=SPEED) as server, \
            connect(server) as client:
        cases = [
            (lambda: client.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, NOT_STREAMED, 1e5),
             mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED,
             f"Message interval: {NOT_STREAMED} not streamed"),
            (lambda: client.command_long(mavlink.MAV_CMD_DO_SET_MODE, 0, 4, 0),
             mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_UNSUPPORTED,
             "Set mode: only custom modes"),
            (lambda: client.send(mavlink.MAVLink_set_mode_message(1, 0, 4)),
             mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_RESULT_UNSUPPORTED,
             "Set mode: only custom modes"),
            (lambda: client.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, NOT_STREAMED),
             mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_UNSUPPORTED,
             f"Request message: {NOT_STREAMED} unsupported"),
        ]
        for send, command, result, text in cases:
            start = client.mark()
            send()
            ack = await client.ack(command, since=start)
            assert ack.result == result, text
            texts = [_text(m) for m in client.seen("STATUSTEXT", since=start)]
            if personality is Personality.PX4:
                assert texts == []
            else:
                assert text in texts


# ---------------------------------------------------------------------- modes
@BOTH
@pytest.mark.asyncio
async def test_set_mode_message_changes_the_mode_in_the_next_heartbeat(
        personality: Personality) -> None:
    """The SET_MODE message (not the command): PX4 custom_mode is main mode << 16 | sub mode
    << 24, ArduPilot's the Copter mode number; base_mode says custom mode, and armed."""
    no_auto_disarm = {"COM_DISARM_PRFLT": 0} if personality is Personality.PX4 else {
        "DISARM_DELAY": 0}
    vehicle = Vehicle(personality, startup_s=0.0, params=no_auto_disarm)
    if _px4(vehicle):
        first, second = px4_mode(3), px4_mode(4, 3)  # Position, then Hold (AUTO LOITER)
    else:
        first, second = int(CopterMode.GUIDED), int(CopterMode.LOITER)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server, \
            connect(server) as client:
        client.send(mavlink.MAVLink_set_mode_message(1, custom, first))
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id.
        ack = await client.ack(mavlink.MAVLINK_MSG_ID_SET_MODE)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        heartbeat = await client.expect("HEARTBEAT", since=client.after(ack))
        assert heartbeat.custom_mode == first
        assert heartbeat.base_mode & custom
        assert not heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED

        client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert (await client.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)).result == 0
        since = client.mark()
        client.send(mavlink.MAVLink_set_mode_message(1, custom, second))
        ack = await client.ack(mavlink.MAVLINK_MSG_ID_SET_MODE, since=since)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        heartbeat = await client.expect("HEARTBEAT", since=client.after(ack))
        assert heartbeat.custom_mode == second
        assert heartbeat.base_mode & custom
        assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if _px4(vehicle):
            assert (heartbeat.custom_mode >> 16 & 0xFF, heartbeat.custom_mode >> 24) == (4, 3)
            assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        assert vehicle.mode == second


# ---------------------------------------------------------------------- setpoints
@pytest.mark.asyncio
async def test_body_ned_velocity_is_rotated_by_yaw_and_ignore_bits_hold() -> None:
    """PX4 facing east: a BODY_NED forward velocity flies east. Ignored fields carry values
    that would show if they were used (a position 100 m off, a yaw back to north)."""
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    east = math.pi / 2
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server, \
            connect(server) as client:

        def hover_facing_east() -> None:
            client.send(mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_AND_YAW, 0.0, 0.0, -5.0,
                0, 0, 0, 0, 0, 0, east, 0))

        body_mask = IGNORE_POSITION | IGNORE_ACCEL | IGNORE_YAW
        body_forward = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_BODY_NED, body_mask, 100.0, 100.0, 100.0,
            2.0, 0.0, 0.0, 0, 0, 0, 0.0, 0.0)  # yaw 0 (north) ignored; yaw rate 0 used

        async def stream(send: Callable[[], None], duration_s: float) -> None:
            end_s = server.now_s() + duration_s
            while server.now_s() < end_s:
                send()
                await asyncio.sleep(0.05 / SPEED)  # 20 Hz sim

        client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert (await client.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)).result == 0
        await stream(hover_facing_east, 1.3)
        client.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            6)
        assert (await client.ack(mavlink.MAV_CMD_DO_SET_MODE)).result == 0
        assert vehicle.mode == Px4Mode.OFFBOARD
        end_s = server.now_s() + 12.0
        while not (vehicle.altitude_m > 4.8 and abs(vehicle.state.yaw_rad - east) < 0.02
                   and math.hypot(vehicle.state.vn_m_s, vehicle.state.ve_m_s) < 0.05):
            assert server.now_s() < end_s, "never settled facing east"
            await stream(hover_facing_east, 0.2)

        n0, e0, d0 = server.true_position(0)
        since = client.mark()
        await stream(lambda: client.send(body_forward), 3.0)
        n1, e1, d1 = server.true_position(0)
        s = vehicle.state
        assert s.ve_m_s == pytest.approx(2.0, abs=0.1)  # forward = east
        assert abs(s.vn_m_s) < 0.1
        assert e1 - e0 > 4.0
        assert abs(n1 - n0) < 0.3
        assert abs(d1 - d0) < 0.3  # vz 0: the height holds; the ignored z = 100 does nothing
        assert s.yaw_rad == pytest.approx(east, abs=0.02)  # the ignored yaw 0 does nothing

        echo = client.seen("POSITION_TARGET_LOCAL_NED", since=since)[-1]  # 10 Hz sim stream
        # PX4 echoes its trajectory setpoint, every field filled (type_mask 0, as measured).
        assert echo.type_mask == 0
        assert echo.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED  # resolved to local NED
        yaw = s.yaw_rad  # held since the target came: it is the yaw it was rotated by
        assert (echo.vx, echo.vy, echo.vz) == (pytest.approx(2.0 * math.cos(yaw), abs=0.1),
                                               pytest.approx(2.0 * math.sin(yaw), abs=0.1),
                                               pytest.approx(0.0, abs=0.1))
        assert echo.yaw_rate == 0.0


# ---------------------------------------------------------------------- missions
@BOTH
@pytest.mark.asyncio
async def test_mission_request_list_answers_every_mission_type(personality: Personality) -> None:
    vehicle = Vehicle(personality, startup_s=0.0)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server, \
            connect(server) as client:
        # ArduPilot keeps home as mission item 0; fence and rally start empty on both.
        expected = {mavlink.MAV_MISSION_TYPE_MISSION: 0 if _px4(vehicle) else 1,
                    mavlink.MAV_MISSION_TYPE_FENCE: 0, mavlink.MAV_MISSION_TYPE_RALLY: 0}
        start = client.mark()
        for mission_type, count in expected.items():
            since = client.mark()
            client.send(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
            answer = await client.expect("MISSION_COUNT", since=since)
            assert (answer.mission_type, answer.count) == (mission_type, count)
            assert _for_client(answer)

        if not _px4(vehicle):
            since = client.mark()
            client.send(mavlink.MAVLink_mission_request_int_message(
                1, 1, 0, mavlink.MAV_MISSION_TYPE_MISSION))
            item = await client.expect("MISSION_ITEM_INT", since=since)
            home = vehicle.home_geodetic()
            assert item.seq == 0
            assert item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
            assert (item.x, item.y) == (int(home.lat_deg * 1e7), int(home.lon_deg * 1e7))

        # The download's closing ACK is taken without complaint.
        since = client.mark()
        client.send(mavlink.MAVLink_mission_ack_message(
            1, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION))
        client.send(mavlink.MAVLink_mission_request_list_message(
            1, 1, mavlink.MAV_MISSION_TYPE_FENCE))  # a marker after the ACK
        marker = await client.expect(
            "MISSION_COUNT", lambda m: m.mission_type == mavlink.MAV_MISSION_TYPE_FENCE,
            since=since)
        before_marker = client.log[start:client.after(marker)]
        assert not [m for m in before_marker if m.get_type() == "MISSION_ACK"]
        assert not [m for m in before_marker if m.get_type() == "STATUSTEXT"
                    and m.severity <= mavlink.MAV_SEVERITY_ERROR]
        counters = server.counters(0)
        assert (counters.malformed, counters.not_for_us, client.bad) == (0, 0, 0)


# ---------------------------------------------------------------------- time sync
@BOTH
@pytest.mark.asyncio
async def test_timesync_request_is_answered_and_an_answer_is_not(
        personality: Personality) -> None:
    vehicles = [Vehicle(personality, startup_s=0.0)]
    async with MockVehicleServer(vehicles, ports=0, speed=SPEED) as server, \
            connect(server) as client:
        ts1 = 1_234_567_890_123
        since = client.mark()
        client.send(mavlink.MAVLink_timesync_message(0, ts1))
        reply = await client.expect("TIMESYNC", since=since)
        assert reply.ts1 == ts1
        assert reply.tc1 != 0
        assert reply.tc1 == pytest.approx(server.now_s() * 1e9, abs=1e9)  # its clock, in ns

        # tc1 != 0 is itself an answer: not answered again. TIMESYNC is not streamed, so
        # any TIMESYNC before the next request's reply would be an answer to the answer.
        since = client.mark()
        client.send(mavlink.MAVLink_timesync_message(777, 42))
        client.send(mavlink.MAVLink_timesync_message(0, 43))
        reply = await client.expect("TIMESYNC", since=since)
        assert reply.ts1 == 43
        assert [m.ts1 for m in client.seen("TIMESYNC", since=since)] == [43]


# ---------------------------------------------------------------------- parameters
def _wire(vehicle: Vehicle, name: str, value: float) -> float:
    """A PARAM_SET value as the personality encodes it (PX4: integers bytewise)."""
    if _px4(vehicle) and vehicle.param_type(name) != mavlink.MAV_PARAM_TYPE_REAL32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def _value(vehicle: Vehicle, msg: Any) -> float:
    if _px4(vehicle) and msg.param_type != mavlink.MAV_PARAM_TYPE_REAL32:
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return msg.param_value


@BOTH
@pytest.mark.asyncio
async def test_parameter_read_set_and_list(personality: Personality) -> None:
    vehicle = Vehicle(personality, startup_s=0.0)
    names = sorted(vehicle.params)
    n = len(names)
    real_name = "COM_OF_LOSS_T" if _px4(vehicle) else "GUID_TIMEOUT"
    int_name = "COM_OBL_RC_ACT" if _px4(vehicle) else "FENCE_ACTION"
    # PX4 always reports a parameter's index; ArduPilot echoes the request's (-1 by name).
    by_name_index = names.index(real_name) if _px4(vehicle) else 65535
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server, \
            connect(server) as client:
        since = client.mark()
        client.send(mavlink.MAVLink_param_request_read_message(1, 1, real_name.encode(), -1))
        value = await client.expect("PARAM_VALUE", since=since)
        assert _param_name(value) == real_name
        assert value.param_value == pytest.approx(vehicle.params[real_name])
        assert (value.param_count, value.param_index) == (n, by_name_index)

        since = client.mark()
        client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 3))
        value = await client.expect("PARAM_VALUE", since=since)
        assert _param_name(value) == names[3]
        assert (value.param_count, value.param_index) == (n, 3)

        for name, new in ((real_name, 2.5), (int_name, 2)):
            since = client.mark()
            client.send(mavlink.MAVLink_param_set_message(
                1, 1, name.encode(), _wire(vehicle, name, new), int(vehicle.param_type(name))))
            value = await client.expect("PARAM_VALUE", since=since)
            assert _param_name(value) == name
            assert _value(vehicle, value) == pytest.approx(new)
            assert value.param_count == n
            assert vehicle.params[name] == new

        since = client.mark()
        client.send(mavlink.MAVLink_param_request_list_message(1, 1))
        await client.expect("PARAM_VALUE", lambda m: m.param_index == n - 1, since=since)
        listed = client.seen("PARAM_VALUE", since=since)
        assert sorted(_param_name(m) for m in listed) == names  # each exactly once
        assert sorted(m.param_index for m in listed) == list(range(n))
        assert {m.param_count for m in listed} == {n}
        assert _value(vehicle, next(m for m in listed if _param_name(m) == int_name)) == 2


@BOTH
@pytest.mark.asyncio
async def test_unknown_parameter_is_neither_answered_nor_created(
        personality: Personality) -> None:
    """Like the real autopilots: no PARAM_VALUE for an unknown read or set, nothing changes;
    PX4 says "[pm] unknown param" for a set, ArduPilot says nothing."""
    vehicle = Vehicle(personality, startup_s=0.0)
    before = dict(vehicle.params)
    marker = sorted(vehicle.params)[0]
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server, \
            connect(server) as client:
        since = client.mark()
        client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
        client.send(mavlink.MAVLink_param_set_message(
            1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
        client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 10_000))
        # Requests are handled in order: once the marker's answer is in, nothing else came.
        client.send(mavlink.MAVLink_param_request_read_message(1, 1, marker.encode(), -1))
        answer = await client.expect("PARAM_VALUE", since=since)
        assert _param_name(answer) == marker
        assert client.seen("PARAM_VALUE", since=since) == [answer]
        assert vehicle.params == before
        texts = [_text(m) for m in client.log[since:client.after(answer)]
                 if m.get_type() == "STATUSTEXT"]
        if _px4(vehicle):
            assert texts == ["[pm] unknown param: NO_SUCH_PARAM", "[pm] unknown param ID: 10000"]
        else:
            assert texts == []


# ---------------------------------------------------------------------- message requests
@BOTH
@pytest.mark.asyncio
async def test_request_message_answers_autopilot_version_and_home_position(
        personality: Personality) -> None:
    vehicle = Vehicle(personality, startup_s=0.0, system_id=3)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server, \
            connect(server) as client:
        # HOME_POSITION streams too: stop it, so what comes next answers the request.
        client.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                            mavlink.MAVLINK_MSG_ID_HOME_POSITION, -1)
        stopped = await client.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert stopped.result == mavlink.MAV_RESULT_ACCEPTED

        since = client.after(stopped)
        client.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        version = await client.expect("AUTOPILOT_VERSION", since=since)
        ack = await client.ack(mavlink.MAV_CMD_REQUEST_MESSAGE, since=since)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert _for_client(ack)
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        assert version.uid & 0xFF == 3
        assert version.flight_sw_version >> 24 == (1 if _px4(vehicle) else 4)

        since = client.after(ack)
        client.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        home = await client.expect("HOME_POSITION", since=since)
        ack = await client.ack(mavlink.MAV_CMD_REQUEST_MESSAGE, since=since)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        expected = vehicle.home_geodetic()
        assert (home.latitude, home.longitude) == (round(expected.lat_deg * 1e7),
                                                   round(expected.lon_deg * 1e7))
        assert len(client.seen("HOME_POSITION", since=since)) == 1


# ---------------------------------------------------------------------- shutdown
def _tcp_client_tasks() -> list[asyncio.Task[Any]]:
    return [t for t in asyncio.all_tasks() if not t.done()
            and getattr(t.get_coro(), "__qualname__", "") == "MockVehicleServer._tcp_client"]


@pytest.mark.asyncio
async def test_closing_the_server_ends_a_tcp_client_cleanly() -> None:
    """ArduPilot over TCP: closing with clients still connected (one served for a while, one
    that has only just connected) waits for their connections to end, so no task is left to
    be cancelled at loop shutdown (which logged a CancelledError traceback); nothing is
    logged, and the client reads EOF after the frames already sent."""
    loop = asyncio.get_running_loop()
    errors: list[dict[str, Any]] = []
    previous = loop.get_exception_handler()
    loop.set_exception_handler(lambda _loop, context: errors.append(context))
    try:
        server = MockVehicleServer([Vehicle(Personality.ARDUPILOT, startup_s=0.0)], ports=0,
                                   speed=SPEED)
        await server.start()
        try:
            async with connect(server) as client:
                await client.expect("HEARTBEAT", since=client.mark())
                _reader, late = await asyncio.open_connection(*server.address(0))
                try:
                    await server.close()
                    assert _tcp_client_tasks() == []  # close() waited for every connection
                    received = len(client.log)
                    async with asyncio.timeout(2.0):
                        await client.eof.wait()
                    assert len(client.log) >= received
                    assert client.bad == 0
                finally:
                    late.close()
                    with contextlib.suppress(ConnectionError):
                        await late.wait_closed()
        finally:
            await server.close()  # closing twice is harmless
        assert _tcp_client_tasks() == []
    finally:
        loop.set_exception_handler(previous)
    assert errors == []
