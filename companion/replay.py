"""Re-run the planner over one drone's mission log and confirm every decision.

For decision k the replay takes the observation the drone received (``perception.jsonl``,
matched by the datagram's seq), the cell the planner stood on (decision 0: the logged hover
cell; then the previous decision's target after the geofence clamp), and the draws of the
mission's planner stream for decision k (``companion.core.streams.decision_uniforms``); it runs
``companion.core.step`` from the initial state and compares phase, action, Q, p0 and target.
A safe-variant log (its start record says so) re-runs ``companion.core.safe.safe_step`` and
also compares what the variant keeps and decided from (``companion.pilot.safe_record``).

``open_log`` reads a log folder (``companion run --log``: ``decisions.jsonl``,
``perception.jsonl``, ``vehicle.tlog``) and the mission it names; ``replay`` re-runs it and
returns the first divergence; ``completeness`` says whether the log is cut (no ``end``
record, or a tlog that stops before it); ``flight_summary`` is what the tlog says of the
flight. Every unreadable file is a ``companion.log.LogError`` naming it. ``tools.replay`` is
the command line around these.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from companion.core import EXPLORE, Observation, initial_state, ring_segments, step
from companion.core.actions import UNIT_MOVES, Action
from companion.core.safe import initial_safe_state, safe_step
from companion.core.streams import decision_uniforms, planner_keys, uniform
from companion.log import (
    DECISIONS_NAME,
    FAILSAFE_EVENT_KINDS,
    PERCEPTION_NAME,
    TLOG_NAME,
    LogError,
    read_jsonl,
)
from companion.mission import Mission, load, safe_params, with_variant
from companion.pilot import safe_inputs, safe_record
from companion.sources.compose import with_noise_model
from companion.wire.codec import Codec, dialect


@dataclass(frozen=True, slots=True)
class FlownLog:
    """One drone's mission log, read: what the replay and the flight summary need."""

    logdir: Path
    mission: Mission
    mission_path: str
    drone_id: str
    #: False when the mission file now differs from the one the drone flew (its SHA-256 in
    #: the log): decisions may then diverge for that reason alone.
    mission_as_flown: bool
    decisions: list[dict[str, Any]]
    perception: list[dict[str, Any]]
    frames: list[tuple[float, Any]]


def open_log(logdir: Path, mission_path: str | Path | None = None) -> FlownLog:
    """Read ``logdir`` and the mission it names (or ``mission_path``).

    Raises LogError for a missing, cut or corrupt file, or a log that names no mission or
    drone; MissionError for a mission file that does not load.
    """
    meta_path = logdir / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    path = mission_path or meta.get("mission_path")
    drone_id = meta.get("drone_id")
    decisions = read_jsonl(logdir / DECISIONS_NAME)
    header = next((d for d in decisions if d.get("record") in ("start", "header")), {})
    path = path or header.get("mission_path")
    drone_id = drone_id or header.get("drone_id")
    if not path or not drone_id:
        raise LogError(f"{logdir}: the log names no mission or drone; pass --mission")
    mission = load(path)
    flown_sha = header.get("mission_sha256")
    as_flown = not flown_sha or hashlib.sha256(Path(path).read_bytes()).hexdigest() == flown_sha
    return FlownLog(
        logdir=logdir, mission=mission, mission_path=str(path), drone_id=str(drone_id),
        mission_as_flown=as_flown, decisions=decisions,
        perception=read_jsonl(logdir / PERCEPTION_NAME), frames=read_tlog(logdir / TLOG_NAME),
    )


@dataclass(frozen=True, slots=True)
class Divergence:
    k: int
    time_s: float
    field: str
    expected: Any
    got: Any


def _arr(x: Any, shape_tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x if x is not None else [], dtype=np.float64)
    return a.reshape((-1, *shape_tail)) if a.size else np.zeros((0, *shape_tail))


def _perception_by_seq(records: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """seq -> the observation fields as received (the raw datagram when it was logged)."""
    out: dict[int, dict[str, Any]] = {}
    for rec in records:
        doc = rec
        raw = rec.get("datagram", rec.get("raw"))
        if isinstance(raw, dict):
            doc = raw
        elif isinstance(raw, str):
            try:
                doc = json.loads(raw)
            except json.JSONDecodeError:
                continue  # a rejected datagram: it never fed a decision
        if not isinstance(doc, dict) or not isinstance(doc.get("seq"), int):
            continue
        if rec.get("accepted") is False:
            continue
        out.setdefault(doc["seq"], doc)
    return out


class _Start(NamedTuple):
    keys: np.ndarray
    by_seq: dict[int, dict[str, Any]]
    made: list[dict[str, Any]]
    start: dict[str, Any]
    u0: np.ndarray
    cell: np.ndarray


def _begin(mission: Mission, drone_id: str, decisions: list[dict[str, Any]],
           perception: list[dict[str, Any]]) -> _Start | tuple[int, Divergence | None]:
    """What both variants' replays start from: the planner key, the datagrams by seq, the
    decision records, the start record, the initial uniform and cell; or the result to return
    at once (no decision logged, or an initial uniform that is not the log's)."""
    index = mission.drone_index(drone_id)
    key = planner_keys(mission.seed, np.array([0]), len(mission.drones))[0, index]
    keys = np.asarray([key])
    made = [d for d in decisions if d.get("record", "decision") == "decision" and "k" in d]
    if not made:
        return 0, None
    start = next((d for d in decisions if d.get("record") == "start"), {})
    u0 = uniform(keys, 0)
    if "initial_u" in start and float(start["initial_u"]) != float(u0[0]):
        return 0, Divergence(0, math.nan, "initial_u", float(u0[0]), start["initial_u"])
    cell = _arr(start.get("initial_position", made[0]["observation"]["position"]), (2,))[0]
    return _Start(keys, _perception_by_seq(perception), made, start, u0, cell)


def _check_inputs(
    n: int, rec: dict[str, Any], cell: np.ndarray, by_seq: dict[int, dict[str, Any]],
) -> tuple[int, float, dict[str, Any]] | Divergence:
    """Decision record n's own checks before the planner runs: its number, its cell (the last
    target flown) and its datagram. Returns (k, time_s, datagram) or the divergence."""
    k, t = int(rec["k"]), float(rec.get("time_s", math.nan))
    if k != n:
        return Divergence(n, t, "k", n, k)
    logged_pos = _arr(rec["observation"]["position"], (2,))[0]
    if not np.array_equal(logged_pos, cell):
        return Divergence(k, t, "position", cell.tolist(), logged_pos.tolist())
    seq = rec.get("perception", {}).get("seq")
    doc = by_seq.get(seq) if seq is not None else None
    if doc is None:
        return Divergence(k, t, "perception", f"seq {seq} in perception.jsonl", "absent")
    return k, t, doc


def replay(mission: Mission, drone_id: str, decisions: list[dict[str, Any]],
           perception: list[dict[str, Any]]) -> tuple[int, Divergence | None]:
    """Re-run every decision. Returns (number checked, first divergence or None).

    The variant is the log's (its start record's ``variant``; a log without one is a paper
    log, from before there was another), not the mission file's: a file that now says
    "safe" still replays the paper flights logged under it.
    """
    start = next((d for d in decisions if d.get("record") == "start"), {})
    variant = start.get("variant", "paper")
    model = start.get("noise_model")
    if model in ("static", "per_step"):  # as flown (--perception sensors: per scan)
        mission = with_noise_model(mission, model)
    if variant == "safe":
        return _replay_safe(with_variant(mission, "safe"), drone_id, decisions, perception)
    if variant != "paper":
        return 0, Divergence(0, math.nan, "variant", "paper or safe", variant)
    mission = with_variant(mission, "paper")
    params = mission.planner
    begun = _begin(mission, drone_id, decisions, perception)
    if not isinstance(begun, _Start):
        return begun
    keys, by_seq, made, start, u0, cell = begun
    state = initial_state(params, cell[None, :], u0)
    if "initial_phase" in start and int(state.phase[0]) != int(start["initial_phase"]):
        return 0, Divergence(0, math.nan, "initial_phase", int(state.phase[0]),
                             start["initial_phase"])
    for n, rec in enumerate(made):
        checked = _check_inputs(n, rec, cell, by_seq)
        if isinstance(checked, Divergence):
            return n, checked
        k, t, doc = checked
        obstacles = _arr(doc["obstacles"], (2,))
        drones = _arr(doc["drones"], (2,))
        rings = [np.asarray(r, dtype=np.float64) for r in doc["front"]]
        obs = Observation(
            position=cell[None, :],
            obstacles=obstacles[None], obstacle_mask=np.ones((1, len(obstacles)), bool),
            drones=drones[None], drone_mask=np.ones((1, len(drones)), bool),
            front=ring_segments(rings),
        )
        u = decision_uniforms(keys, k)
        logged_u = np.asarray(rec.get("u", u[0]), dtype=np.float64)
        if not np.array_equal(logged_u, u[0]):
            return n, Divergence(k, t, "u", u[0].tolist(), logged_u.tolist())
        state, dec = step(params, state, obs, u)
        checks = [
            ("phase", int(dec.phase[0]), int(rec["phase"])),
            ("action", Action(int(dec.action[0])).name, str(rec["action"])),
            ("q", dec.q[0].tolist(), [float(x) for x in rec["q"]]),
            ("p0", float(dec.p0[0]), float(rec["p0"])),
            ("target_raw", dec.target[0].tolist(), [float(x) for x in rec["target_raw"]]),
        ]
        for name, expected, got in checks:
            if expected != got:
                return n, Divergence(k, t, name, expected, got)
        cell = _arr(rec["target"], (2,))[0]  # after the geofence clamp, as flown
    return len(made), None


def _replay_safe(mission: Mission, drone_id: str, decisions: list[dict[str, Any]],
                 perception: list[dict[str, Any]]) -> tuple[int, Divergence | None]:
    """The safe variant's replay: ``safe_step`` at batch 1 from its initial state, on the
    inputs ``companion.pilot.safe_inputs`` builds, compared decision by decision with the log,
    the state it keeps (tracks, team, spreading) included."""
    index = mission.drone_index(drone_id)
    params = mission.planner
    sp = safe_params(mission)
    begun = _begin(mission, drone_id, decisions, perception)
    if not isinstance(begun, _Start):
        return begun
    keys, by_seq, made, start, u0, cell = begun
    state = initial_safe_state(params, sp, cell[None, :], u0, len(mission.drones) - 1)
    identity = bool(start.get("frame_identity", True))
    fence = mission.geofence
    last_receive: float | None = None
    for n, rec in enumerate(made):
        checked = _check_inputs(n, rec, cell, by_seq)
        if isinstance(checked, Divergence):
            return n, checked
        k, t, doc = checked
        logged = rec.get("safe")
        if not isinstance(logged, dict):
            return n, Divergence(k, t, "safe", "a safe record", logged)
        receive = float(rec["perception"]["receive_time_s"])
        dt = mission.decision_period_s if last_receive is None else max(
            receive - last_receive, 1e-3)
        last_receive = receive
        if identity:  # the vehicle's frame is the mission's: the fence test is recomputed
            targets = cell[None, :] + mission.step_m * UNIT_MOVES
            allowed = np.array([fence.contains(float(a), float(b)) for a, b in targets])
        else:  # it needed the vehicle's origin, which the log does not hold: as logged
            allowed = np.asarray(logged["allowed"], dtype=bool)
        rings = [np.asarray(r, dtype=np.float64) for r in doc["front"]]
        ids = doc.get("drone_ids")
        lag = float(logged.get("lag_m", 0.0))  # the vehicle's, as measured then: an input
        obs, inputs = safe_inputs(
            mission, index, cell, _arr(doc["obstacles"], (2,)), _arr(doc["drones"], (2,)),
            None if ids is None else tuple(int(x) for x in ids), doc.get("sigma_m"), dt,
            ring_segments(rings), allowed, lag)
        u = decision_uniforms(keys, k)
        logged_u = np.asarray(rec.get("u", u[0]), dtype=np.float64)
        if not np.array_equal(logged_u, u[0]):
            return n, Divergence(k, t, "u", u[0].tolist(), logged_u.tolist())
        state, dec = safe_step(params, sp, state, obs, inputs, u)
        checks = [
            ("phase", int(dec.phase[0]), int(rec["phase"])),
            ("action", Action(int(dec.action[0])).name, str(rec["action"])),
            ("q", dec.q[0].tolist(), [float(x) for x in rec["q"]]),
            ("p0", float(dec.p0[0]), float(rec["p0"])),
            ("target_raw", dec.target[0].tolist(), [float(x) for x in rec["target_raw"]]),
        ]
        again = json.loads(json.dumps(
            safe_record(state, dec, float(inputs.sigma_m[0]), dt, allowed, lag),
            allow_nan=True))
        checks += [(f"safe.{name}", again[name], logged.get(name)) for name in again]
        for name, expected, got in checks:
            if expected != got:
                return n, Divergence(k, t, name, expected, got)
        cell = _arr(rec["target"], (2,))[0]  # after the geofence clamp, as flown
    return len(made), None


# --- the tlog ------------------------------------------------------------------------------


def read_tlog(path: Path) -> list[tuple[float, Any]]:
    """(unix time s, message) for every frame; LogError on a truncated or corrupt file."""
    if not path.exists():
        raise LogError(f"{path}: missing")
    data = path.read_bytes()
    codec = Codec(255, 190)
    out: list[tuple[float, Any]] = []
    pos = 0
    while pos < len(data):
        if len(data) - pos < 8 + 12:
            raise LogError(f"{path}: truncated at byte {pos} (a frame header is cut)")
        (t_us,) = struct.unpack_from(">Q", data, pos)
        start = pos + 8
        if data[start] != 0xFD:
            raise LogError(f"{path}: corrupt at byte {start} (no MAVLink 2 frame start)")
        length = data[start + 1]
        signed = data[start + 2] & 0x01
        end = start + 12 + length + (13 if signed else 0)
        if end > len(data):
            raise LogError(f"{path}: truncated at byte {pos} (the last frame is cut)")
        msgs = codec.feed(data[start:end])
        if len(msgs) != 1:
            raise LogError(f"{path}: corrupt frame at byte {start} (bad CRC or unknown id)")
        out.append((t_us * 1e-6, msgs[0]))
        pos = end
    return out


#: How much earlier than the decisions log's end record the tlog may stop (wall seconds):
#: the companion records the end, then closes the link within a few hundred milliseconds.
TLOG_END_SLACK_S = 2.0


def completeness(decisions: list[dict[str, Any]], frames: list[tuple[float, Any]],
                 logdir: Path) -> str | None:
    """Why the log is incomplete, or None. Every exit path of the companion writes an ``end``
    record last; the tlog, cut at a frame boundary, is caught by its last frame's time."""
    if not any(d.get("record") == "end" for d in decisions):
        return (f"{logdir}/decisions.jsonl ends without its end record: the log is cut, or "
                "the companion died before writing it")
    start = next((d for d in decisions if d.get("record") == "start"), None)
    end = next(d for d in reversed(decisions) if d.get("record") == "end")
    try:
        end_unix_s = (float(start["unix_time_s"]) + float(end["time_s"])
                      - float(start["time_s"])) if start is not None else None
    except (KeyError, TypeError, ValueError):
        end_unix_s = None
    if end_unix_s is not None and frames and frames[-1][0] < end_unix_s - TLOG_END_SLACK_S:
        return (f"{logdir}/vehicle.tlog stops {end_unix_s - frames[-1][0]:.1f} s before the "
                "mission's end record: the tlog is truncated")
    return None


def flight_summary(frames: list[tuple[float, Any]], decisions: list[dict[str, Any]],
                   vehicle_system_id: int,
                   companion_component_id: int = dialect.MAV_COMP_ID_ONBOARD_COMPUTER,
                   ) -> dict[str, Any]:
    # The vehicle's frames; the companion's own (same system, its component: its HEARTBEAT and
    # its STATUSTEXT to the ground station) are not the autopilot's.
    ours = [(t, m) for t, m in frames if m.get_srcSystem() == vehicle_system_id
            and m.get_srcComponent() != companion_component_id]
    times = [t for t, _ in frames]
    distance = 0.0
    last = None
    modes: list[tuple[float, int]] = []
    failsafe_texts = []
    for t, m in ours:
        kind = m.get_type()
        if kind == "LOCAL_POSITION_NED":
            p = np.array([m.x, m.y, m.z])
            if last is not None:
                distance += float(np.linalg.norm(p - last))
            last = p
        elif kind == "HEARTBEAT" and m.autopilot != dialect.MAV_AUTOPILOT_INVALID:
            if not modes or modes[-1][1] != m.custom_mode:
                modes.append((t, int(m.custom_mode)))
        elif kind == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            if m.severity <= 4 or "failsafe" in text.lower():  # WARNING or worse
                failsafe_texts.append(text.rstrip("\x00"))
    made = [d for d in decisions if "k" in d and "phase" in d]
    phases = Counter("S1" if d["phase"] == EXPLORE else "S2" for d in made)
    events = [d for d in decisions if d.get("record") == "event"]
    return {
        "duration_s": round(times[-1] - times[0], 3) if times else 0.0,
        "frames": len(frames),
        "distance_flown_m": round(distance, 2),
        "decisions": len(made),
        "decisions_by_phase": dict(phases),
        "mode_changes": max(0, len(modes) - 1),
        # The companion's failsafes, counted as tools.fleet counts them; the autopilot's own
        # warnings (STATUSTEXT WARNING or worse) beside them.
        "failsafes": sum(1 for e in events if e.get("kind") in FAILSAFE_EVENT_KINDS),
        "autopilot_warnings": len(failsafe_texts),
        "warnings": failsafe_texts[:10],
    }
