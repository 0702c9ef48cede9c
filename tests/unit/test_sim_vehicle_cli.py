"""sim-vehicle's fault flags reach the server's Faults."""

from __future__ import annotations

import pytest

from sim_vehicle.cli import parse_args
from tests import MISSIONS


def test_fault_flags_parse():
    a = parse_args(["m.toml", "--silent", "3:2.5", "--gps-loss", "1:1", "--gps-loss", "9:0.5",
                    "--unacked-command", "400", "--loss", "0.1", "--corrupt", "0.01"])
    assert a.silent == (3.0, 2.5)
    assert a.gps_loss == [(1.0, 1.0), (9.0, 0.5)]
    assert a.unacked_command == [400]
    assert (a.loss, a.corrupt) == (0.1, 0.01)


@pytest.mark.parametrize("bad", ["3", "a:b", "-1:2", "1:0"])
def test_bad_window_is_a_usage_error(bad, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_args(["m.toml", "--silent", bad])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "START_S:DURATION_S" in err or "start must be" in err


def test_param_flag_sets_the_vehicles_parameters():
    from companion.mission import load
    from sim_vehicle.cli import build_vehicles

    a = parse_args(["m.toml", "--param", "COM_OF_LOSS_T=2.5", "--param", "COM_OBL_RC_ACT=4"])
    vehicles = build_vehicles(load(str(MISSIONS / "fig2.toml")), "px4", dict(a.param))
    assert [v.params["COM_OF_LOSS_T"] for v in vehicles] == [2.5, 2.5]
    assert vehicles[1].params["COM_OBL_RC_ACT"] == 4.0
    with pytest.raises(ValueError, match="NO_SUCH"):
        build_vehicles(load(str(MISSIONS / "fig2.toml")), "px4", {"NO_SUCH": 1.0})


def test_startup_flag_scales_the_vehicles_start_up(capsys):
    from companion.mission import load
    from sim_vehicle.cli import build_vehicles

    mission = load(str(MISSIONS / "fig2.toml"))
    assert parse_args(["m.toml"]).startup_s is None
    [real, _] = build_vehicles(mission, "ardupilot")
    assert real.startup.armable_s == pytest.approx(38.8)  # the real start-up by default
    a = parse_args(["m.toml", "--startup-s", "4"])
    [quick, _] = build_vehicles(mission, "ardupilot", startup_s=a.startup_s)
    assert quick.startup.armable_s == 4.0
    assert not quick.local_position_ok(3.0)
    assert quick.started(4.0)
    with pytest.raises(SystemExit):
        parse_args(["m.toml", "--startup-s", "-1"])
    assert "must be >= 0" in capsys.readouterr().err
