"""The vehicle's own horizontal position and yaw over the last moments, so that a range
reading is placed from where the vehicle was when it was taken (the message's time), not
where it is when the message is read.

Fed with the vehicle's LOCAL_POSITION_NED (position), ATTITUDE (yaw) and GLOBAL_POSITION_INT
(``hdg``, the yaw when ATTITUDE is not streamed, as at bring-up), all stamped with the
autopilot's ``time_boot_ms``. A reading whose stamp is on the same clock (``time_usec`` since
boot) is placed by interpolation; a stamp on another clock (UNIX time) or outside the kept
history takes the newest pose, if that is fresh.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

HISTORY_S = 2.0  # how much pose history is kept (autopilot time)
#: A reading stamped this far outside the history is on another clock or too old to place
#: by interpolation.
MATCH_SLACK_S = 0.25
UNKNOWN_HDG = 65535  # GLOBAL_POSITION_INT.hdg: UINT16_MAX, unknown


@dataclass(frozen=True, slots=True)
class Pose:
    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float | None  # clockwise from north; None: unknown (or no longer fresh)


@dataclass
class PoseHistory:
    stale_s: float = 1.0
    _pos: deque[tuple[float, float, float, float]] = field(default_factory=deque)  # boot_s, n, e, d
    _yaw: deque[tuple[float, float]] = field(default_factory=deque)  # boot_s, yaw_rad
    _last_attitude_receive_s: float = -math.inf  # ATTITUDE's yaw, while fresh, wins over hdg
    _last_receive_s: float = -math.inf
    _last_yaw_receive_s: float = -math.inf

    def receive(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            t = msg.time_boot_ms / 1000.0
            sample = (t, float(msg.x), float(msg.y), float(msg.z))
            if not all(math.isfinite(v) for v in sample[1:]):
                return
            _push(self._pos, sample)
            self._last_receive_s = now_s
        elif kind == "ATTITUDE":
            yaw = float(msg.yaw)
            if math.isfinite(yaw):
                self._last_attitude_receive_s = now_s
                _push(self._yaw, (msg.time_boot_ms / 1000.0, yaw))
                self._last_yaw_receive_s = now_s
        elif (kind == "GLOBAL_POSITION_INT"
              and now_s - self._last_attitude_receive_s > self.stale_s):
            # hdg while no ATTITUDE is fresh: bring-up turns ATTITUDE off after the autopilot
            # has sent a few (a source that stopped must not silence the one still coming).
            hdg = int(msg.hdg)
            if hdg != UNKNOWN_HDG:
                _push(self._yaw, (msg.time_boot_ms / 1000.0,
                                  math.radians(hdg / 100.0)))
                self._last_yaw_receive_s = now_s

    def fresh(self, now_s: float) -> bool:
        return now_s - self._last_receive_s <= self.stale_s

    def at(self, boot_s: float | None, now_s: float) -> Pose | None:
        """The pose at autopilot time ``boot_s`` (None: unknown, take the newest); None when
        there is no fresh pose to place a reading from."""
        if not self._pos or not self.fresh(now_s):
            return None
        yaw: float | None = None  # a body-frame reading cannot be turned without it
        if self._yaw and now_s - self._last_yaw_receive_s <= self.stale_s:
            yaw = _nearest(self._yaw, boot_s)
        p = self._pos
        if boot_s is None or not (p[0][0] - MATCH_SLACK_S <= boot_s <= p[-1][0] + MATCH_SLACK_S):
            _, n, e, d = p[-1]
            return Pose(n, e, d, yaw)
        times = [s[0] for s in p]
        i = bisect.bisect_left(times, boot_s)
        if i <= 0:
            _, n, e, d = p[0]
        elif i >= len(p):
            _, n, e, d = p[-1]
        else:
            (t0, n0, e0, d0), (t1, n1, e1, d1) = p[i - 1], p[i]
            w = 0.0 if t1 <= t0 else (boot_s - t0) / (t1 - t0)
            n, e, d = n0 + w * (n1 - n0), e0 + w * (e1 - e0), d0 + w * (d1 - d0)
        return Pose(n, e, d, yaw)

    def newest(self, now_s: float) -> Pose | None:
        return self.at(None, now_s)


def _push(q: Any, sample: tuple[float, ...]) -> None:
    if q and sample[0] < q[-1][0] - MATCH_SLACK_S:
        q.clear()  # the autopilot rebooted (its boot clock went back): the history is void
    elif q and sample[0] < q[-1][0]:
        return  # out of order: keep the history sorted
    q.append(sample)
    while q and q[-1][0] - q[0][0] > HISTORY_S:
        q.popleft()


def _nearest(q: deque[tuple[float, float]], boot_s: float | None) -> float:
    """The yaw at ``boot_s``: interpolated along the shorter arc between the samples around
    it (hdg comes at 5 Hz), the newest one when there is nothing to interpolate."""
    if boot_s is None or len(q) < 2 or boot_s >= q[-1][0]:
        return q[-1][1]
    if boot_s <= q[0][0]:
        return q[0][1]
    times = [s[0] for s in q]
    i = bisect.bisect_left(times, boot_s)
    (t0, y0), (t1, y1) = q[i - 1], q[i]
    if t1 <= t0:
        return y1
    turn = (y1 - y0 + math.pi) % (2.0 * math.pi) - math.pi
    return y0 + (boot_s - t0) / (t1 - t0) * turn


__all__ = ["Pose", "PoseHistory"]
