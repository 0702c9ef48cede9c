"""The compiled loops give numpy's values bit for bit (companion.core.kernels).

The references are the plain numpy expressions the loops replaced; equality is on the bytes,
NaN and signed zeros included where they can reach a result.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.core import kernels
from companion.core.geometry import distance_to_segments_pb, ring_segments
from companion.core.planner import eq9


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _segments_reference(px, py, segments):
    if segments.ndim == 3:
        ax, ay = segments[:, 0, 0, None, None], segments[:, 0, 1, None, None]
        bx, by = segments[:, 1, 0, None, None], segments[:, 1, 1, None, None]
    else:
        ax, ay = segments[:, :, 0, 0].T[:, None, :], segments[:, :, 0, 1].T[:, None, :]
        bx, by = segments[:, :, 1, 0].T[:, None, :], segments[:, :, 1, 1].T[:, None, :]
    abx, aby = bx - ax, by - ay
    len2 = abx * abx + aby * aby
    inv_len2 = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0.0)
    with np.errstate(invalid="ignore"):  # the inf point: inf * 0
        apx, apy = px[None] - ax, py[None] - ay
        t = np.clip((apx * abx + apy * aby) * inv_len2, 0.0, 1.0)
        dx, dy = apx - t * abx, apy - t * aby
        return np.sqrt((dx * dx + dy * dy).min(axis=0))


@pytest.mark.parametrize("per_row", [False, True])
def test_segment_distances_equal_numpy(per_row: bool) -> None:
    rng = np.random.default_rng(7)
    b, p = 257, 6
    square = np.array([[30.0, -5.0], [30.0, 5.0], [40.0, 5.0], [40.0, -5.0]])
    shared = np.concatenate([ring_segments([square]), ring_segments([square * 0.37 + 1.1])])
    shared[2, 1] = shared[2, 0]  # a degenerate segment is a point
    segments = shared[None] + rng.normal(0, 2, (b, 1, 1, 2)) if per_row else shared
    px, py = rng.normal(20, 20, (p, b)), rng.normal(0, 20, (p, b))
    px[0, :8] = segments[..., 0, 0].reshape(-1)[:8]  # on a vertex: distance 0
    py[0, :8] = segments[..., 0, 1].reshape(-1)[:8]
    px[1, 3], py[2, 5] = np.nan, np.inf
    with np.errstate(invalid="ignore"):
        got = distance_to_segments_pb(px, py, segments)
    assert _same(got, _segments_reference(px, py, segments))


def test_point_distances_equal_numpy() -> None:
    rng = np.random.default_rng(8)
    b, p, m = 300, 5, 7
    px, py = rng.normal(0, 10, (p, b)), rng.normal(0, 10, (p, b))
    others = rng.normal(0, 10, (b, m, 2))
    others[4, 2] = px[0, 4], py[0, 4]
    ref_dx = px[None] - others[:, :, 0].T[:, None, :]
    ref_dy = py[None] - others[:, :, 1].T[:, None, :]
    ref = np.sqrt(ref_dx * ref_dx + ref_dy * ref_dy)
    assert _same(kernels.point_distances(px, py, others[:, :, 0].T, others[:, :, 1].T), ref)


def test_argmax_and_clip_follow_numpy() -> None:
    rows = np.array([[0.0, 0.0, 1.0, 1.0, -1.0], [np.nan, 1.0, 2.0, 3.0, 4.0],
                     [1.0, np.nan, 5.0, np.nan, 0.0], [-np.inf] * 5, [-0.0, 0.0, 0.0, -1, -2]])
    for row in rows:
        assert kernels._first_argmax(row) == int(np.argmax(row))
    for x in (-0.5, -0.0, 0.0, 0.3, 1.0, 1.5, np.inf, -np.inf):
        assert kernels._clip01(x) == float(np.clip(x, 0.0, 1.0))
    assert np.isnan(kernels._clip01(np.nan))


def test_the_loop_s_eq9_is_eq9() -> None:
    """One step with every agent pending, S1 never drawn: the p0 the loop leaves is eq 9's."""
    from companion.core import PlannerParams

    params = PlannerParams()
    rng = np.random.default_rng(9)
    b = 500
    q = rng.normal(0, 0.1, (b, 5))
    p0 = rng.choice([0.0, 0.02, 0.2, 0.5, 0.9], b)  # below u after eq 9: no S1
    pending = rng.integers(0, 5, b).astype(np.int8)
    phi_t, phi_prev = rng.normal(0, 0.2, (5, b)), rng.normal(0, 0.2, b)
    u = np.ones((b, 2)) * 0.999999
    q_old = q[np.arange(b), pending].copy()
    q_new = 0.5 * q_old + 0.5 * (phi_t[0] - phi_prev)
    expected = eq9(p0, q_new - q_old, params)
    phase = np.full(b, 2, np.int8)
    out8 = [np.empty(b, np.int8) for _ in range(3)]
    kernels.planner_update(q, p0, phase, pending, phi_t, phi_prev, u, np.zeros((b, 2)),
                           np.zeros((5, 2)), params.alpha, params.p0, params.t1_value,
                           params.t2_value, params.dp, True, 1, 2, -1, 0, out8[0], out8[1],
                           out8[2], np.empty((b, 2)))
    assert _same(p0, expected)
    assert _same(q[np.arange(b), pending], q_new)
