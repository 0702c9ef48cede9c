"""Mission files: a good one loads; each bad one gives one MissionError naming file:line: key."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from pyproj import Geod

from companion import cli
from companion.mission import MissionError, load
from tests import MISSIONS

POLYGON = "polygon = [[10.0, 0.0], [10.0, 10.0], [20.0, 10.0], [20.0, 0.0]]"
GOOD = """\
# A small mission for the loader's tests.
[mission]
name = "unit"
seed = 3
max_steps = 200
decision_period_s = 1.5
altitude_m = 12.0

[grid]
step_m = 1.0

[planner]
case = "II"
sensing_range_m = 2.5
alpha = 0.4
p0 = 0.25
T1 = 0.1
T2 = -0.1
dp = 0.02
weights = [1.0, 2.0, 3.0]

[noise]
variance_m2 = 2.0
model = "per_step"

[fire]
safety_margin_m = 2.0
polygon = [[10.0, 0.0], [10.0, 10.0], [20.0, 10.0], [20.0, 0.0]]

[obstacles]
clearance_m = 2.0
collision_radius_m = 1.0
points = [[5.0, 2.0], [5.0, 8.0]]

[[drones]]
id = "uav1"
start = [0.0, 2.0]
system_id = 1

[[drones]]
id = "uav2"
start = [0.0, 8.0]
system_id = 2
"""


def write(tmp_path: Path, text: str, name: str = "m.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def edit(old: str, new: str, occurrence: int = 1) -> str:
    """GOOD with the ``occurrence``-th ``old`` replaced by ``new``."""
    parts = GOOD.split(old)
    assert len(parts) > occurrence, f"{old!r} not found {occurrence} times"
    return old.join(parts[:occurrence]) + new + old.join(parts[occurrence:])


def line_of(text: str, marker: str, occurrence: int = 1) -> int:
    """1-based line of the ``occurrence``-th line containing ``marker``."""
    hits = [i for i, line in enumerate(text.splitlines(), 1) if marker in line]
    assert len(hits) >= occurrence, f"{marker!r} not in the text {occurrence} times"
    return hits[occurrence - 1]


def test_good_mission_loads(tmp_path: Path) -> None:
    m = load(write(tmp_path, GOOD))
    assert m.name == "unit"
    assert m.seed == 3
    assert m.max_steps == 200
    assert m.decision_period_s == 1.5
    assert m.altitude_m == 12.0
    assert m.step_m == 1.0
    assert m.origin is None
    assert m.frame is None
    pl = m.planner
    assert (pl.alpha, pl.p0, pl.dp, pl.t1_value, pl.t2_value) == (0.4, 0.25, 0.02, 0.1, -0.1)
    assert pl.step_m == 1.0
    rw = pl.reward
    assert (rw.case, rw.sensing_range_m, rw.weights) == ("II", 2.5, (1.0, 2.0, 3.0))
    assert (rw.safety_margin_m, rw.clearance_m, rw.rate_m) == (2.0, 2.0, 2.0)  # r_c = R_o
    assert rw.n_team == 2
    assert (m.noise.variance_m2, m.noise.model) == (2.0, "per_step")
    assert m.fire.rings == (((10.0, 0.0), (10.0, 10.0), (20.0, 10.0), (20.0, 0.0)),)
    assert m.fire.motion.kind == "static"
    assert m.fire_segments().shape == (4, 2, 2)
    assert m.obstacles.points == ((5.0, 2.0), (5.0, 8.0))
    assert (m.obstacles.clearance_m, m.obstacles.collision_radius_m) == (2.0, 1.0)
    assert [(d.id, d.start, d.system_id) for d in m.drones] == [
        ("uav1", (0.0, 2.0), 1),
        ("uav2", (0.0, 8.0), 2),
    ]
    assert m.drone("uav2").start == (0.0, 8.0)
    assert m.drone_index("uav2") == 1
    summary = m.summary()
    assert "\n" not in summary
    assert summary.startswith("unit: 2 drones")
    assert "case II" in summary


def test_defaults_follow_paper_notes(tmp_path: Path) -> None:
    text = """\
[mission]
name = "minimal"
[fire]
polygon = [[10.0, 0.0], [10.0, 10.0], [20.0, 10.0]]
[[drones]]
id = "a"
start = [0.0, 0.0]
"""
    m = load(write(tmp_path, text))
    pl = m.planner
    # docs/paper.md: alpha 0.5, p0 0.2, dp 0.05, T1 = 0.05 r, T2 = -0.05 r; R_o = R_s = 2 here.
    assert (pl.alpha, pl.p0, pl.dp) == (0.5, 0.2, 0.05)
    assert pl.t1_value == pytest.approx(0.05 * m.step_m)
    assert pl.t2_value == pytest.approx(-0.05 * m.step_m)
    assert pl.reward.case == "I"
    assert pl.reward.weights == (1.0, 1.0, 1.0)
    assert pl.reward.n_team == 1
    # Sensing range d_c = R_o, collision radius R_o / 2.
    assert pl.reward.sensing_range_m == m.obstacles.clearance_m
    assert m.obstacles.collision_radius_m == m.obstacles.clearance_m / 2
    assert m.noise.model == "static"
    assert m.drones[0].system_id == 1


def test_a_key_left_out_takes_its_dataclass_default(tmp_path: Path) -> None:
    import dataclasses

    from companion.core import PlannerParams, RewardParams
    from companion.mission import Companion, FireMotion, Noise, VehicleSpec, World

    minimal = """\
[mission]
name = "minimal"
[grid]
step_m = %s
[fire]
polygon = [[10.0, 0.0], [10.0, 10.0], [20.0, 10.0]]
[[drones]]
id = "a"
start = [0.0, 0.0]
"""
    m = load(write(tmp_path, minimal % "2.0"))
    defaults = {f.name: f.default for f in dataclasses.fields(Companion)
                if f.default is not dataclasses.MISSING}
    assert {k: getattr(m.companion, k) for k in defaults} == defaults
    assert m.vehicle == VehicleSpec()
    assert m.world == World()
    assert m.noise == Noise()
    assert m.fire.motion == FireMotion()
    planner, reward = PlannerParams(), RewardParams()
    assert (m.planner.alpha, m.planner.p0, m.planner.dp) == (planner.alpha, planner.p0, planner.dp)
    assert (m.fire.safety_margin_m, m.obstacles.clearance_m) == (
        reward.safety_margin_m, reward.clearance_m)
    # The arrival tolerance follows the grid: a quarter of a step, at most 0.5 m.
    assert m.companion.arrival_tolerance_m == 0.5
    assert load(write(tmp_path, minimal % "1.0")).companion.arrival_tolerance_m == 0.25
    assert Companion.default_arrival_tolerance_m(15.0) == 0.5


def test_geodetic_positions(tmp_path: Path) -> None:
    text = edit("[grid]", "[frame]\norigin = { lat_deg = 45.0, lon_deg = 6.0, alt_amsl_m = 500.0 }"
                "\n\n[grid]")
    text = text.replace('start = [0.0, 8.0]', "start_geo = [45.0001, 6.0]")
    m = load(write(tmp_path, text))
    assert m.origin is not None
    assert (m.origin.lat_deg, m.origin.lon_deg, m.origin.alt_amsl_m) == (45.0, 6.0, 500.0)
    north, east = m.drone("uav2").start
    # 0.0001 deg of latitude due north, measured on the WGS84 ellipsoid.
    _, _, dist = Geod(ellps="WGS84").inv(6.0, 45.0, 6.0, 45.0001)
    assert north == pytest.approx(dist, abs=1e-3)
    assert abs(east) < 1e-6
    assert "geodetic" in m.summary()


def test_several_rings(tmp_path: Path) -> None:
    two = ("polygon = [[[10.0, 0.0], [10.0, 10.0], [20.0, 10.0], [20.0, 0.0]], "
           "[[30.0, 0.0], [30.0, 5.0], [35.0, 5.0]]]")
    m = load(write(tmp_path, edit(POLYGON, two)))
    assert len(m.fire.rings) == 2
    assert m.fire_segments().shape == (4 + 3, 2, 2)


BAD = [
    # (id, old, new, occurrence, key, marker on the offending line, occurrence, reason)
    ("unknown key", "step_m = 1.0", 'step_m = 1.0\ncolour = "red"', 1,
     "grid.colour", "colour", 1, "unknown key"),
    ("unknown table", "[grid]", "[fires]\nsize = 3\n\n[grid]", 1,
     "fires", "[fires]", 1, "unknown key"),
    ("wrong type: string for number", "step_m = 1.0", 'step_m = "one"', 1,
     "grid.step_m", "step_m", 1, "expected a number"),
    ("wrong type: float for integer", "seed = 3", "seed = 3.5", 1,
     "mission.seed", "seed", 1, "expected an integer"),
    ("wrong type: number for bool", "points = [[5.0", "mobile = 1\npoints = [[5.0", 1,
     "obstacles.mobile", "mobile", 1, "true or false"),
    ("wrong choice", 'case = "II"', 'case = "III"', 1,
     "planner.case", "case", 1, "must be one of"),
    ("polygon with 2 points", "[10.0, 10.0], [20.0, 10.0], [20.0, 0.0]]", "[10.0, 10.0]]", 1,
     "fire.polygon", "polygon", 1, "at least 3"),
    ("closed polygon with 2 distinct points", "[10.0, 10.0], [20.0, 10.0], [20.0, 0.0]]",
     "[10.0, 10.0], [10.0, 0.0]]", 1, "fire.polygon", "polygon", 1, "at least 3"),
    ("self-intersecting polygon", "[10.0, 10.0], [20.0, 10.0], [20.0, 0.0]]",
     "[20.0, 10.0], [10.0, 10.0], [20.0, 0.0]]", 1,
     "fire.polygon", "polygon", 1, "self-intersecting"),
    ("drone inside an obstacle", "start = [0.0, 8.0]", "start = [5.0, 8.5]", 1,
     "drones[1].start", "start = [5.0, 8.5]", 1, "inside obstacle 1"),
    ("duplicate id", 'id = "uav2"', 'id = "uav1"', 1,
     "drones[1].id", 'id = "uav1"', 2, "duplicate drone id"),
    ("duplicate system id", "system_id = 2", "system_id = 1", 1,
     "drones[1].system_id", "system_id = 1", 2, "duplicate system id"),
    ("nan", "variance_m2 = 2.0", "variance_m2 = nan", 1,
     "noise.variance_m2", "variance_m2", 1, "finite"),
    ("inf", "altitude_m = 12.0", "altitude_m = inf", 1,
     "mission.altitude_m", "altitude_m", 1, "finite"),
    ("-inf inside a list", "[20.0, 0.0]]", "[20.0, -inf]]", 1,
     "fire.polygon[3]", "polygon", 1, "finite"),
    ("nan in a drone start", "start = [0.0, 8.0]", "start = [nan, 8.0]", 1,
     "drones[1].start", "start = [nan", 1, "finite"),
    ("_geo without [frame] origin", "start = [0.0, 8.0]", "start_geo = [45.0, 6.0]", 1,
     "drones[1].start_geo", "start_geo", 1, "needs [frame] origin"),
    ("_geo obstacles without origin", "points = [[5.0, 2.0], [5.0, 8.0]]",
     "points_geo = [[45.0, 6.0]]", 1,
     "obstacles.points_geo[0]", "points_geo", 1, "needs [frame] origin"),
    ("out of range probability", "alpha = 0.4", "alpha = 1.5", 1,
     "planner.alpha", "alpha", 1, "[0, 1]"),
]


@pytest.mark.parametrize(
    ("old", "new", "occ", "key", "marker", "marker_occ", "reason"),
    [case[1:] for case in BAD],
    ids=[case[0] for case in BAD],
)
def test_bad_mission(
    tmp_path: Path,
    old: str,
    new: str,
    occ: int,
    key: str,
    marker: str,
    marker_occ: int,
    reason: str,
) -> None:
    text = edit(old, new, occ)
    path = write(tmp_path, text)
    line = line_of(text, marker, marker_occ)
    with pytest.raises(MissionError) as info:
        load(path)
    err = info.value
    assert (err.path, err.key, err.line) == (str(path), key, line)
    assert reason in err.reason
    # One line of text: file:line: key: reason.
    message = str(err)
    assert message == f"{path}:{line}: {key}: {err.reason}"
    assert "\n" not in message


def test_syntax_error_names_its_line(tmp_path: Path) -> None:
    text = edit("dp = 0.02", "dp = = 0.02")
    path = write(tmp_path, text)
    line = line_of(text, "dp = = 0.02")
    with pytest.raises(MissionError) as info:
        load(path)
    err = info.value
    assert err.line == line
    assert str(err).startswith(f"{path}:{line}: ")
    # The key part says what kind of problem this is.
    assert err.key == "(syntax)"


def test_missing_required_key(tmp_path: Path) -> None:
    # A key that is not in the file has no line of its own: the message names file and key.
    path = write(tmp_path, edit('name = "unit"\n', ""))
    with pytest.raises(MissionError) as info:
        load(path)
    assert info.value.key == "mission.name"
    assert str(info.value) == f"{path}: mission.name: missing (required)"


def test_missing_file_is_a_mission_error(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(MissionError, match=re.escape(str(path))):
        load(path)


def test_polygon_crossing_itself_through_a_closing_edge(tmp_path: Path) -> None:
    # A ring given closed whose closing edge crosses another edge: still self-intersecting.
    bow = "polygon = [[10.0, 0.0], [20.0, 10.0], [20.0, 0.0], [10.0, 10.0], [10.0, 0.0]]"
    text = edit(POLYGON, bow)
    with pytest.raises(MissionError, match="self-intersecting"):
        load(write(tmp_path, text))


def test_start_near_but_outside_an_obstacle_is_fine(tmp_path: Path) -> None:
    # 1.2 m from the obstacle at (5, 8) with a collision radius of 1.0: allowed.
    text = edit("start = [0.0, 8.0]", "start = [5.0, 9.2]")
    m = load(write(tmp_path, text))
    assert math.dist(m.drone("uav2").start, (5.0, 8.0)) == pytest.approx(1.2)


GEO_FRAME = "[frame]\norigin = { lat_deg = 45.0, lon_deg = 6.0 }\n\n[grid]"


def test_geodetic_start_inside_an_obstacle_names_start_geo(tmp_path: Path) -> None:
    # A start_geo about 5 m north and 8 m east of the origin: on the obstacle at (5, 8).
    lat = 45.0 + 5.0 / 111_132.0  # 5 m of latitude near 45 deg (111.13 km per degree)
    lon = 6.0 + 8.0 / (111_412.0 * math.cos(math.radians(45.0)))  # 8 m of longitude
    text = edit("[grid]", GEO_FRAME).replace("start = [0.0, 8.0]", f"start_geo = [{lat}, {lon}]")
    path = write(tmp_path, text)
    with pytest.raises(MissionError) as info:
        load(path)
    err = info.value
    assert (err.key, err.line) == ("drones[1].start_geo", line_of(text, "start_geo"))
    assert "inside obstacle 1" in err.reason


def test_geodetic_start_outside_the_geofence_names_start_geo(tmp_path: Path) -> None:
    text = edit("[grid]", GEO_FRAME).replace(
        "[obstacles]", "[geofence]\nmin = [-50.0, -50.0]\nmax = [50.0, 50.0]\n\n[obstacles]"
    ).replace("start = [0.0, 8.0]", "start_geo = [45.01, 6.0]")  # about 1.1 km north
    path = write(tmp_path, text)
    with pytest.raises(MissionError) as info:
        load(path)
    err = info.value
    assert (err.key, err.line) == ("drones[1].start_geo", line_of(text, "start_geo"))
    assert "outside the geofence" in err.reason


# --- GeoJSON fire files ------------------------------------------------------------------------

GEOJSON_FIRE = 'geojson = "fire.geojson"'
SQUARE_LONLAT = [[6.0, 45.0001], [6.0001, 45.0001], [6.0001, 45.0002], [6.0, 45.0002]]


def geojson_mission(tmp_path: Path, geometry: object) -> tuple[Path, str]:
    """GOOD with [frame] origin and its fire read from fire.geojson holding ``geometry``."""
    doc = {"type": "FeatureCollection",
           "features": [{"type": "Feature", "properties": {}, "geometry": geometry}]}
    (tmp_path / "fire.geojson").write_text(json.dumps(doc), encoding="utf-8")
    text = edit("[grid]", GEO_FRAME).replace(POLYGON, GEOJSON_FIRE)
    return write(tmp_path, text), text


def test_geojson_fire_loads(tmp_path: Path) -> None:
    path, _ = geojson_mission(tmp_path, {"type": "Polygon", "coordinates": [SQUARE_LONLAT]})
    m = load(path)
    assert m.fire.source == "fire.geojson"
    assert len(m.fire.rings) == 1
    assert len(m.fire.rings[0]) == 4


@pytest.mark.parametrize(
    ("geometry", "reason"),
    [
        ({"type": "Polygon"}, 'feature 0 Polygon has no "coordinates"'),
        ({"type": "MultiPolygon"}, 'feature 0 MultiPolygon has no "coordinates"'),
        ({"type": "Polygon", "coordinates": 7}, '"coordinates" is not a list'),
        ({"type": "Polygon", "coordinates": []}, "expected a list of rings"),
        ({"type": "Polygon", "coordinates": [[6.0, 45.0]]}, "expected a list of rings"),
        ({"type": "MultiPolygon", "coordinates": [[[[6.0, 45.0], [6.1]]]]},
         "expected a list of rings"),
    ],
    ids=["Polygon without coordinates", "MultiPolygon without coordinates", "not a list",
         "no ring", "a position, not a ring", "ragged ring"],
)
def test_bad_geojson_fire_is_a_mission_error_naming_file_and_key(
    tmp_path: Path, geometry: object, reason: str
) -> None:
    path, text = geojson_mission(tmp_path, geometry)
    with pytest.raises(MissionError) as info:
        load(path)
    err = info.value
    assert (err.path, err.key, err.line) == (str(path), "fire.geojson", line_of(text, "geojson"))
    assert err.reason.startswith("fire.geojson: ")  # the GeoJSON file's name
    assert reason in err.reason
    assert "\n" not in str(err)


def test_companion_check_on_a_geojson_without_coordinates_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, text = geojson_mission(tmp_path, {"type": "Polygon"})
    assert cli.main(["check", str(path)]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    line = line_of(text, "geojson")
    assert out.err == (f"{path}:{line}: fire.geojson: fire.geojson: feature 0 Polygon has no "
                       '"coordinates"\n')


def test_the_planner_variant_defaults_to_paper_and_is_validated() -> None:
    from companion.mission import loads

    base = '[mission]\nname = "v"\n[fire]\npolygon = [[10, 0], [10, 5], [15, 5]]\n' \
           '[[drones]]\nid = "a"\nstart = [0, 0]\n'
    assert loads(base).variant == "paper"
    assert loads(base.replace("[fire]", '[planner]\nvariant = "safe"\n[fire]')).variant == "safe"
    for table, message in [
        ('[planner]\nvariant = "careful"',
         "m.toml:4: planner.variant: must be one of 'paper', 'safe'"),
        ("[safe]\nmargin_sigma = 2", "safe.margin_sigma: unknown key"),
        ('[safe]\ncomplete_view = "yes"', "m.toml:4: safe.complete_view: expected true or false"),
        ("[safe]\nhorizon_s = 0", "m.toml:4: safe.horizon_s"),
    ]:
        with pytest.raises(MissionError) as err:
            loads(base.replace("[fire]", f"{table}\n[fire]"), "m.toml")
        assert message in str(err.value)


def test_the_shipped_missions_say_which_variant_flies_them() -> None:
    for name in ("fig2", "fig3", "fig4", "fig7", "fig8", "small"):
        assert load(str(MISSIONS / f"{name}.toml")).variant == "paper", name
    for name in ("default", "goodson"):
        assert load(str(MISSIONS / f"{name}.toml")).variant == "safe", name


def test_safe_keys_and_their_derived_defaults() -> None:
    m = load(str(MISSIONS / "fig7.toml"))
    assert m.obstacles.max_speed_m_s == m.step_m / m.decision_period_s  # mobile: a step a period
    assert load(str(MISSIONS / "fig2.toml")).obstacles.max_speed_m_s == 0.0  # static
    assert m.safe.track_capacity == max(8, len(m.obstacles.points) + 2)
    assert m.safe.margin_sigmas == 3.0


@pytest.mark.parametrize(("value", "reason"), [
    ("0", "must be > 0"), ("-5.0", "must be > 0"), ('"ten"', "expected a number"),
    ("nan", "finite"),
])
def test_a_bad_abort_after_s_names_its_key_and_line(tmp_path: Path, value: str,
                                                    reason: str) -> None:
    text = GOOD + f"\n[companion]\nmonitor_s = 5.0\nabort_after_s = {value}\n"
    path = write(tmp_path, text)
    with pytest.raises(MissionError) as info:
        load(path)
    err = info.value
    assert (err.key, err.line) == ("companion.abort_after_s", line_of(text, "abort_after_s"))
    assert reason in err.reason


def test_abort_after_s_defaults_to_30_s_and_is_read(tmp_path: Path) -> None:
    assert load(write(tmp_path, GOOD)).companion.abort_after_s == 30.0
    text = GOOD + "\n[companion]\nabort_after_s = 12.5\n"
    assert load(write(tmp_path, text, "n.toml")).companion.abort_after_s == 12.5
