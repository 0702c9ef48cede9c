"""The mock link's fault model: sans-I/O decisions drawn from one seeded random source.

``Faults`` says what the link does wrong (all times in sim seconds); ``FaultModel`` makes the
per-frame decisions, every random draw from one ``numpy.random.Generator`` seeded once, so
the same seed and the same sequence of questions give the same faults:

- ``drops_datagram(now_s)``: an incoming UDP datagram is lost (silent window, or ``loss_p``);
- ``silent(now_s)``: the link carries nothing in either direction (TCP input checks this);
- ``deliver(data, now_s) -> Delivery | None``: one outgoing frame to one peer: lost (None),
  or its bytes (one byte replaced with ``corrupt_p``) and the sim delay before sending
  (``delay_ms``, and with ``reorder_p`` 1-3 extra delays, so later frames overtake it);
- ``withholds_ack(command)``: the command is executed but its COMMAND_ACK never sent.

A probability of 0 draws nothing, so turning one fault off leaves the others' draws as they
were. GPS outages are not link faults: they belong to the vehicle (``Vehicle(gps_outages=)``).
A perception stall is the world's: ``Window``s in which no perception datagram goes out
(``stalled``), as when the perception process hangs; the world keeps moving meanwhile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Faults:
    """Link faults. Probabilities per frame (out) or datagram (in); times in sim seconds."""

    loss_p: float = 0.0
    delay_ms: float = 0.0
    reorder_p: float = 0.0  # a frame held back by 1-3 extra delays, so later ones overtake
    corrupt_p: float = 0.0  # one byte of the frame replaced by a random byte
    silent_start_s: float | None = None  # the link carries nothing in either direction
    silent_duration_s: float = 0.0
    unacked_commands: frozenset[int] = frozenset()  # executed, but the ACK is never sent

    def silent(self, now_s: float) -> bool:
        start = self.silent_start_s
        return start is not None and start <= now_s < start + self.silent_duration_s


NO_FAULTS = Faults()


@dataclass(frozen=True, slots=True)
class Window:
    """A sim-time window ``[start_s, start_s + duration_s)``."""

    start_s: float
    duration_s: float

    def contains(self, now_s: float) -> bool:
        return self.start_s <= now_s < self.start_s + self.duration_s


def stalled(windows: tuple[Window, ...], now_s: float) -> bool:
    """Perception stall: no datagram goes out at ``now_s`` (inside any of ``windows``)."""
    return any(w.contains(now_s) for w in windows)


@dataclass(frozen=True, slots=True)
class Delivery:
    """One outgoing frame as the link delivers it."""

    data: bytes
    delay_s: float  # sim seconds before it is sent
    corrupted: bool


class FaultModel:
    """The decisions for ``faults`` (replaceable at run time: ``model.faults = ...``)."""

    def __init__(self, faults: Faults = NO_FAULTS, seed: int = 0) -> None:
        self.faults = faults
        self._rng = np.random.default_rng(seed)

    @property
    def faults(self) -> Faults:
        return self._faults

    @faults.setter
    def faults(self, faults: Faults) -> None:
        self._faults = faults
        # No fault that acts on frames: deliver() would pass every frame at once, unchanged,
        # drawing nothing, so a sender may skip it.
        self.clean = (faults.loss_p <= 0.0 and faults.corrupt_p <= 0.0
                      and faults.reorder_p <= 0.0 and faults.delay_ms <= 0.0
                      and faults.silent_start_s is None)

    def _chance(self, p: float) -> bool:
        return p > 0.0 and float(self._rng.random()) < p

    def silent(self, now_s: float) -> bool:
        return self.faults.silent(now_s)

    def drops_datagram(self, now_s: float) -> bool:
        f = self.faults
        return f.silent(now_s) or self._chance(f.loss_p)

    def deliver(self, data: bytes, now_s: float) -> Delivery | None:
        f = self.faults
        if f.silent(now_s) or self._chance(f.loss_p):
            return None
        corrupted = self._chance(f.corrupt_p)
        if corrupted:
            buf = bytearray(data)
            buf[int(self._rng.integers(len(buf)))] = int(self._rng.integers(256))
            data = bytes(buf)
        delay_s = f.delay_ms / 1000.0
        if self._chance(f.reorder_p):
            delay_s += max(delay_s, 0.01) * float(self._rng.integers(1, 4))
        return Delivery(data, delay_s, corrupted)

    def withholds_ack(self, command: int) -> bool:
        return command in self.faults.unacked_commands


__all__ = ["NO_FAULTS", "Delivery", "FaultModel", "Faults", "Window", "stalled"]
