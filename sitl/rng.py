"""Standard normal draws of a numpy Generator, taken from it in blocks.

A plant step needs a handful of draws per sensor and from the turbulence; asking the
Generator for each handful costs ~1 us, asking for a block of them and handing them out
in order costs a tenth of that. The sequence is exactly the one-draw-at-a-time sequence
(numpy fills an array with the same successive draws), so seeded streams do not change;
only the Generator's own state runs ahead of what has been handed out.
"""

from __future__ import annotations

import numpy as np

__all__ = ["NormalStream"]


class NormalStream:
    """Successive standard normal draws of ``rng``, ``block`` at a time from it."""

    __slots__ = ("_rng", "_block", "_buf", "_i")

    def __init__(self, rng: np.random.Generator, block: int = 1024) -> None:
        self._rng = rng
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def take(self, n: int) -> list[float]:
        """The next ``n`` draws."""
        i = self._i
        j = i + n
        if j > len(self._buf):
            self._buf = self._buf[i:] + self._rng.standard_normal(max(self._block, n)).tolist()
            i, j = 0, n
        self._i = j
        return self._buf[i:j]

    def one(self) -> float:
        """The next draw."""
        i = self._i
        if i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]
