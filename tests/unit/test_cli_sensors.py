"""`companion run` / `companion doctor` perception flags: what combines, what is refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.cli import main, perception_args


def test_datagram_only_is_as_before() -> None:
    assert perception_args(None, None, None) == (None, None)
    assert perception_args(["udpin:127.0.0.1:15540"], None, None) == (
        "udpin:127.0.0.1:15540", None)


def test_sensors_with_a_fire_file_and_a_team(tmp_path: Path) -> None:
    fire = tmp_path / "p.geojson"
    fire.write_text("{}")
    url, sensors = perception_args(["sensors"], "udpin:0.0.0.0:14560", str(fire))
    assert url is None
    assert sensors.team_url == "udpin:0.0.0.0:14560"
    assert sensors.fire_path == fire
    assert not sensors.datagram
    url, sensors = perception_args(["sensors", "udpin:127.0.0.1:1"], None, None)
    assert url == "udpin:127.0.0.1:1"
    assert sensors.datagram


@pytest.mark.parametrize(("values", "team", "fire", "match"), [
    (["sensors"], None, None, "needs a fire front"),
    (None, "udpin:0.0.0.0:1", None, "need --perception sensors"),
    (["udpin:127.0.0.1:1", "udpin:127.0.0.1:2"], None, None, "one datagram URL"),
    (["sensors"], None, "/nonexistent/p.geojson", "no such file"),
])
def test_refused_combinations(values: list[str] | None, team: str | None, fire: str | None,
                              match: str) -> None:
    with pytest.raises(ValueError, match=match):
        perception_args(values, team, fire)


def test_doctor_bad_arguments_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["doctor", "--connect", "udpin:127.0.0.1:1", "--drone", "uav1"]) == 2
    assert "--drone needs --mission" in capsys.readouterr().err
    assert main(["doctor", "--connect", "udpin:127.0.0.1:1", "--mission",
                 "missions/default.toml", "--drone", "nobody"]) == 2
