"""companion.core.tracking: association of unlabelled points, filtering, velocity, jumps."""

from __future__ import annotations

import numpy as np

from companion.core import tracking

STATIC = tracking.TrackerParams(capacity=8, max_speed_m_s=0.0)
WALKERS = tracking.TrackerParams(capacity=8, max_speed_m_s=1.0)
PER_STEP = tracking.TrackerParams(capacity=8, max_speed_m_s=0.0, independent_noise=True)


def feed(params: tracking.TrackerParams, frames: list[np.ndarray], sigma: float = 0.0,
         dt: float = 1.0, view: float = np.inf, tracks: tracking.Tracks | None = None
         ) -> tuple[tracking.Tracks, list[tracking.TrackUpdate]]:
    """Frames of (B, M, 2) points, all real, to a batch of B agents at the origin."""
    b = frames[0].shape[0]
    tr = tracks if tracks is not None else tracking.empty_tracks(params.capacity, b)
    ups = []
    for pts in frames:
        tr, up = tracking.update(params, tr, pts, np.ones(pts.shape[:2], bool),
                                 np.full(b, sigma), np.full(b, dt), np.zeros((b, 2)), view)
        ups.append(up)
    return tr, ups


def positions(tr: tracking.Tracks, b: int = 0) -> np.ndarray:
    act = tr.active[:, b]
    pts = np.stack([tr.north_m[act, b], tr.east_m[act, b]], 1)
    return pts[np.lexsort((pts[:, 1], pts[:, 0]))]


def test_walkers_are_followed_whatever_order_the_points_come_in() -> None:
    rng = np.random.default_rng(0)
    start = np.array([[0.0, 0.0], [5.0, 0.3], [0.2, 6.0], [-4.0, -4.0]])
    moves = np.array([[0, 0], [0, 1], [0, -1], [1, 0], [-1, 0]], float)
    truth = [start]
    for _ in range(12):
        truth.append(truth[-1] + moves[rng.integers(0, 5, 4)])
    shuffled = [t[rng.permutation(4)][None] for t in truth]
    in_order = [t[None] for t in truth]
    a, ups_a = feed(WALKERS, shuffled)
    b, _ = feed(WALKERS, in_order)
    assert np.array_equal(positions(a), positions(b))
    assert np.array_equal(positions(a), truth[-1][np.lexsort((truth[-1][:, 1], truth[-1][:, 0]))])
    assert int(a.active.sum()) == 4  # one track per walker, none lost or doubled
    assert sum(int(u.jumps.sum()) for u in ups_a) == 0


def test_a_velocity_needs_two_observations() -> None:
    one, _ = feed(WALKERS, [np.array([[[3.0, 4.0]]])])
    assert not one.has_velocity[:, 0].any()
    assert np.all(one.vel_north_m_s == 0.0)
    two, _ = feed(WALKERS, [np.array([[[3.0, 4.0]]]), np.array([[[3.0, 4.5]]])], dt=0.5)
    k = int(np.flatnonzero(two.active[:, 0])[0])
    assert two.has_velocity[k, 0]
    assert (two.vel_north_m_s[k, 0], two.vel_east_m_s[k, 0]) == (0.0, 1.0)  # 0.5 m in 0.5 s


def test_static_noise_never_tightens_per_step_noise_does() -> None:
    rng = np.random.default_rng(1)
    sigma = 2.0
    lone = np.array([[10.0, -3.0]])
    biased = [(lone + 1.3)[None]] * 30  # a fixed offset: the same point every time
    tr, _ = feed(STATIC, biased, sigma=sigma)
    assert np.all(tr.doubt_m2[tr.active] == sigma * sigma)
    noisy = [(lone + sigma * rng.standard_normal((1, 2)))[None] for _ in range(100)]
    wide = tracking.TrackerParams(capacity=8, independent_noise=True, gate_sigmas=6.0)
    tr, _ = feed(wide, noisy, sigma=sigma)  # a wide gate: no point is left out as an outlier
    k = tr.active[:, 0]
    # Alone in its gate, the estimate is the running mean: variance sigma^2 / n.
    assert np.allclose(tr.doubt_m2[k, 0], sigma * sigma / 100, rtol=1e-9)
    assert tr.bias_m[k, 0] == 0.0
    mean = np.mean([f[0, 0] for f in noisy], axis=0)
    assert np.allclose(positions(tr)[0], mean, atol=1e-9)


def test_neighbours_closer_than_the_noise_do_not_let_the_claim_tighten() -> None:
    rng = np.random.default_rng(2)
    sigma = 3.0
    pair = np.array([[0.0, 0.0], [2.0, 0.0]])  # 2 m apart, noise 3 m: hopeless to tell apart
    frames = [(pair + sigma * rng.standard_normal((2, 2)))[None] for _ in range(60)]
    tr, _ = feed(PER_STEP, frames, sigma=sigma)
    sd, bias = tr.uncertainty
    act = tr.active[:, 0]
    est = np.stack([tr.north_m[act, 0], tr.east_m[act, 0]], 1)
    errors = np.array([np.min(np.linalg.norm(pair - p, axis=1)) for p in est])
    claimed = 3.0 * sd[act, 0] + bias[act, 0]
    old = tr.count[act, 0] >= 10  # (a point beyond every gate starts a fresh track)
    assert old.sum() >= 2
    assert np.all(bias[act, 0][old] > 0.0)  # ambiguity is accounted for
    assert np.all(errors <= claimed)  # and covers the actual error


def test_a_jump_faster_than_the_speed_bound_is_counted_and_both_places_are_kept() -> None:
    frames = [np.array([[[5.0, 0.0]]]), np.array([[[5.0, 1.0]]]), np.array([[[5.0, 6.0]]])]
    tr, ups = feed(WALKERS, frames)
    assert [int(u.jumps[0]) for u in ups] == [0, 0, 1]
    # The old place (last seen at east 1) and the new one are both tracks.
    assert positions(tr).tolist() == [[5.0, 1.0], [5.0, 6.0]]
    # Unseen, the old track is forgotten after forget_after_s.
    later, _ = feed(WALKERS, [np.array([[[5.0, 6.5]]])] * 4, tracks=tr)
    assert positions(later).tolist() == [[5.0, 6.5]]


def test_a_track_out_of_view_is_no_jump() -> None:
    params = tracking.TrackerParams(capacity=8, max_speed_m_s=1.0)
    tr, _ = feed(params, [np.array([[[3.5, 0.0]]])], view=4.0)
    tr, ups = feed(params, [np.array([[[-3.0, 0.5]]])], view=4.0, tracks=tr)
    # The first one walked out of the 4 m view (it was within a step of its edge), another
    # came in: nothing says it jumped.
    assert int(ups[0].jumps[0]) == 0


def test_more_points_than_slots_evicts_the_longest_unseen() -> None:
    params = tracking.TrackerParams(capacity=3, max_speed_m_s=0.0, forget_after_s=100.0)
    first = np.array([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]])
    tr, _ = feed(params, [first])
    then = np.array([[[0.0, 0.0], [30.0, 0.0], [40.0, 0.0]]])
    tr, ups = feed(params, [then], tracks=tr)
    # (0, 0) seen again; two new points, one slot each from the two unseen tracks.
    assert positions(tr).tolist() == [[0.0, 0.0], [30.0, 0.0], [40.0, 0.0]]
    assert not ups[0].unstored.any()
    crowd = np.array([[[0.0, 0.0], [50.0, 0.0], [60.0, 0.0], [70.0, 0.0]]])
    tr, ups = feed(params, [crowd], tracks=tr)
    assert int(ups[0].unstored.sum()) == 1  # no slot left: the safety layer avoids it as is


def test_a_batch_equals_its_columns_bit_for_bit() -> None:
    rng = np.random.default_rng(4)
    b, m = 64, 5
    base = rng.uniform(-10, 10, (b, m, 2))
    for params, sigma in ((WALKERS, 0.0), (PER_STEP, 1.5), (STATIC, 0.7)):
        frames = [base + rng.integers(-1, 2, (b, m, 2)) * (params.max_speed_m_s > 0)
                  + sigma * rng.standard_normal((b, m, 2)) * params.independent_noise
                  for _ in range(8)]
        masks = [rng.random((b, m)) < 0.8 for _ in frames]
        whole = tracking.empty_tracks(params.capacity, b)
        cols = [tracking.empty_tracks(params.capacity, 1) for _ in range(b)]
        for pts, mask in zip(frames, masks, strict=True):
            whole, _ = tracking.update(params, whole, pts, mask, np.full(b, sigma),
                                       np.ones(b), np.zeros((b, 2)), 6.0)
            for i in range(b):
                cols[i], _ = tracking.update(params, cols[i], pts[i:i + 1], mask[i:i + 1],
                                             np.full(1, sigma), np.ones(1), np.zeros((1, 2)), 6.0)
        for i in range(b):
            for name in tracking.Tracks.__dataclass_fields__:
                assert np.array_equal(getattr(whole, name)[:, i], getattr(cols[i], name)[:, 0])
