"""Seeded standard-normal draws for the simulator's sensor noise, made in blocks.

``random.Random.gauss`` costs about 1.2 µs a draw, and the simulator draws a dozen per
cycle (six F/T channels, the encoders' edge jitter): a tenth of a sweep's time. Here a
seeded numpy generator fills one preallocated block in place (``out=``: no array is made
after start-up) and the draws are read from it through a memoryview, which hands out plain
floats.
"""

from __future__ import annotations

import hashlib

import numpy as np

BLOCK = 4096


class NormalStream:
    """Standard normal draws from their own seeded stream: PCG64 with a seed hashed from
    the text, so the same seed text gives the same draws, whatever the block size, with
    the same NumPy (NumPy keeps PCG64 stable but does not promise ``standard_normal``'s
    stream across versions)."""

    __slots__ = ("_gen", "_block", "_view", "_next")

    def __init__(self, seed_text: str, block: int = BLOCK) -> None:
        seed = int.from_bytes(hashlib.sha256(seed_text.encode()).digest()[:8], "little")
        self._gen = np.random.Generator(np.random.PCG64(seed))
        self._block = np.empty(block, dtype=np.float64)
        self._view = memoryview(self._block.data)    # the block's buffer: plain floats
        self._next = block                     # empty: the first draw fills the block

    def draw(self) -> float:
        """One standard normal draw."""
        k = self._next
        if k == len(self._view):
            self._gen.standard_normal(out=self._block)
            k = 0
        self._next = k + 1
        return self._view[k]
