"""Point-segment distances and the even-odd inside test, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.geometry import distance_to_segments, points_in_rings, ring_segments


def _pts(*points: tuple[float, float]) -> np.ndarray:
    """A batch of one agent with the given points: (1, P, 2)."""
    return np.array([points], dtype=np.float64)


# One segment along the east axis: from (0, 0) to (0, 4), i.e. north 0, east 0..4.
EAST_SEGMENT = np.array([[[0.0, 0.0], [0.0, 4.0]]])


@pytest.mark.parametrize(
    ("point", "expected"),
    [
        ((3.0, 2.0), 3.0),  # perpendicular foot at (0, 2)
        ((-1.5, 0.5), 1.5),  # foot at (0, 0.5), from the south
        ((0.0, 7.0), 3.0),  # beyond the east end: distance to (0, 4)
        ((-3.0, -4.0), 5.0),  # beyond the west end: sqrt(3^2 + 4^2) to (0, 0)
        ((3.0, 8.0), 5.0),  # beyond the east end, off axis: sqrt(3^2 + 4^2) to (0, 4)
        ((0.0, 2.5), 0.0),  # on the segment
        ((0.0, 4.0), 0.0),  # on an endpoint
    ],
)
def test_distance_to_one_segment(point: tuple[float, float], expected: float) -> None:
    d = distance_to_segments(_pts(point), EAST_SEGMENT)
    assert d.shape == (1, 1)
    assert d[0, 0] == pytest.approx(expected, abs=1e-12)


def test_distance_to_a_diagonal_segment() -> None:
    seg = np.array([[[0.0, 0.0], [4.0, 4.0]]])
    # (0, 4) projects onto the middle (2, 2): sqrt(2^2 + 2^2).
    # (5, 6) lies beyond (4, 4): sqrt(1^2 + 2^2).
    d = distance_to_segments(_pts((0.0, 4.0), (5.0, 6.0)), seg)
    np.testing.assert_allclose(d[0], [math.sqrt(8.0), math.sqrt(5.0)], rtol=0, atol=1e-12)


def test_degenerate_segment_is_a_point() -> None:
    seg = np.array([[[1.0, 1.0], [1.0, 1.0]]])
    d = distance_to_segments(_pts((4.0, 5.0), (1.0, 1.0)), seg)
    # (4, 5) - (1, 1) = (3, 4): 5; the point itself: 0. Nothing is NaN.
    np.testing.assert_allclose(d[0], [5.0, 0.0], rtol=0, atol=1e-12)


def test_nearest_of_several_segments() -> None:
    segs = np.array(
        [
            [[0.0, 0.0], [0.0, 4.0]],  # distance 10 from (10, 2)
            [[12.0, 0.0], [12.0, 4.0]],  # distance 2
            [[10.0, 5.0], [10.0, 9.0]],  # distance 3 (to the end (10, 5))
        ]
    )
    d = distance_to_segments(_pts((10.0, 2.0)), segs)
    assert d[0, 0] == pytest.approx(2.0, abs=1e-12)


def test_per_row_segments() -> None:
    # Batch of 2 agents, each with its own (single) segment: (B, S, 2, 2).
    segs = np.array([[[[0.0, 0.0], [0.0, 4.0]]], [[[10.0, 0.0], [10.0, 4.0]]]])
    points = np.array([[[3.0, 2.0]], [[3.0, 2.0]]])
    d = distance_to_segments(points, segs)
    # Row 0: 3 to north 0; row 1: 7 to north 10.
    np.testing.assert_allclose(d, [[3.0], [7.0]], rtol=0, atol=1e-12)


def test_ring_segments_closes_the_ring() -> None:
    square = [(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]
    segs = ring_segments([square])
    assert segs.shape == (4, 2, 2)
    # The last segment runs back from the last vertex to the first.
    np.testing.assert_array_equal(segs[-1], [[10.0, 0.0], [0.0, 0.0]])
    # A ring given closed (first point repeated) gives the same four segments.
    np.testing.assert_array_equal(ring_segments([[*square, square[0]]]), segs)
    # Two rings: their segments are concatenated.
    assert ring_segments([square, square]).shape == (8, 2, 2)


def test_ring_segments_rejects_bad_rings() -> None:
    with pytest.raises(ValueError, match="at least 3 points"):
        ring_segments([[(0.0, 0.0), (1.0, 1.0)]])
    with pytest.raises(ValueError, match="at least one ring"):
        ring_segments([])


SQUARE = [(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]
HOLE = [(3.0, 3.0), (3.0, 7.0), (7.0, 7.0), (7.0, 3.0)]
FAR_SQUARE = [(20.0, 20.0), (20.0, 25.0), (25.0, 25.0), (25.0, 20.0)]
# An L: the square 0..10 without its north-east quarter 5..10 x 5..10 (concave).
ELL = [(0.0, 0.0), (0.0, 10.0), (5.0, 10.0), (5.0, 5.0), (10.0, 5.0), (10.0, 0.0)]


def test_points_in_one_ring() -> None:
    pts = _pts((5.0, 5.0), (0.5, 9.5), (15.0, 5.0), (-1.0, 5.0), (5.0, -1.0), (5.0, 11.0))
    inside = points_in_rings(pts, ring_segments([SQUARE]))
    np.testing.assert_array_equal(inside[0], [True, True, False, False, False, False])


def test_points_in_a_concave_ring() -> None:
    pts = _pts((2.0, 2.0), (2.0, 8.0), (8.0, 2.0), (8.0, 8.0), (5.5, 5.5))
    inside = points_in_rings(pts, ring_segments([ELL]))
    # Only the missing north-east quarter (8, 8) and (5.5, 5.5) are outside.
    np.testing.assert_array_equal(inside[0], [True, True, True, False, False])


def test_points_in_rings_even_odd() -> None:
    segs = ring_segments([SQUARE, HOLE, FAR_SQUARE])
    pts = _pts((1.0, 1.0), (5.0, 5.0), (22.0, 22.0), (15.0, 15.0), (8.0, 5.0))
    inside = points_in_rings(pts, segs)
    # (5, 5) is inside two rings (square and hole): even count, so outside. (22, 22) is inside
    # the far square only; (15, 15) is in none.
    np.testing.assert_array_equal(inside[0], [True, False, True, False, True])


def test_points_in_rings_ray_through_a_vertex() -> None:
    # A diamond with vertices at east 0 and 10 on the row north = 5; points on that row cast
    # their ray through a vertex, which must count as exactly one crossing (or none).
    diamond = [(0.0, 5.0), (5.0, 10.0), (10.0, 5.0), (5.0, 0.0)]
    pts = _pts((5.0, 5.0), (-3.0, 5.0), (5.0, 12.0), (5.0, -2.0), (12.0, 5.0))
    inside = points_in_rings(pts, ring_segments([diamond]))
    np.testing.assert_array_equal(inside[0], [True, False, False, False, False])


def test_points_in_rings_batched() -> None:
    pts = np.array([[[5.0, 5.0], [15.0, 5.0]], [[15.0, 5.0], [5.0, 5.0]]])
    inside = points_in_rings(pts, ring_segments([SQUARE]))
    np.testing.assert_array_equal(inside, [[True, False], [False, True]])
