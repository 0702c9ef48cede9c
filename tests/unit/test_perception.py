"""The perception feed: good datagrams, every kind of bad one, ordering and staleness."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.perception import Area, Percept, PerceptionFeed, Rejection, datagram

RING = [[30.0, -20.0], [30.0, 20.0], [60.0, 20.0], [60.0, -20.0]]
AREA = Area((-500.0, -500.0), (500.0, 500.0))


def _doc(**over: object) -> dict[str, object]:
    doc: dict[str, object] = {
        "schema": 1, "drone_id": "uav1", "seq": 1, "stamp_s": 0.5,
        "obstacles": [[10.0, 4.5], [12.0, -3.0]], "drones": [[20.0, 1.0]], "front": [RING],
    }
    doc.update(over)
    return doc


def _bytes(doc: dict[str, object]) -> bytes:
    return json.dumps(doc, allow_nan=True).encode()


def test_good_datagram_becomes_a_percept() -> None:
    feed = PerceptionFeed("uav1", area=AREA)
    got = feed.receive(_bytes(_doc()), 10.0)
    assert isinstance(got, Percept)
    assert got.seq == 1
    assert got.receive_time_s == 10.0
    assert got.stamp_s == 0.5
    assert got.obstacles.shape == (2, 2)
    assert got.drones.shape == (1, 2)
    assert got.front.shape == (4, 2, 2)
    np.testing.assert_array_equal(got.front[0], [[30.0, -20.0], [30.0, 20.0]])
    assert feed.accepted == 1
    assert feed.latest is got


def test_empty_lists_are_fine() -> None:
    feed = PerceptionFeed("uav1")
    got = feed.receive(datagram("uav1", 0, 0.0, [], [], [RING]), 0.0)
    assert isinstance(got, Percept)
    assert got.obstacles.shape == (0, 2)
    assert got.drones.shape == (0, 2)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"{not json", "json"),
        (b"\xff\xfe", "json"),
        (b"[1, 2]", "json"),
        (_bytes(_doc(schema=2)), "schema"),
        (_bytes(_doc(schema=True)), "schema"),
        (_bytes({k: v for k, v in _doc().items() if k != "front"}), "key"),
        (_bytes(_doc(drone_id="uav2")), "drone_id"),
        (_bytes(_doc(seq=-1)), "type"),
        (_bytes(_doc(seq=1.5)), "type"),
        (_bytes(_doc(stamp_s="now")), "type"),
        (_bytes(_doc(stamp_s=float("nan"))), "non_finite"),
        (_bytes(_doc(obstacles=[[float("nan"), 0.0]])), "non_finite"),
        (_bytes(_doc(drones=[[float("inf"), 0.0]])), "non_finite"),
        # An integer beyond any float (json.loads reads any length): once it crashed.
        (_bytes(_doc(obstacles=[[10**400, 0.0]])), "non_finite"),
        (_bytes(_doc(stamp_s=10**400)), "non_finite"),
        (_bytes(_doc(obstacles=[[1.0]])), "type"),
        (_bytes(_doc(obstacles=[["a", 1.0]])), "type"),
        (_bytes(_doc(front=[])), "type"),
        (_bytes(_doc(front=[[[0.0, 0.0], [1.0, 1.0]]])), "type"),
        (_bytes(_doc(obstacles=[[1.0e6, 0.0]])), "area"),
        (_bytes(_doc(front=[[[0.0, 0.0], [0.0, 9e5], [1.0, 1.0]]])), "area"),
        # A front that collapses to fewer than three distinct points.
        (_bytes(_doc(front=[[[5.0, 5.0], [5.0, 5.0], [5.0, 5.0]]])), "front"),
        (_bytes(_doc(front=[[[5.0, 5.0], [6.0, 5.0], [5.0, 5.0], [6.0, 5.0]]])), "front"),
        # A malformed sigma_m.
        (_bytes(_doc(sigma_m="2")), "sigma"),
        (_bytes(_doc(sigma_m=True)), "sigma"),
        (_bytes(_doc(sigma_m=-0.5)), "sigma"),
        (_bytes(_doc(sigma_m=float("nan"))), "sigma"),
        (_bytes(_doc(sigma_m=float("inf"))), "sigma"),
        (_bytes(_doc(sigma_m=[1.0])), "sigma"),
        # drone_ids that do not say which drone each entry is.
        (_bytes(_doc(drone_ids=[2, 3])), "drone_ids"),
        (_bytes(_doc(drone_ids=["uav2"])), "drone_ids"),
        (_bytes(_doc(drone_ids=[0])), "drone_ids"),
        (_bytes(_doc(drone_ids=2)), "drone_ids"),
    ],
)
def test_bad_datagrams_are_counted_and_dropped(data: bytes, reason: str) -> None:
    feed = PerceptionFeed("uav1", area=AREA)
    got = feed.receive(data, 3.0)
    assert isinstance(got, Rejection)
    assert got.reason == reason, got.detail
    assert feed.rejected[reason] == 1
    assert feed.latest is None
    assert feed.accepted == 0


def test_seq_must_increase() -> None:
    feed = PerceptionFeed("uav1")
    assert isinstance(feed.receive(_bytes(_doc(seq=5)), 0.0), Percept)
    dup = feed.receive(_bytes(_doc(seq=5)), 0.1)
    old = feed.receive(_bytes(_doc(seq=4)), 0.2)
    assert isinstance(dup, Rejection)
    assert dup.reason == "seq"
    assert isinstance(old, Rejection)
    assert old.reason == "seq"
    assert feed.latest is not None
    assert feed.latest.seq == 5
    assert isinstance(feed.receive(_bytes(_doc(seq=9)), 0.3), Percept)


def test_staleness_on_our_clock_from_receipt() -> None:
    feed = PerceptionFeed("uav1", stale_after_s=1.0)
    assert not feed.fresh(0.0)
    # The sender's stamp is far in the past: freshness is measured from our receipt.
    feed.receive(_bytes(_doc(stamp_s=-1000.0)), 5.0)
    assert feed.fresh(5.0)
    assert feed.fresh(6.0)
    assert not feed.fresh(6.01)
    assert feed.age_s(6.5) == pytest.approx(1.5)


def test_datagram_round_trip() -> None:
    feed = PerceptionFeed("uav1")
    data = datagram("uav1", 3, 1.25, np.array([[1.0, 2.0]]), np.zeros((0, 2)), [np.array(RING)])
    got = feed.receive(data, 0.0)
    assert isinstance(got, Percept)
    np.testing.assert_array_equal(got.obstacles, [[1.0, 2.0]])


def test_the_last_document_is_kept_for_the_log_accepted_or_not() -> None:
    feed = PerceptionFeed("uav1", area=AREA)
    feed.receive(_bytes(_doc(seq=4)), 1.0)
    assert feed.last_document == _doc(seq=4)
    feed.receive(_bytes(_doc(seq=5, drone_id="uav2")), 1.1)  # parsed, then rejected
    assert feed.last_document is not None
    assert feed.last_document["drone_id"] == "uav2"
    feed.receive(b"{not json", 1.2)
    assert feed.last_document is None


def test_the_optional_keys_are_decoded_and_absent_by_default() -> None:
    feed = PerceptionFeed("uav1", area=AREA)
    plain = feed.receive(_bytes(_doc(seq=1)), 0.0)
    assert isinstance(plain, Percept)
    assert plain.sigma_m is None
    assert plain.drone_ids is None
    full = feed.receive(_bytes(_doc(seq=2, sigma_m=1.5, drone_ids=[3])), 0.1)
    assert isinstance(full, Percept)
    assert full.sigma_m == 1.5
    assert full.drone_ids == (3,)
    zero = feed.receive(_bytes(_doc(seq=3, sigma_m=0)), 0.2)
    assert isinstance(zero, Percept)
    assert zero.sigma_m == 0.0


def test_the_encoder_writes_the_optional_keys_only_when_given() -> None:
    plain = datagram("uav1", 1, 0.0, [], [[1.0, 2.0]], [RING])
    assert b"sigma_m" not in plain
    assert b"drone_ids" not in plain
    full = datagram("uav1", 1, 0.0, [], [[1.0, 2.0]], [RING], sigma_m=0.5, drone_ids=[2])
    got = PerceptionFeed("uav1").receive(full, 0.0)
    assert isinstance(got, Percept)
    assert (got.sigma_m, got.drone_ids) == (0.5, (2,))


def test_datagram_bytes_are_the_whole_objects_json_with_or_without_a_cached_front() -> None:
    from companion.perception import front_json

    rings = [np.array([[30.0, -20.0], [30.1, 20.5], [60.0, 1e-7]])]
    for kw in ({}, {"sigma_m": 1.4142}, {"drone_ids": [1, 3]},
               {"sigma_m": 0.0, "drone_ids": [2, 4]}):
        ids = kw.get("drone_ids")
        drones = [[1.0, -9.8], [0.4, 10.1]] if ids else []
        doc: dict[str, object] = {"schema": 1, "drone_id": "uav2", "seq": 7, "stamp_s": 3.5,
                                  "obstacles": [[10.0, 4.5]], "drones": drones,
                                  "front": [r.tolist() for r in rings], **kw}
        want = json.dumps(doc, separators=(",", ":")).encode()
        assert datagram("uav2", 7, 3.5, [[10.0, 4.5]], drones, rings, **kw) == want
        assert datagram("uav2", 7, 3.5, [[10.0, 4.5]], drones, rings,
                        front_encoded=front_json(rings), **kw) == want


def test_pairs_fast_path_rejects_what_the_checked_path_rejects() -> None:
    feed = PerceptionFeed("uav1", area=AREA)
    for bad, reason in ((True, "type"), ("1", "type"), (None, "type"),
                        (float("nan"), "non_finite")):
        got = feed.receive(_bytes(_doc(obstacles=[[10.0, bad]])), 1.0)
        assert isinstance(got, Rejection)
        assert got.reason == reason
    got = feed.receive(_bytes(_doc(front=[[[30.0, 1.0], [30.0, 1.0], [31.0, 1.0], [30.0, 1.0]]])),
                       1.0)
    assert isinstance(got, Rejection)
    assert got.reason == "front"


def test_a_front_seen_before_keeps_its_segments_and_a_new_one_gets_its_own() -> None:
    feed = PerceptionFeed("uav1", area=AREA)
    first = feed.receive(_bytes(_doc(seq=1)), 0.0)
    again = feed.receive(_bytes(_doc(seq=2)), 0.1)
    moved = [[x + 1.0, y] for x, y in RING]
    other = feed.receive(_bytes(_doc(seq=3, front=[moved])), 0.2)
    back = feed.receive(_bytes(_doc(seq=4, front=[[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
                                                  [[5.0, 5.0], [6.0, 5.0], [5.0, 6.0]]])),
                        0.3)
    assert isinstance(first, Percept)
    assert isinstance(again, Percept)
    assert isinstance(other, Percept)
    assert isinstance(back, Percept)
    np.testing.assert_array_equal(again.front, first.front)
    np.testing.assert_array_equal(other.front[0], [[31.0, -20.0], [31.0, 20.0]])
    assert back.front.shape == (6, 2, 2)
