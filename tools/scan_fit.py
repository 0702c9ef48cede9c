"""How well the sensors path places a scanned obstacle: the world's scanner
(``sim_vehicle.sensors``) sweeps one disc from a vehicle flying past it, the scans go through
the companion's ``ObstacleSource`` as real OBSTACLE_DISTANCE frames, and the estimator under
test turns the points into the disc's centre. Printed per case: the scans that made more
than one obstacle of the disc (``split``), the centre error (metres, median and p95 over the
scans that saw the disc, of the estimate nearest the truth), the shift from one scan to the
next (what the safe tracker's jump test sees), and the error over the reported per-axis
sigma_m (p95; a 2-D Gaussian error within its sigma gives 2.45).

    python -m tools.scan_fit                 # both estimators, every case
    python -m tools.scan_fit --estimator fit --noise 0

The cases: goodson's discs (10 m radius) and the default mission's (1 m), passed at several
lateral distances, the scanner as ``[world.obstacle_sensor]``'s defaults (5 deg sectors, 12 m,
5 cm noise) unless ``--noise`` says otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from companion.mission import ObstacleSensor
from companion.sources.obstacles import (
    ObstacleSource,
    disc_centres,
    fit_discs,
    nearest_per_cluster,
)
from companion.sources.pose import PoseHistory
from companion.wire.codec import Codec, dialect
from sim_vehicle import sensors

FloatArray = np.ndarray


@dataclass(frozen=True)
class Case:
    name: str
    radius_m: float
    lateral_m: float  # closest approach of the vehicle's track to the disc's centre
    speed_m_s: float
    half_length_m: float  # the track runs from -half_length to +half_length past the centre


CASES = [
    *(Case(f"goodson R=10 pass {b:g} m", 10.0, b, 5.0, 25.0) for b in (12.0, 15.0, 18.0, 21.0)),
    *(Case(f"default R=1 pass {b:g} m", 1.0, b, 4.0, 10.0) for b in (1.5, 3.0, 5.0, 8.0)),
]


def _wire(msg: object) -> object:
    out = Codec(255, 190).feed(Codec(1, 1).encode(msg))
    assert len(out) == 1
    return out[0]


@dataclass
class Estimate:
    centres_ne: FloatArray  # (N, 2): the obstacles the estimator makes of the scan
    sigma_m: float | None


Estimator = Callable[[ObstacleSource, float, tuple[float, float], float], Estimate]


def old_estimator(src: ObstacleSource, now_s: float, here: tuple[float, float],
                  radius_m: float) -> Estimate:
    """Before: the cluster's nearest point, pushed one radius along its ray."""
    pts, sigma = src.current(now_s)
    return Estimate(disc_centres(nearest_per_cluster(pts, here, radius_m), here, radius_m),
                    sigma)


def fit_estimator(src: ObstacleSource, now_s: float, here: tuple[float, float],
                  radius_m: float) -> Estimate:
    """Now: each cluster's returns fitted to a disc of the mission's radius."""
    centres, sigmas = fit_discs(src.returns(now_s), radius_m)
    return Estimate(centres, float(sigmas.max()) if len(sigmas) else None)


ESTIMATORS: dict[str, Estimator] = {"old": old_estimator, "fit": fit_estimator}


def fly(case: Case, spec: ObstacleSensor, estimator: Estimator, seed: int = 0
        ) -> Iterator[tuple[float, Estimate]]:
    """(time_s, estimate) per scan of one pass; the disc's centre is (0, lateral_m)."""
    centre = np.array([[0.0, case.lateral_m]])
    radii = np.array([case.radius_m])
    pose = PoseHistory(stale_s=1.0)
    src = ObstacleSource(own_system_id=1, pose=pose)
    period = 1.0 / spec.rate_hz
    duration = 2.0 * case.half_length_m / case.speed_m_s
    yaw = 0.0  # flying north, facing north
    for k in range(int(duration / period) + 1):
        t = 1.0 + k * period
        pos = np.array([-case.half_length_m + case.speed_m_s * (t - 1.0), 0.0])
        t_ms = round(t * 1000)
        pose.receive(_wire(dialect.MAVLink_local_position_ned_message(
            t_ms, pos[0], pos[1], -10.0, case.speed_m_s, 0, 0)), t)
        pose.receive(_wire(dialect.MAVLink_attitude_message(t_ms, 0, 0, yaw, 0, 0, 0)), t)
        r = sensors.ranges_m(spec, pos, yaw, centre, radii)
        noise = sensors.range_noise_m(spec, seed, 0, 0, k)
        scan = sensors.Scan(0, t, sensors.encode_cm(spec, r, noise),
                            sensors.body_angle_offset_deg(spec))
        src.receive(_wire(scan.message(spec)), t)
        src.poll(t)
        yield t, estimator(src, t, (float(pos[0]), float(pos[1])), case.radius_m)


def measure(case: Case, spec: ObstacleSensor, estimator: Estimator, seeds: range
            ) -> dict[str, float]:
    errors, shifts, z = [], [], []
    split = 0
    for seed in seeds:
        prev = None
        for _, est in fly(case, spec, estimator, seed):
            if not len(est.centres_ne):
                prev = None
                continue
            split += len(est.centres_ne) > 1
            e_all = np.hypot(est.centres_ne[:, 0], est.centres_ne[:, 1] - case.lateral_m)
            best = est.centres_ne[int(np.argmin(e_all))]  # the one standing for the disc
            err = float(e_all.min())
            errors.append(err)
            if est.sigma_m:
                z.append(err / est.sigma_m)
            if prev is not None:
                shifts.append(float(np.hypot(*(best - prev))))
            prev = best
    e, s = np.asarray(errors), np.asarray(shifts)

    def q(a: FloatArray, p: float) -> float:
        return float(np.percentile(a, p)) if len(a) else math.nan

    return {"scans": len(e), "split": split, "err_med": q(e, 50), "err_p95": q(e, 95),
            "shift_med": q(s, 50), "shift_p95": q(s, 95), "z_p95": q(np.asarray(z), 95)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--estimator", choices=[*ESTIMATORS, "both"], default="both")
    ap.add_argument("--noise", type=float, default=None, help="range noise sigma, m")
    ap.add_argument("--seeds", type=int, default=5)
    a = ap.parse_args(argv)
    spec = ObstacleSensor()
    if a.noise is not None:
        spec = dataclasses.replace(spec, noise_sigma_m=a.noise)
    names = list(ESTIMATORS) if a.estimator == "both" else [a.estimator]
    print(f"scanner: {spec.increment_deg:g} deg sectors, {spec.max_distance_m:g} m, "
          f"noise {spec.noise_sigma_m:g} m; {a.seeds} seeds per case")
    print(f"{'case':28} {'est':4} {'scans':>5} {'split':>5} {'err med':>8} {'err p95':>8} "
          f"{'shift med':>9} {'shift p95':>9} {'err/sigma p95':>13}")
    for case in CASES:
        for name in names:
            m = measure(case, spec, ESTIMATORS[name], range(a.seeds))
            print(f"{case.name:28} {name:4} {m['scans']:5d} {m['split']:5d} {m['err_med']:8.3f} "
                  f"{m['err_p95']:8.3f} {m['shift_med']:9.3f} {m['shift_p95']:9.3f} "
                  f"{m['z_p95']:13.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
