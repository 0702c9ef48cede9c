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


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_the_compiled_update_equals_the_numpy_steps_bit_for_bit() -> None:
    rng = np.random.default_rng(11)
    events = np.zeros(4, int)  # unstored points, jumps, slots taken over, ambiguous updates
    for _ in range(60):
        b, m, cap = int(rng.integers(1, 24)), int(rng.integers(0, 8)), int(rng.integers(1, 9))
        params = tracking.TrackerParams(
            capacity=cap, max_speed_m_s=float(rng.choice([0.0, 0.5, 1.0])),
            independent_noise=bool(rng.integers(0, 2)), min_window_s=float(rng.choice([0.0, 1.0])),
            forget_after_s=float(rng.choice([1.0, 3.0])))
        sigma = rng.choice([0.0, 0.5, 2.0], b)
        tr = tracking.empty_tracks(cap, b)
        base = rng.uniform(-8, 8, (b, m, 2))
        for _ in range(8):
            pts = (base + rng.integers(-1, 2, (b, m, 2)) * rng.integers(0, 2)
                   + sigma[:, None, None] * rng.standard_normal((b, m, 2)) * rng.integers(0, 2))
            if rng.random() < 0.2:  # everything jumps
                pts = rng.uniform(-8, 8, (b, m, 2))
            if m and rng.random() < 0.2:  # a negative zero stays one where it is copied
                pts[0, 0] = -0.0
            mask = rng.random((b, m)) < 0.8
            dt = rng.choice([0.5, 1.0, 2.0], b)
            pos = rng.uniform(-3, 3, (b, 2))
            view = float(rng.choice([np.inf, 6.0, 3.0]))
            ref, ref_up = _update_reference(params, tr, pts, mask, sigma, dt, pos, view)
            got, got_up = tracking.update(params, tr, pts, mask, sigma, dt, pos, view)
            for name in tracking.Tracks.__dataclass_fields__:
                assert _same(getattr(got, name), getattr(ref, name)), name
            for name in ("jumps", "suspect", "unstored"):
                assert _same(getattr(got_up, name), getattr(ref_up, name)), name
            taken_over = ((ref.count == 1) & (tr.count > 1)).sum()
            events += [ref_up.unstored.sum(), ref_up.jumps.sum(), taken_over,
                       (ref.bias_m > 0).sum()]
            tr = ref
    assert (events > 0).all()  # every rare path was taken


# The numpy expressions ``tracking.update`` was before its steps became one compiled loop
# per agent (``companion.core.kernels._track_update``): the reference it equals bit for bit.


def _gate_reference(params: tracking.TrackerParams, tracks: tracking.Tracks, sigma_m: np.ndarray,
           dt_s: np.ndarray) -> np.ndarray:
    """(K, B): how far from a track a point may lie and still be that obstacle: as far as it
    can have moved since the track last took a point, plus what the noise allows."""
    window = np.maximum(dt_s[None, :] + tracks.unseen_s, params.min_window_s)
    motion = params.max_speed_m_s * window + tracking.GATE_SLACK_M
    if not params.independent_noise:
        # A fixed offset moves with the obstacle: frame to frame only the motion shows.
        out: np.ndarray = np.broadcast_to(motion, tracks.north_m.shape).copy()
        return out
    spread = np.sqrt(tracks.variance_m2 + (sigma_m * sigma_m)[None, :])
    out = params.gate_sigmas * spread + motion
    return out


def _associate_reference(d: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(K, M, B) distances (or their squares) and allowed pairs -> a one-to-one assignment,
    (K, M, B).

    Rounds of mutual nearest neighbours: the lexicographically smallest (distance, k, m) pair
    is always mutual, so each round assigns at least one pair where any is left, and the
    result is the greedy closest-pair-first assignment. A column with nothing left is not
    changed by further rounds, so stopping when no column has a pair left keeps every column
    independent of the others.
    """
    k_n, m_n, _ = d.shape
    # A pair alone in its row and its column is mutual and conflicts with nothing: taken at
    # once (most pairs are, when obstacles are farther apart than their gates).
    alone: np.ndarray = (valid & (valid.sum(axis=1) == 1)[:, None, :]
                        & (valid.sum(axis=0) == 1)[None, :, :])
    assigned = alone.copy()
    rows_done: np.ndarray = np.any(alone, axis=1)
    cols_done: np.ndarray = np.any(alone, axis=0)
    valid = valid & ~rows_done[:, None, :] & ~cols_done[None, :, :]
    k_ix = np.arange(k_n)[:, None, None]
    m_ix = np.arange(m_n)[None, :, None]
    for _ in range(min(k_n, m_n)):
        if not valid.any():
            break
        dm = np.where(valid, d, np.inf)
        best_k = np.argmin(dm, axis=0)  # (M, B) nearest track of each point
        best_m = np.argmin(dm, axis=1)  # (K, B) nearest point of each track
        mutual = valid & (best_k[None, :, :] == k_ix) & (best_m[:, None, :] == m_ix)
        assigned |= mutual
        row_used = mutual.any(axis=1)
        col_used = mutual.any(axis=0)
        valid &= ~row_used[:, None, :] & ~col_used[None, :, :]
    return assigned


def _update_reference(
    params: tracking.TrackerParams,
    tracks: tracking.Tracks,
    points: np.ndarray,
    mask: np.ndarray,
    sigma_m: np.ndarray,
    dt_s: np.ndarray,
    position: np.ndarray,
    view_range_m: float,
) -> tuple[tracking.Tracks, tracking.TrackUpdate]:
    """Absorb one observation per agent.

    points (B, M, 2), mask (B, M) (rows beyond an agent's count are padding); sigma_m (B,) the
    perception's per-axis sigma; dt_s (B,) time since the previous observation; position (B, 2)
    the agent's cell (a track farther than ``view_range_m`` may go unseen without a jump).
    """
    zn = np.ascontiguousarray(points[:, :, 0].T)  # (M, B)
    ze = np.ascontiguousarray(points[:, :, 1].T)
    obs = np.ascontiguousarray(mask.T)
    active = tracks.active
    var_obs = sigma_m * sigma_m  # (B,)

    dn = zn[None, :, :] - tracks.north_m[:, None, :]  # (K, M, B)
    de = ze[None, :, :] - tracks.east_m[:, None, :]
    d2 = dn * dn + de * de
    gate = _gate_reference(params, tracks, sigma_m, dt_s)
    # Squared distances throughout: the same order, no square root of (K, M, B).
    valid = (d2 <= (gate * gate)[:, None, :]) & active[:, None, :] & obs[None, :, :]
    assigned = _associate_reference(d2, valid)
    matched: np.ndarray = np.any(assigned, axis=1)  # (K, B)
    taken: np.ndarray = np.any(assigned, axis=0)  # (M, B)
    # The point each track took (0 where none): gathered, not summed over a one-hot.
    if zn.shape[0]:
        took = np.argmax(assigned, axis=1)  # (K, B)
        z_n = np.where(matched, np.take_along_axis(zn, took, axis=0), 0.0)
        z_e = np.where(matched, np.take_along_axis(ze, took, axis=0), 0.0)
    else:  # nothing perceived: nothing taken
        took = np.zeros(matched.shape, np.intp)
        z_n = z_e = np.zeros(matched.shape)

    # 2. The filter. Independent noise: a random-walk Kalman filter (process noise from the
    # speed bound; none for a static obstacle, whose estimate then is the running mean).
    # Its variance sets the gain. What a track claims for the safety margin has two parts:
    # ``doubt_m2``, the same error propagation (the noise averaging out), and ``bias_m``, what
    # ambiguous updates may have added. An update is ambiguous when another point was in the
    # track's gate or its point in another track's gate: the point it took may then be the
    # neighbour's, off by about the distance between the two (nearest-neighbour association
    # even prefers such points, so the innovations cannot show it), and such errors repeat
    # rather than average out, so they add up linearly with the filter's gain.
    bias = tracks.bias_m
    if params.independent_noise:
        step_m = params.max_speed_m_s * dt_s
        q = (step_m * step_m)[None, :]
        p_pred = tracks.variance_m2 + q
        c_pred = tracks.doubt_m2 + q
        denom = p_pred + var_obs[None, :]
        gain = np.divide(p_pred, denom, out=np.ones_like(p_pred), where=denom > 0.0)
        new_n = tracks.north_m + gain * (z_n - tracks.north_m)
        new_e = tracks.east_m + gain * (z_e - tracks.east_m)
        new_var = (1.0 - gain) * p_pred
        kept = 1.0 - gain
        new_doubt = kept * kept * c_pred + gain * gain * var_obs[None, :]
        per_track = valid.sum(axis=1)  # (K, B)
        per_point = valid.sum(axis=0)  # (M, B)
        clear = (per_track == 1) & matched & (
            np.take_along_axis(per_point == 1, took, axis=0) if zn.shape[0] else False)
        sep_n = tracks.north_m[:, None, :] - tracks.north_m[None, :, :]
        sep_e = tracks.east_m[:, None, :] - tracks.east_m[None, :, :]
        others = active[None, :, :] & ~np.eye(len(active), dtype=bool)[:, :, None]
        neighbour = np.where(others, np.sqrt(sep_n * sep_n + sep_e * sep_e), np.inf).min(
            axis=1, initial=np.inf)
        confusion = np.minimum(neighbour, gate)
        new_bias = kept * tracks.bias_m + gain * np.where(clear, 0.0, confusion)
    else:
        new_n, new_e = z_n, z_e
        new_var = np.broadcast_to(var_obs[None, :], tracks.north_m.shape).copy()
        new_doubt = new_var
        new_bias = np.zeros_like(new_var)
    # 3. The velocity, from two successive estimates; none for a static obstacle.
    if params.max_speed_m_s > 0.0:
        inv_dt = 1.0 / np.maximum(dt_s, 1e-9)[None, :]
        raw_vn = (new_n - tracks.north_m) * inv_dt
        raw_ve = (new_e - tracks.east_m) * inv_dt
        first = tracks.count == 1
        g = params.velocity_gain
        vn = np.where(first, raw_vn, tracks.vel_north_m_s + g * (raw_vn - tracks.vel_north_m_s))
        ve = np.where(first, raw_ve, tracks.vel_east_m_s + g * (raw_ve - tracks.vel_east_m_s))
    else:
        vn = ve = np.zeros_like(new_n)

    north = np.where(matched, new_n, tracks.north_m)
    east = np.where(matched, new_e, tracks.east_m)
    vel_n = np.where(matched, vn, tracks.vel_north_m_s)
    vel_e = np.where(matched, ve, tracks.vel_east_m_s)
    unseen = np.where(matched, 0.0, tracks.unseen_s + dt_s[None, :])
    variance = np.where(matched, new_var, tracks.variance_m2)
    doubt = np.where(matched, new_doubt, tracks.doubt_m2)
    bias = np.where(matched, new_bias, bias)
    if params.independent_noise and params.max_speed_m_s > 0.0:
        grow = params.max_speed_m_s * dt_s
        variance = np.where(matched | ~active, variance, variance + (grow * grow)[None, :])
        doubt = np.where(matched | ~active, doubt, doubt + (grow * grow)[None, :])
    count = np.where(matched, tracks.count + 1, tracks.count).astype(np.int32)
    unseen = np.where(active | matched, unseen, 0.0)

    # Jumps: a point no track took while a track that should have been in view went unseen.
    fresh = obs & ~taken  # (M, B)
    far_n = tracks.north_m - position[None, :, 0]
    far_e = tracks.east_m - position[None, :, 1]
    in_view = np.sqrt(far_n * far_n + far_e * far_e) + gate < view_range_m
    vanished = active & ~matched & in_view
    jumps = np.minimum(fresh.sum(axis=0), vanished.sum(axis=0)).astype(np.int32)
    suspect = vanished & (jumps > 0)[None, :]

    # Forget what has been unseen too long (a static obstacle is never forgotten while seen).
    count = np.where(unseen > params.forget_after_s, 0, count).astype(np.int32)

    # 4. New tracks for the points nobody took: the j-th such point goes to the j-th free slot.
    # (Nothing to do where no point is new, as in the steady state: skipped then, which
    # changes no column.)
    unstored: np.ndarray = np.zeros_like(fresh)
    if fresh.any():
        free = count == 0
        rank_m = np.cumsum(fresh, axis=0) - 1  # (M, B)
        rank_k = np.cumsum(free, axis=0) - 1  # (K, B)
        place = fresh[None, :, :] & free[:, None, :] & (rank_m[None, :, :] == rank_k[:, None, :])
        spawned: np.ndarray = np.any(place, axis=1)  # (K, B)
        unstored = fresh & ~np.any(place, axis=0)
        if unstored.any():
            # More new points than free slots (rare): evict the longest-unseen tracks that
            # took nothing now, column by column. Each column alone: batching changes nothing.
            for b in np.flatnonzero(unstored.any(axis=0)):
                spare = np.flatnonzero(~matched[:, b] & ~spawned[:, b])
                order = spare[np.argsort(-unseen[spare, b], kind="stable")]
                for m, k in zip(np.flatnonzero(unstored[:, b]), order, strict=False):
                    place[k, m, b] = True
                    spawned[k, b] = True
                    unstored[m, b] = False
        put = place.astype(np.float64)
        north = np.where(spawned, (put * zn[None, :, :]).sum(axis=1), north)
        east = np.where(spawned, (put * ze[None, :, :]).sum(axis=1), east)
        vel_n = np.where(spawned, 0.0, vel_n)
        vel_e = np.where(spawned, 0.0, vel_e)
        variance = np.where(spawned, var_obs[None, :], variance)
        doubt = np.where(spawned, var_obs[None, :], doubt)
        bias = np.where(spawned, 0.0, bias)
        count = np.where(spawned, 1, count).astype(np.int32)
        unseen = np.where(spawned, 0.0, unseen)
    # Free slots carry zeros, so that a track's history never leaks into its successor.
    live = count > 0
    out = tracking.Tracks(
        north_m=np.where(live, north, 0.0), east_m=np.where(live, east, 0.0),
        vel_north_m_s=np.where(live, vel_n, 0.0), vel_east_m_s=np.where(live, vel_e, 0.0),
        variance_m2=np.where(live, variance, 0.0), count=count,
        unseen_s=np.where(live, unseen, 0.0), doubt_m2=np.where(live, doubt, 0.0),
        bias_m=np.where(live, bias, 0.0),
    )
    return out, tracking.TrackUpdate(jumps=jumps, suspect=suspect & live, unstored=unstored)
