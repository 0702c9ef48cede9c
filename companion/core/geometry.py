"""Distances from points to the fire front (one or several closed rings), batched.

A front is handed over as segments, shape (S, 2, 2) shared by the whole batch or (B, S, 2, 2)
per batch row: segment s runs from ``seg[..., s, 0, :]`` to ``seg[..., s, 1, :]``, each point
``(north_m, east_m)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.core import kernels

FloatArray = NDArray[np.float64]


def ring_segments(rings: Sequence[ArrayLike]) -> FloatArray:
    """Closed rings (each (K, 2), last point not repeated) -> segments (S, 2, 2)."""
    parts = []
    for ring in rings:
        pts = np.asarray(ring, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ValueError(f"a ring needs at least 3 points of 2 coordinates, got {pts.shape}")
        if np.array_equal(pts[0], pts[-1]):
            pts = pts[:-1]
        parts.append(np.stack([pts, np.roll(pts, -1, axis=0)], axis=1))
    if not parts:
        raise ValueError("a fire front needs at least one ring")
    return np.concatenate(parts, axis=0)


def distance_to_segments(points: FloatArray, segments: FloatArray) -> FloatArray:
    """Euclidean distance from each point to the nearest segment.

    points: (B, P, 2); segments: (S, 2, 2) or (B, S, 2, 2). Returns (B, P).
    """
    px = np.ascontiguousarray(points[:, :, 0].T)
    py = np.ascontiguousarray(points[:, :, 1].T)
    return distance_to_segments_pb(px, py, segments).T


SegmentArrays = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


def segment_arrays(segments: FloatArray) -> SegmentArrays:
    """The compiled loops' view of fire-front segments (S, 2, 2) shared or (B, S, 2, 2) per
    batch row: each segment's start (ax, ay), its vector (abx, aby) and 1 / its squared
    length (0 for a zero-length segment, which is a point: t = 0), each (S, 1) or (S, B)."""
    cached = _last_front
    if cached is not None and cached[0] is segments:
        return cached[1]
    if segments.shape[-3] == 0:
        raise ValueError("a fire front needs at least one segment")
    if segments.ndim == 3:  # shared: (S, 1)
        ax, ay = segments[:, 0, 0, None], segments[:, 0, 1, None]
        bx, by = segments[:, 1, 0, None], segments[:, 1, 1, None]
    else:  # per batch row: (S, B)
        ax, ay = segments[:, :, 0, 0].T, segments[:, :, 0, 1].T
        bx, by = segments[:, :, 1, 0].T, segments[:, :, 1, 1].T
    abx, aby = bx - ax, by - ay
    len2 = abx * abx + aby * aby
    inv_len2 = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0.0)
    out: SegmentArrays = (ax, ay, abx, aby, inv_len2)
    if not segments.flags.writeable and segments.flags.owndata:
        _remember_front(segments, out)
    return out


#: The last read-only front's ``segment_arrays``: a drone's front is one such array from
#: datagram to datagram while it does not change (companion.perception's cache), and the zone
#: test, the reward and the safe variant each ask for its arrays at every decision.
_last_front: tuple[FloatArray, SegmentArrays] | None = None


def _remember_front(segments: FloatArray, arrays: SegmentArrays) -> None:
    global _last_front
    _last_front = (segments, arrays)


def distance_to_segments_pb(px: FloatArray, py: FloatArray, segments: FloatArray) -> FloatArray:
    """As ``distance_to_segments`` on coordinates laid out (P, B) (the batch axis last, as
    the reward computes); returns (P, B)."""
    # t = clip((ap . ab) / |ab|^2, 0, 1); d = |ap - t ab|, minimised over the segments: a
    # compiled loop of exactly rounded steps (companion.core.kernels), the values numpy gave.
    d2 = kernels.segments_min_d2(px, py, *segment_arrays(segments))
    result: FloatArray = np.sqrt(d2, out=d2)
    return result


def in_zone(points: FloatArray, segments: FloatArray, safety_margin_m: float) -> NDArray[np.bool_]:
    """Whether each point is in the safety zone: within R_s (``safety_margin_m``) of the front.

    points: (B, P, 2); segments: (S, 2, 2) or (B, S, 2, 2). Returns (B, P). The one statement
    of the zone rule: the engine, the live drone (``all_in_zone``) and the fleet summary use it.
    """
    inside: NDArray[np.bool_] = distance_to_segments(points, segments) <= safety_margin_m
    return inside


def all_in_zone(
    points: FloatArray, segments: FloatArray, safety_margin_m: float
) -> NDArray[np.bool_]:
    """Whether every point of a row is in the safety zone (``in_zone``), (B,): a team is there
    when all its drones are."""
    every: NDArray[np.bool_] = np.all(in_zone(points, segments, safety_margin_m), axis=-1)
    return every


def points_in_rings(points: FloatArray, segments: FloatArray) -> NDArray[np.bool_]:
    """Even-odd rule: is each point inside the region bounded by the segments?

    points: (B, P, 2); segments: (S, 2, 2). Returns (B, P) booleans.
    """
    x = points[..., 0][..., None]
    y = points[..., 1][..., None]
    x0, y0 = segments[:, 0, 0], segments[:, 0, 1]
    x1, y1 = segments[:, 1, 0], segments[:, 1, 1]
    straddles = (y0 > y) != (y1 > y)
    dy = np.where(y1 != y0, y1 - y0, 1.0)
    x_cross = x0 + (y - y0) * (x1 - x0) / dy
    crossings = np.count_nonzero(straddles & (x < x_cross), axis=-1)
    inside: NDArray[np.bool_] = (crossings % 2) == 1
    return inside
