"""Scenes shared by the tiers' tests (text only: no I/O)."""

from __future__ import annotations

#: One drone at (0, 0) below a 20 m square fire, R_s = 3 m, one obstacle; 2 m grid.
FLIGHT_TOML = """
[mission]
name = "flight"
seed = {seed}
decision_period_s = 0.4
altitude_m = {altitude}

[grid]
step_m = 2.0

[fire]
safety_margin_m = 3.0
polygon = [[{south}, -10.0], [{south}, 10.0], [{north}, 10.0], [{north}, -10.0]]

[obstacles]
clearance_m = 2.0
points = [[4.3, 5.1]]

[companion]
setpoint_rate_hz = {rate}
stale_after_s = 0.5
arrival_tolerance_m = 0.4
settle_decisions = 2
monitor_s = {monitor}
{extra}

[[drones]]
id = "uav1"
start = [0.0, 0.0]
system_id = 1
"""


def flight_toml(*, seed: int = 1, rate: float = 20.0, extra: str = "", south_m: float = 10.0,
                altitude_m: float = 4.0, monitor_s: float = 0.5) -> str:
    """FLIGHT_TOML with the fire's southern edge `south_m` north of the drone."""
    return FLIGHT_TOML.format(seed=seed, rate=rate, extra=extra, south=south_m,
                              north=south_m + 20.0, altitude=altitude_m,
                              monitor=monitor_s)
