"""The decision logic of one drone, sans-I/O: when to decide, what to stream, when to end.

`Pilot` is driven by its owner (the app, a test, a replay) with the companion's clock:

    pilot.start(now_s, north_m, east_m)      bring-up done, hovering there
    pilot.on_perception(percept_or_rejection, now_s)
    pilot.on_position(north_m, east_m, down_m, now_s)   LOCAL_POSITION_NED
    pilot.set_link_up(up, now_s)
    pilot.poll(now_s) -> PilotDecision | None            at most one decision per call
    pilot.setpoint(now_s) -> PositionNed | None          what the stream sends now (None: nothing)
    pilot.freeze(now_s)                                  stop deciding, hold where the vehicle is

The flight's phases (bring-up, monitoring, the end, a release) are `companion.flight.Flight`'s;
the pilot only says when it holds (`holding`) and when it has settled (`settled`).

It reads no clock and does no I/O. Positions are in the vehicle's local NED frame; the mission's
geofence is in the mission frame, reached through `FrameMap`.

When a decision is taken. Decision 0 becomes due at `start`; decision k > 0 becomes due when
the vehicle is within `arrival_tolerance_m` (horizontal) of the current target cell, or when
`decision_period_s` has passed since decision k-1; after a hold action (an S1 exploration or a
greedy hold) only the period counts, because S1 costs one period of hover (docs/paper.md). A due
decision is taken on the first accepted observation *received at or after* the moment it
became due, so the observation is always taken from the new cell (as in the sweep engine).
No decision is taken while holding: perception stale (older than `stale_after_s` since its
receipt), the newest datagram invalid (until the next valid one), vehicle link down, or
control released to a pilot.

What the planner is given. `Observation.position` is the current *cell* (the last target,
after the geofence clamp; the hover point at start), not the measured position: the lattice
stays exact and the inputs are the sweep engine's. The measured position is logged beside it.
The uniforms are `companion.core.streams.planner_keys(seed, [0], n)[0, i]` at counters 0
(initial phase) and k + 1 (decision k, slots 0 and 1): episode 0 of the Monte-Carlo engine.

Settling. Before each planner step the pilot checks whether its own cell and every drone of its
view are within R_s of the observed front. After `settle_decisions` consecutive such checks it
stops deciding and holds over its cell (`settled`, since `settled_at_s`); the flight then
monitors for `monitor_s` and ends.

The safe variant (`[planner] variant = "safe"`, docs/safe-planner.md) runs
`companion.core.safe.safe_step` at batch 1 instead, on inputs built by `safe_inputs` (the one
construction the replay uses too): the datagram's `sigma_m` (else the mission's sigma), its
`drone_ids` (perceived drones without them are anonymous: treated as going first), the time
since the previous decision's observation, and each move's target tested against the
geofence through the frame map. It settles once it has held at its goal on the front for
`settle_decisions` decisions in the zone. Its record carries what it keeps (tracks, team,
spreading) and what it decided from (`safe`); jumps, decisions with no admissible move and a
front it cannot split are events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.core import (
    Action,
    Observation,
    PlannerState,
    all_in_zone,
    initial_state,
    step,
)
from companion.core.actions import UNIT_MOVES
from companion.core.planner import Decision
from companion.core.safe import (
    SafeDecision,
    SafeInputs,
    SafeParams,
    SafeState,
    initial_safe_state,
    safe_step,
)
from companion.core.safety import FALLBACK
from companion.core.streams import decision_uniforms, planner_keys, uniform
from companion.frames import LocalFrame, PositionNed
from companion.mission import Mission, safe_params
from companion.perception import Percept, Rejection

FloatArray = NDArray[np.float64]


class FrameMap:
    """Mission local frame <-> vehicle local frame, through geodetic coordinates.

    Identity when the mission is in local metres (no [frame] origin: its frame is the
    vehicle's) or when the vehicle's origin is unknown or the same point.
    """

    def __init__(self, mission_frame: LocalFrame | None, vehicle_frame: LocalFrame | None) -> None:
        self.mission_frame = mission_frame
        self.vehicle_frame = vehicle_frame
        same = (
            mission_frame is None or vehicle_frame is None
            or (mission_frame.origin.lat_deg, mission_frame.origin.lon_deg)
            == (vehicle_frame.origin.lat_deg, vehicle_frame.origin.lon_deg)
        )
        self.identity = same

    def to_vehicle(self, ne: Any) -> FloatArray:
        arr = np.asarray(ne, dtype=np.float64)
        if self.identity:
            return arr.copy()
        assert self.mission_frame is not None
        assert self.vehicle_frame is not None
        ll = self.mission_frame.ne_to_latlon(arr)
        return self.vehicle_frame.latlon_to_ne(ll[..., 0], ll[..., 1])

    def to_mission(self, ne: Any) -> FloatArray:
        arr = np.asarray(ne, dtype=np.float64)
        if self.identity:
            return arr.copy()
        assert self.mission_frame is not None
        assert self.vehicle_frame is not None
        ll = self.vehicle_frame.ne_to_latlon(arr)
        return self.mission_frame.latlon_to_ne(ll[..., 0], ll[..., 1])


@dataclass(frozen=True, slots=True)
class PilotDecision:
    """One planner decision and everything needed to replay it (see `record`)."""

    index: int  # k
    time_s: float
    trigger: str  # "start" | "arrived" | "period"
    due_s: float
    percept: Percept
    position: FloatArray  # (2,) the cell given to the planner, vehicle frame
    measured: tuple[float, float, float] | None
    u: FloatArray  # (2,)
    phase: int
    action: int
    q: FloatArray  # (5,)
    p0: float
    target_raw: FloatArray  # (2,) the planner's target
    target: FloatArray  # (2,) after the geofence clamp
    clamped: bool
    down_m: float
    in_zone: bool
    settled_count: int
    #: The safe variant's inputs, decision and state after it (``safe_record``); None: paper.
    safe: dict[str, Any] | None = None

    def record(self) -> dict[str, Any]:
        p = self.percept
        return {
            "record": "decision",
            "k": self.index,
            "time_s": self.time_s,
            "trigger": self.trigger,
            "due_s": self.due_s,
            "perception": {"seq": p.seq, "stamp_s": p.stamp_s,
                           "receive_time_s": p.receive_time_s},
            "observation": {
                "position": self.position,
                "obstacles": p.obstacles,
                "drones": p.drones,
                "front": p.front,
            },
            "measured_ned": self.measured,
            "u": self.u,
            "phase": self.phase,
            "action": Action(self.action).name,
            "action_index": self.action,
            "q": self.q,
            "p0": self.p0,
            "target_raw": self.target_raw,
            "target": self.target,
            "clamped": self.clamped,
            "down_m": self.down_m,
            "in_zone": self.in_zone,
            "settled_count": self.settled_count,
            **({} if self.safe is None else {"safe": self.safe}),
        }


@dataclass(frozen=True, slots=True)
class PilotEvent:
    time_s: float
    kind: str  # hold | resume | clamp | settled
    detail: str = ""


@dataclass(slots=True)
class PilotCounters:
    decisions: int = 0
    holds_stale: int = 0
    holds_invalid: int = 0
    holds_link: int = 0
    clamps: int = 0
    rejections: int = 0
    # The safe variant's: obstacle points that jumped, decisions with no admissible move,
    # decisions on a front that could not be split.
    track_jumps: int = 0
    no_admissible: int = 0
    front_collapsed: int = 0


def perception_sigma_m(mission: Mission, sigma_m: float | None) -> float:
    """The per-axis sigma that sizes the safe variant's margins: the datagram's ``sigma_m``
    when it sends one, else the mission's noise."""
    return math.sqrt(mission.noise.variance_m2) if sigma_m is None else sigma_m


def launch_blocker(mission: Mission, percept: Percept | None, north_m: float,
                   east_m: float) -> str | None:
    """The safe variant's take-off rule: why the vehicle standing at (north_m, east_m) (the
    percept's frame: the vehicle's) must not take off yet, or None.

    The climb is flown by the autopilot, straight up, before the planner decides anything:
    a walker that stands by the launch point, or can reach it during the climb, would be
    flown into. So every perceived obstacle must keep the safety layer's own clearance
    (collision radius, fixed margin, k sigma) plus the obstacles' reach over the climb
    (their speed bound times altitude over climb rate) from the launch point. No percept
    yet: nothing perceived, no hold (the flight holds on stale perception after the climb).
    The paper's variant takes off as it always did."""
    if mission.planner.variant != "safe" or percept is None or len(percept.obstacles) == 0:
        return None
    sp = safe_params(mission).safety
    climb_s = mission.altitude_m / mission.vehicle.max_climb_m_s
    need_m = (sp.collision_radius_m + sp.margin_m
              + sp.margin_sigmas * perception_sigma_m(mission, percept.sigma_m)
              + sp.obstacle_speed_m_s * climb_s)
    d = np.hypot(percept.obstacles[:, 0] - north_m, percept.obstacles[:, 1] - east_m)
    nearest = float(d.min())
    if nearest >= need_m:
        return None
    return (f"an obstacle {nearest:.1f} m from the launch point "
            f"(the climb needs {need_m:.1f} m clear)")


def safe_inputs(mission: Mission, drone_index: int, cell: FloatArray, obstacles: FloatArray,
                drones: FloatArray, drone_ids: tuple[int, ...] | None, sigma_m: float | None,
                dt_s: float, front: FloatArray, allowed: NDArray[np.bool_], lag_m: float = 0.0
                ) -> tuple[Observation, SafeInputs]:
    """One drone's safe-variant inputs at batch 1 (the pilot's and the replay's).

    The other drones take their team slots (mission order without this drone) by system id
    when the datagram names them; unnamed ones are anonymous. Without ``sigma_m`` the
    mission's noise sigma sizes the margins. ``lag_m``: how far the vehicle trails the cell
    (``SafeInputs.lag_m``).
    """
    me = mission.drones[drone_index]
    others = [d for i, d in enumerate(mission.drones) if i != drone_index]
    slot_of = {d.system_id: k for k, d in enumerate(others)}
    k_n = len(others)
    team = np.zeros((1, k_n, 2))
    seen = np.zeros((1, k_n), bool)
    anonymous = np.zeros((1, 0, 2))
    pts = drones.reshape(-1, 2)
    if drone_ids is None:
        anonymous = pts[None].copy()
    else:
        strangers = []
        for sysid, p in zip(drone_ids, pts, strict=True):
            k = slot_of.get(sysid)
            if k is None:  # not of this mission's team (or itself): still avoided
                strangers.append(p)
            else:
                team[0, k] = p
                seen[0, k] = True
        if strangers:
            anonymous = np.asarray(strangers, dtype=np.float64)[None]
    sigma = perception_sigma_m(mission, sigma_m)
    obs = Observation(
        position=cell[None, :].copy(),
        obstacles=obstacles.reshape(1, -1, 2),
        obstacle_mask=np.ones((1, obstacles.reshape(-1, 2).shape[0]), dtype=bool),
        drones=team, drone_mask=seen, front=front,
    )
    inputs = SafeInputs(
        sigma_m=np.array([sigma]), dt_s=np.array([dt_s]),
        right_of_way=np.array([[d.system_id < me.system_id for d in others]], dtype=bool),
        allowed=allowed.reshape(1, 5).copy(), anonymous=anonymous,
        anonymous_mask=np.ones(anonymous.shape[:2], dtype=bool),
        lag_m=np.array([lag_m]) if lag_m > 0.0 else None,
    )
    return obs, inputs


def safe_record(state: SafeState, dec: SafeDecision, sigma_m: float, dt_s: float,
                allowed: NDArray[np.bool_], lag_m: float = 0.0) -> dict[str, Any]:
    """What a safe decision adds to its log record: its inputs besides the observation, what
    the safety layer decided, and the state it keeps (each agent's row 0). ``lag_m`` only
    when there was one: logs from before it was an input replay as they were."""
    t = state.tracks
    live = t.active[:, 0]
    tm = state.team
    lag = {"lag_m": lag_m} if lag_m > 0.0 else {}
    return {
        "sigma_m": sigma_m, "dt_s": dt_s, "allowed": allowed.reshape(5).tolist(), **lag,
        "proposal": int(dec.proposal[0]), "how": int(dec.how[0]),
        "slack_m": dec.slack_m[0].tolist(), "goal": dec.goal[0].tolist(),
        "at_goal": bool(dec.at_goal[0]), "jumps": int(dec.jumps[0]),
        "front_ok": bool(dec.front_ok[0]),
        "tracks": {
            "slot": np.flatnonzero(live).tolist(),
            "north_m": t.north_m[live, 0].tolist(), "east_m": t.east_m[live, 0].tolist(),
            "vel_north_m_s": t.vel_north_m_s[live, 0].tolist(),
            "vel_east_m_s": t.vel_east_m_s[live, 0].tolist(),
            "variance_m2": t.variance_m2[live, 0].tolist(),
            "doubt_m2": t.doubt_m2[live, 0].tolist(), "bias_m": t.bias_m[live, 0].tolist(),
            "count": t.count[live, 0].tolist(), "unseen_s": t.unseen_s[live, 0].tolist(),
        },
        "team": {"north_m": tm.north_m[:, 0].tolist(), "east_m": tm.east_m[:, 0].tolist(),
                 "variance_m2": tm.variance_m2[:, 0].tolist(),
                 "unseen_s": tm.unseen_s[:, 0].tolist(), "known": tm.known[:, 0].tolist()},
        "spreading": bool(state.spreading[0]), "at_goal_count": int(state.at_goal[0]),
        "settle_goal": state.goal[0].tolist(),
        "follow": [int(state.follow.heading[0]), int(state.follow.sense[0]),
                   float(state.follow.hit_m[0])],
        **_cleared_record(state),
    }


def _cleared_record(state: SafeState) -> dict[str, Any]:
    """The clear views kept (``[safe] complete_view``), oldest first; nothing without them."""
    if state.cleared_north_m.shape[0] == 0:
        return {}
    c = state.cleared_north_m.shape[0]
    order = (int(state.cleared_next[0]) + np.arange(c)) % c
    kept = order[~np.isnan(state.cleared_radius_m[order, 0])]
    return {"cleared": {"north_m": state.cleared_north_m[kept, 0].tolist(),
                        "east_m": state.cleared_east_m[kept, 0].tolist(),
                        "clear_m": state.cleared_radius_m[kept, 0].tolist()}}


@dataclass(slots=True)
class _Hold:
    reasons: set[str] = field(default_factory=set)
    at: tuple[float, float] | None = None
    since_s: float | None = None  # when the current hold began (its reasons may change)


class Pilot:
    """See the module docstring."""

    def __init__(self, mission: Mission, drone_id: str, frame_map: FrameMap | None = None) -> None:
        self.mission = mission
        self.drone_id = drone_id
        self.drone_index = mission.drone_index(drone_id)
        self.frame_map = frame_map or FrameMap(None, None)
        self.params = mission.planner
        self.companion = mission.companion
        self.key = planner_keys(mission.seed, [0], len(mission.drones))[0, self.drone_index]
        self.down_m = -mission.altitude_m
        self.settled = False
        self.settled_at_s: float | None = None
        self.frozen = False
        self.counters = PilotCounters()
        self.variant = mission.variant
        self.safe_params: SafeParams | None = (
            safe_params(mission) if self.variant == "safe" else None)
        self.safe_state: SafeState | None = None
        self._last_percept_s: float | None = None  # receive time of the last decision's
        self.state: PlannerState | None = None
        self.cell: FloatArray | None = None  # current target cell (vehicle frame)
        self.k = 0
        self.settled_count = 0
        self.start_record: dict[str, Any] | None = None
        self._events: list[PilotEvent] = []
        self._hold = _Hold()
        self._due_s: float | None = None
        self._due_trigger = "start"
        self._last_decision_s: float | None = None
        self._last_action = int(Action.HOLD)
        self._latest: Percept | None = None
        self._invalid = False
        self._link_up = True
        self._measured: tuple[float, float, float] | None = None

    # ---------------------------------------------------------------- owner feeds
    def start(self, now_s: float, north_m: float, east_m: float) -> None:
        """Bring-up is done and the vehicle hovers at (north_m, east_m): the first cell."""
        cell = np.array([north_m, east_m], dtype=np.float64)
        u0 = uniform(np.asarray([self.key]), 0)
        self.state = initial_state(self.params, cell[None, :], u0)
        if self.safe_params is not None:
            self.safe_state = initial_safe_state(self.params, self.safe_params, cell[None, :],
                                                 u0, len(self.mission.drones) - 1)
        self.cell = cell
        self._due_s = now_s
        self._due_trigger = "start"
        self.start_record = {
            "record": "start",
            "time_s": now_s,
            "mission": self.mission.name,
            "seed": self.mission.seed,
            "drone_id": self.drone_id,
            "drone_index": self.drone_index,
            "n_drones": len(self.mission.drones),
            "key": int(self.key),
            "initial_position": cell,
            "initial_u": float(u0[0]),
            "initial_phase": int(self.state.phase[0]),
            "down_m": self.down_m,
            "frame_identity": self.frame_map.identity,
            # A log without it is a paper log (the only variant before the safe one).
            "variant": self.variant,
            # The noise model the planner took (a sensor's errors are drawn anew each scan,
            # whatever the mission's world says; companion.sources.compose).
            "noise_model": self.mission.noise.model,
        }

    def on_perception(self, item: Percept | Rejection, now_s: float) -> None:
        if isinstance(item, Rejection):
            if item.reason != "seq":  # a late or replayed datagram is dropped, not alarming
                self.counters.rejections += 1
                self._invalid = True
            return
        self._latest = item
        self._invalid = False

    def on_position(self, north_m: float, east_m: float, down_m: float, now_s: float) -> None:
        self._measured = (north_m, east_m, down_m)

    def set_link_up(self, up: bool, now_s: float) -> None:
        self._link_up = up

    def freeze(self, now_s: float) -> None:
        """Stop deciding (the flight ends): hold where the vehicle is now."""
        if self.frozen:
            return
        self._freeze_hold(now_s)
        self.frozen = True

    def events(self) -> list[PilotEvent]:
        out, self._events = self._events, []
        return out

    # ---------------------------------------------------------------- queries
    @property
    def guarding(self) -> bool:
        """Whether a settled pilot goes on deciding: the safe variant's does, so that its
        safety layer still moves it out of the way of what closes in while it watches the
        fire (the paper's planner has no such layer: settled, it hovers over its cell)."""
        return self.safe_params is not None

    @property
    def holding(self) -> bool:
        return bool(self._hold.reasons)

    @property
    def hold_reasons(self) -> frozenset[str]:
        return frozenset(self._hold.reasons)

    @property
    def hold_since_s(self) -> float | None:
        """When the current hold began, one reason after another (None: not holding): what
        `[companion] abort_after_s` is measured from."""
        return self._hold.since_s if self._hold.reasons else None

    def fresh(self, now_s: float) -> bool:
        p = self._latest
        # Stale from stale_after_s on (not just after it): the deadline `next_deadline_s`
        # names is then the moment the hold begins.
        return p is not None and now_s < p.receive_time_s + self.companion.stale_after_s

    def setpoint(self, now_s: float) -> PositionNed | None:
        """The position the stream sends now (vehicle frame), or None for nothing."""
        if self.cell is None:
            return None  # not started
        if self._hold.at is not None:
            n, e = self._hold.at
        else:
            n, e = float(self.cell[0]), float(self.cell[1])
        return PositionNed(n, e, self.down_m)

    @property
    def link_up(self) -> bool:
        return self._link_up

    def next_deadline_s(self) -> float | None:
        """When `poll` may next have something to do without new input; None: only on
        input. Never a time at which `poll` would change nothing (a deadline left in the past
        would make its owner spin): a stale hold ends only with a new datagram, a due
        decision waits for one, and any hold ends only on input."""
        if self.state is None or (self.settled and not self.guarding) or self.frozen:
            return None
        times = []
        p = self._latest
        if p is not None and "stale" not in self._hold.reasons:
            times.append(p.receive_time_s + self.companion.stale_after_s)
        if self._last_decision_s is not None and self._due_s is None and not self.holding:
            times.append(self._last_decision_s + self.mission.decision_period_s)
        return min(times) if times else None

    # ---------------------------------------------------------------- poll
    def poll(self, now_s: float) -> PilotDecision | None:
        if self.state is None or (self.settled and not self.guarding) or self.frozen:
            return None
        self._update_hold(now_s)
        if self.holding:
            return None
        if self._due_s is None:
            self._check_due(now_s)
        p = self._latest
        if self._due_s is None or p is None or p.receive_time_s < self._due_s:
            return None
        return self._decide(now_s, p)

    # ---------------------------------------------------------------- internals
    def _update_hold(self, now_s: float) -> None:
        want: set[str] = set()
        if not self.fresh(now_s):
            want.add("stale")
        if self._invalid:
            want.add("invalid")
        if not self._link_up:
            want.add("link")
        new = want - self._hold.reasons
        gone = self._hold.reasons - want
        if new:
            if not self._hold.reasons:
                self._freeze_hold(now_s)
                self._hold.since_s = now_s
            for reason in sorted(new):
                if reason == "stale":
                    self.counters.holds_stale += 1
                elif reason == "invalid":
                    self.counters.holds_invalid += 1
                else:
                    self.counters.holds_link += 1
                self._emit(now_s, "hold", reason)
        self._hold.reasons = want
        if gone and not want:
            self._hold.at = None
            # The next decision waits for an observation received after the hold ended.
            self._due_s = now_s
            self._due_trigger = "resume"
            self._emit(now_s, "resume", ",".join(sorted(gone)))

    def _freeze_hold(self, now_s: float) -> None:
        """Hold where the vehicle is now (horizontally), else at the current cell; a vehicle
        blown or flown outside the geofence holds at the nearest point inside it instead."""
        if self._measured is not None:
            at = np.array([self._measured[0], self._measured[1]])
        elif self.cell is not None:
            at = self.cell
        else:
            return
        point, clamped = self._clamp(at)
        if clamped:
            self.counters.clamps += 1
            self._emit(now_s, "clamp", f"hold {at.tolist()} clamped to {point.tolist()}")
        self._hold.at = (float(point[0]), float(point[1]))

    def _check_due(self, now_s: float) -> None:
        last = self._last_decision_s
        assert last is not None
        assert self.cell is not None
        if now_s >= last + self.mission.decision_period_s:
            self._due_s, self._due_trigger = now_s, "period"
            return
        if self._last_action == Action.HOLD:
            return  # S1 (or a greedy hold) costs one period of hover
        if self._at_cell():
            self._due_s, self._due_trigger = now_s, "arrived"

    def _at_cell(self) -> bool:
        """The measured position is within `arrival_tolerance_m` of the cell (horizontal)."""
        m, cell = self._measured, self.cell
        return m is not None and cell is not None and math.hypot(
            m[0] - cell[0], m[1] - cell[1]) <= self.companion.arrival_tolerance_m

    def position_matters(self) -> bool:
        """Whether `poll` now could act on the measured position: an arrival is watched for
        (a move, no decision due yet) and the vehicle is there. Nothing else in `poll` waits
        on a position (a hold takes the position when it begins, on a deadline or an input),
        so the owner need not poll on every position (docs: companion.onboard)."""
        if self.state is None or (self.settled and not self.guarding) or self.frozen:
            return False
        if self.holding or self._due_s is not None or self._last_action == Action.HOLD:
            return False
        return self._at_cell()

    def _in_zone(self, p: Percept, cell: FloatArray) -> bool:
        pts = np.concatenate([cell[None, :], p.drones.reshape(-1, 2)], axis=0)[None]
        return bool(all_in_zone(pts, p.front, self.mission.fire.safety_margin_m)[0])

    def _decide(self, now_s: float, p: Percept) -> PilotDecision | None:
        assert self.state is not None
        assert self.cell is not None
        cell = self.cell
        in_zone = self._in_zone(p, cell)
        self.settled_count = self.settled_count + 1 if in_zone else 0
        due_s, trigger = self._due_s, self._due_trigger
        assert due_s is not None
        self._due_s = None
        self._last_decision_s = now_s
        if self.safe_params is not None:
            return self._decide_safe(now_s, p, cell, in_zone, due_s, trigger)
        if self.settled_count >= self.companion.settle_decisions:
            self.settled = True
            self.settled_at_s = now_s
            self._emit(now_s, "settled", f"after {self.settled_count} decisions in the zone")
            return None
        obs = Observation(
            position=cell[None, :],
            obstacles=p.obstacles.reshape(1, -1, 2),
            obstacle_mask=np.ones((1, p.obstacles.shape[0]), dtype=bool),
            drones=p.drones.reshape(1, -1, 2),
            drone_mask=np.ones((1, p.drones.shape[0]), dtype=bool),
            front=p.front,
        )
        keys = np.asarray([self.key])
        u = decision_uniforms(keys, self.k)
        self.state, dec = step(self.params, self.state, obs, u)
        return self._flown(now_s, p, cell, in_zone, due_s, trigger, u[0], dec)

    def _flown(self, now_s: float, p: Percept, cell: FloatArray, in_zone: bool, due_s: float,
               trigger: str, u: FloatArray, dec: Decision | SafeDecision,
               safe: dict[str, Any] | None = None) -> PilotDecision:
        """The decision as flown, either variant's: its target clamped into the geofence
        (the safe variant's only when no move was inside it: the widest was flown), the
        record, and the pilot moved on to it."""
        raw = dec.target[0].copy()
        target, clamped = self._clamp(raw)
        if clamped:
            self.counters.clamps += 1
            self._emit(now_s, "clamp", f"target {raw.tolist()} clamped to {target.tolist()}")
        decision = PilotDecision(
            index=self.k, time_s=now_s, trigger=trigger, due_s=due_s, percept=p,
            position=cell.copy(), measured=self._measured, u=u, phase=int(dec.phase[0]),
            action=int(dec.action[0]), q=dec.q[0], p0=float(dec.p0[0]), target_raw=raw,
            target=target, clamped=clamped, down_m=self.down_m, in_zone=in_zone,
            settled_count=self.settled_count, safe=safe,
        )
        self.k += 1
        self.counters.decisions += 1
        self.cell = target
        self._last_action = decision.action  # a hold costs a period; a move ends on arrival
        return decision

    def _decide_safe(self, now_s: float, p: Percept, cell: FloatArray, in_zone: bool,
                     due_s: float, trigger: str) -> PilotDecision | None:
        """A decision of the safe variant; it settles once held at its goal long enough."""
        assert self.safe_state is not None
        assert self.safe_params is not None
        held = int(self.safe_state.at_goal[0])
        if (not self.settled and in_zone and self.safe_state.spreading[0]
                and held >= self.companion.settle_decisions):
            self.settled = True
            self.settled_at_s = now_s
            self._emit(now_s, "settled", f"held at its goal for {held} decisions")
            return None
        period = self.mission.decision_period_s
        dt = period if self._last_percept_s is None else max(
            p.receive_time_s - self._last_percept_s, 1e-3)
        allowed = self.allowed_moves(cell)
        m = self._measured
        lag = 0.0 if m is None else math.hypot(m[0] - cell[0], m[1] - cell[1])
        obs, inputs = safe_inputs(self.mission, self.drone_index, cell, p.obstacles, p.drones,
                                  p.drone_ids, p.sigma_m, dt, p.front, allowed, lag)
        u = decision_uniforms(np.asarray([self.key]), self.k)
        self.safe_state, dec = safe_step(self.params, self.safe_params, self.safe_state, obs,
                                         inputs, u)
        self._last_percept_s = p.receive_time_s
        if dec.jumps[0]:
            self.counters.track_jumps += int(dec.jumps[0])
            self._emit(now_s, "track_jump",
                       f"{int(dec.jumps[0])} obstacle point(s) moved faster than "
                       f"{self.mission.obstacles.max_speed_m_s:g} m/s allows")
        if dec.how[0] == FALLBACK:
            self.counters.no_admissible += 1
            self._emit(now_s, "no_admissible_move",
                       f"widest move {Action(int(dec.action[0])).name}, slack "
                       f"{float(dec.slack_m[0].max()):.2f} m")
        if not dec.front_ok[0]:
            self.counters.front_collapsed += 1
            self._emit(now_s, "front_collapsed", "no stretch of front to take: holding")
        record = safe_record(self.safe_state, dec, float(inputs.sigma_m[0]), dt, allowed, lag)
        return self._flown(now_s, p, cell, in_zone, due_s, trigger, u[0], dec, record)

    def allowed_moves(self, cell: FloatArray) -> NDArray[np.bool_]:
        """(5,) each action's target from ``cell`` inside the geofence (in the mission frame,
        through the frame map: in the vehicle's frame the fence need not be a box)."""
        targets = cell[None, :] + self.mission.step_m * UNIT_MOVES
        fence = self.mission.geofence
        ne = self.frame_map.to_mission(targets)
        return np.array([fence.contains(float(n), float(e)) for n, e in ne], dtype=bool)

    def _clamp(self, target: FloatArray) -> tuple[FloatArray, bool]:
        fence = self.mission.geofence
        in_mission = self.frame_map.to_mission(target)
        n, e = float(in_mission[0]), float(in_mission[1])
        if fence.contains(n, e):
            return target.copy(), False
        cn, ce = fence.clamp(n, e)
        return self.frame_map.to_vehicle(np.array([cn, ce])), True

    def _emit(self, now_s: float, kind: str, detail: str = "") -> None:
        self._events.append(PilotEvent(now_s, kind, detail))
