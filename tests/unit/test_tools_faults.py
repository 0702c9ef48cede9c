"""tools.faults and tools.soak without processes: the cells, the options they give sim-vehicle,
the figures read back from a run's files, the table and picture; the world's perception
stall; the soak's mission copy."""

from __future__ import annotations

import csv
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from companion.mission import load
from companion.wire.codec import Codec
from companion.wire.link import position_target_local_ned
from sim_vehicle.cli import WorldLog, WorldRunner, build_vehicles, parse_args
from sim_vehicle.faults import Window, stalled
from sim_vehicle.live_world import LiveWorld
from tests import MISSIONS
from tools import faults
from tools.soak import soak_mission

DEFAULT = MISSIONS / "default.toml"


def test_a_window_holds_its_start_and_not_its_end():
    w = Window(10.0, 5.0)
    assert [w.contains(t) for t in (9.99, 10.0, 14.99, 15.0)] == [False, True, True, False]
    assert stalled((Window(1, 1), w), 12.0)
    assert not stalled((), 12.0)
    assert not stalled((Window(1, 1), w), 5.0)


def test_sim_vehicle_parses_the_stall_and_the_battery_flags():
    a = parse_args(["m.toml", "--perception-stall", "40:5", "--perception-stall", "90:1",
                    "--battery-drain-pct-s", "0"])
    assert a.perception_stall == [(40.0, 5.0), (90.0, 1.0)]
    vehicles = build_vehicles(load(DEFAULT), "px4", battery_drain_pct_s=a.battery_drain_pct_s)
    assert {v.limits.battery_drain_pct_s for v in vehicles} == {0.0}
    default = build_vehicles(load(DEFAULT), "px4")
    assert default[0].limits.battery_drain_pct_s > 0.0
    with pytest.raises(SystemExit):
        parse_args(["m.toml", "--battery-drain-pct-s", "-1"])


def test_a_perception_stall_sends_nothing_and_counts_what_it_held():
    mission = load(DEFAULT)
    world = LiveWorld(mission)
    # sendto is refused in this tier: a datagram that went out would fail the test.
    runner = WorldRunner(world, [1, 2, 3], WorldLog(None), lambda: np.zeros((3, 3)),
                         stalls=(Window(0.0, 5.0),))
    try:
        for k in range(20):
            runner.on_step(k * 0.1)
    finally:
        runner.sock.close()
    twin = LiveWorld(mission)  # the same world unstalled: what would have gone out
    due = sum(len(twin.step(k * 0.1, np.zeros((3, 3)))) for k in range(20))
    assert runner.sent == 0
    assert runner.stalled == due > 0


def test_cells_and_their_selection():
    names = [c.name for c in faults.all_cells()]
    assert len(names) == 9 + 5
    assert len(set(names)) == len(names)
    everything = faults.select(["px4", "ardupilot"], None)
    assert len(everything) == 28
    assert everything[:2] == [("px4", faults.all_cells()[0]), ("ardupilot", faults.all_cells()[0])]
    some = faults.select(["px4", "ardupilot"], ["px4/loss30-*", "restart"])
    assert {f"{a}/{c.name}" for a, c in some} == {
        "px4/loss30-delay0", "px4/loss30-delay100", "px4/loss30-delay300", "px4/restart",
        "ardupilot/restart"}
    with pytest.raises(ValueError, match="nope"):
        faults.select(["px4"], ["restart", "nope"])


def test_each_single_fault_becomes_its_sim_vehicle_option():
    by = {c.name: c for c in faults.all_cells()}
    assert faults.sim_options(by["drop3s"], 44.0) == ["--silent", "44:3"]
    assert faults.sim_options(by["stall5s"], 44.0) == ["--perception-stall", "44:5"]
    assert faults.sim_options(by["gps10s"], 44.0) == ["--gps-loss", "44:10"]
    assert faults.sim_options(by["corrupt1"], 44.0) == ["--corrupt", "0.01"]
    assert faults.sim_options(by["restart"], 44.0) == []
    assert (by["loss30-delay300"].loss, by["loss30-delay300"].delay_ms) == (0.3, 300.0)
    assert faults.armable_s("px4", None) < faults.armable_s("ardupilot", None)
    assert faults.armable_s("ardupilot", 2.0) == 2.0


def _setpoint(codec: Codec, north_m: float, east_m: float, down_m: float) -> bytes:
    return codec.encode(position_target_local_ned(0, 1, 1, north_m, east_m, down_m))


def _tlog(path: Path, frames: list[bytes]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        for k, frame in enumerate(frames):
            f.write(struct.pack(">Q", 1_700_000_000_000_000 + k) + frame)


def test_setpoints_outside_the_fence_are_counted_from_the_tlog(tmp_path):
    fence = load(DEFAULT).geofence
    codec = Codec(1, 191)
    inside = _setpoint(codec, 10.0, 0.0, -10.0)
    beyond = _setpoint(codec, fence.max_ne[0] + 1.0, 0.0, -10.0)
    too_high = _setpoint(codec, 10.0, 0.0, -(fence.max_alt_m + 5.0))
    heartbeat = codec.encode(codec.mav.heartbeat_encode(18, 8, 0, 0, 4))
    _tlog(tmp_path / "vehicle.tlog", [inside, heartbeat, beyond, inside, too_high])
    assert faults.setpoints_outside(tmp_path / "vehicle.tlog", fence) == (4, 2)
    # A tlog cut by a SIGKILL in the middle of a frame is read as far as it goes.
    data = (tmp_path / "vehicle.tlog").read_bytes()
    (tmp_path / "cut.tlog").write_bytes(data[:-5])
    assert faults.setpoints_outside(tmp_path / "cut.tlog", fence) == (3, 1)
    assert faults.setpoints_outside(tmp_path / "missing.tlog", fence) == (0, 0)


def _fake_run(run: Path) -> None:
    """A run as tools.fleet leaves it: summary, world log and each drone's logs (uav2 has an
    earlier run, set aside by a restart)."""
    mission = load(DEFAULT)
    drones = {d.id: {"reached_zone": d.id != "uav3", "time_to_zone_s": 50.0 + k,
                     "collisions": int(d.id == "uav1"), "exit_code": None}
              for k, d in enumerate(mission.drones)}
    drones["uav3"]["time_to_zone_s"] = None
    (run / "summary.json").parent.mkdir(parents=True, exist_ok=True)
    (run / "summary.json").write_text(json.dumps({"drones": drones, "timed_out": False}))
    world = [{"event": "header"},
             {"event": "vehicle_events", "drone": "uav1",
              "events": [[1.0, "armed"], [50.0, "failsafe offboard lost position"]]},
             {"event": "vehicle_events", "drone": "uav2", "events": [[60.0, "failsafe gps"]]},
             {"event": "end"}]
    (run / "world.jsonl").write_text("".join(json.dumps(r) + "\n" for r in world))
    codec = Codec(2, 191)
    for folder, kinds in ((run / "uav2" / "earlier-1", ["hold", "link_lost"]),
                          (run / "uav2", ["released", "no_admissible"]), (run / "uav1", [])):
        folder.mkdir(parents=True, exist_ok=True)
        records = [{"record": "event", "kind": k} for k in kinds] + [{"record": "end"}]
        (folder / "decisions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
        _tlog(folder / "vehicle.tlog", [_setpoint(codec, 10.0, 0.0, -10.0),
                                        _setpoint(codec, 1e4, 0.0, -10.0)])


def test_a_cell_is_measured_from_the_files_of_its_run(tmp_path):
    run = tmp_path / "px4" / "restart"
    _fake_run(run)
    m = faults.measure(load(DEFAULT), run, {"uav1": 0, "uav2": 3, "uav3": None}, False)
    assert m["reached"] == 2
    assert m["drones"] == 3
    assert m["collisions"] == 1
    assert m["fs_companion"] == 3  # hold, link_lost (the earlier run), released
    assert m["fs_autopilot"] == 2
    assert m["aborts"] == 2  # a non-zero exit and one still running
    assert m["exit_codes"] == "uav1:0 uav2:3 uav3:None"
    assert m["t_zone_max_s"] is None  # a drone never reached the zone
    assert (m["setpoints"], m["outside_fence"]) == (6, 3)
    assert faults.run_folders(run / "uav2") == [run / "uav2" / "earlier-1", run / "uav2"]


def test_the_tables_and_the_picture_cover_the_cells_found(tmp_path):
    rows = []
    for ap, cell in (("px4", "loss0-delay0"), ("ardupilot", "restart")):
        r = {"autopilot": ap, "cell": cell, "fault": cell, "drones": 3, "reached": 2,
             "collisions": 0, "fs_companion": 1, "fs_autopilot": 0, "aborts": 1,
             "exit_codes": "uav1:0 uav2:3 uav3:0", "t_zone_max_s": None, "setpoints": 10,
             "outside_fence": 0, "timed_out": False, "wall_s": 1.0}
        (tmp_path / ap / cell).mkdir(parents=True)
        (tmp_path / ap / cell / faults.RESULT_NAME).write_text(json.dumps(r))
        rows.append(r)
    found = faults.collect(tmp_path)
    assert [(r["autopilot"], r["cell"]) for r in found] == [
        ("px4", "loss0-delay0"), ("ardupilot", "restart")]
    faults.write_tables(tmp_path, found)
    faults.draw(tmp_path, found)
    with (tmp_path / "faults.csv").open() as f:
        assert [r["cell"] for r in csv.DictReader(f)] == ["loss0-delay0", "restart"]
    md = (tmp_path / "faults.md").read_text().splitlines()
    assert len(md) == 2 + 2
    assert "| 2/3 |" in md[2]
    assert "0 of 10" in md[3]
    assert (tmp_path / "faults.png").stat().st_size > 10_000


def test_the_command_line_refuses_unknown_cells_and_autopilots(capsys):
    assert faults.main([str(DEFAULT), "--out", "x", "--cells", "nope", "--list"]) == 2
    assert "nope" in capsys.readouterr().err
    assert faults.main([str(DEFAULT), "--out", "x", "--autopilot", "inav", "--list"]) == 2
    assert faults.main([str(DEFAULT), "--out", "x", "--cells", "gps*", "--list"]) == 0
    assert capsys.readouterr().out.splitlines() == ["px4/gps10s: 10 s GPS outage",
                                                    "ardupilot/gps10s: 10 s GPS outage"]


def test_the_soak_flies_a_copy_of_the_mission_that_returns_home(tmp_path):
    path = soak_mission(DEFAULT, tmp_path)
    assert path.parent == tmp_path
    m = load(path)
    assert m.companion.end_action == "return"
    original = load(DEFAULT)
    assert m.drones == original.drones
    assert m.fire == original.fire
    # A mission that already names an end action gets it replaced, not a second key.
    other = tmp_path / "other.toml"
    other.write_text(DEFAULT.read_text().replace("[companion]\n",
                                                 '[companion]\nend_action = "land"\n'))
    (tmp_path / "o").mkdir()
    assert load(soak_mission(other, tmp_path / "o")).companion.end_action == "return"
