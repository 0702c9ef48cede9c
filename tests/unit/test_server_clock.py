"""The mock's sim clock: speed times wall time, pausing over host stalls instead of skipping."""

from __future__ import annotations

import pytest

from sim_vehicle.server import SimClock


class FakeWall:
    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


def test_runs_at_speed_while_read_often() -> None:
    wall = FakeWall()
    clock = SimClock(4.0, wall, max_gap_wall_s=0.1)
    for _ in range(50):
        wall.t_s += 0.02
        clock.now_s()
    assert clock.now_s() == pytest.approx(50 * 0.02 * 4.0)
    assert clock.paused_wall_s == 0.0


def test_a_stall_advances_sim_time_by_the_gap_limit_only() -> None:
    wall = FakeWall()
    clock = SimClock(2.0, wall, max_gap_wall_s=0.1)
    wall.t_s += 0.05
    before_s = clock.now_s()
    wall.t_s += 0.75  # the host was descheduled
    after_s = clock.now_s()
    assert before_s == pytest.approx(0.1)
    assert after_s - before_s == pytest.approx(0.2)  # 0.1 s of wall at speed 2
    assert clock.paused_wall_s == pytest.approx(0.65)
    wall.t_s += 0.05  # and then runs on at speed from where it paused
    assert clock.now_s() - after_s == pytest.approx(0.1)


def test_time_never_goes_backwards_and_bad_arguments_are_refused() -> None:
    wall = FakeWall()
    clock = SimClock(1.0, wall)
    wall.t_s += 0.05
    t_s = clock.now_s()
    wall.t_s -= 1.0
    assert clock.now_s() == t_s
    with pytest.raises(ValueError, match="speed"):
        SimClock(0.0, wall)
    with pytest.raises(ValueError, match="max_gap_wall_s"):
        SimClock(1.0, wall, max_gap_wall_s=0.0)
