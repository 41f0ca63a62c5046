"""Running timing statistics without allocation: a fixed-bin histogram per quantity.

``add`` is O(1) on preallocated integer bins (1 µs wide up to ``max_us``, one overflow bin);
percentiles are read by walking the bins, which the status report does at 1 Hz, never the
1 kHz cycle.
"""

from __future__ import annotations

import math


class Histogram:
    """min / mean / max exactly, percentiles to the bin width (µs)."""

    __slots__ = ("bin_us", "bins", "count", "total", "minimum", "maximum")

    def __init__(self, max_us: float = 20_000.0, bin_us: float = 1.0) -> None:
        self.bin_us = bin_us
        self.bins = [0] * (int(max_us / bin_us) + 2)
        self.reset()

    def reset(self) -> None:
        for i in range(len(self.bins)):
            self.bins[i] = 0
        self.count = 0
        self.total = 0.0
        self.minimum = math.inf
        self.maximum = -math.inf

    def add(self, value_us: float) -> None:
        k = int(value_us / self.bin_us) if value_us > 0.0 else 0
        last = len(self.bins) - 1
        self.bins[k if k < last else last] += 1
        self.count += 1
        self.total += value_us
        if value_us < self.minimum:
            self.minimum = value_us
        if value_us > self.maximum:
            self.maximum = value_us

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan

    def percentile(self, q: float) -> float:
        """Upper edge of the bin holding the q-th fraction (0 < q ≤ 1); NaN when empty;
        the exact maximum when it falls in the overflow bin."""
        if not self.count:
            return math.nan
        need = q * self.count
        running = 0
        last = len(self.bins) - 1
        for k, c in enumerate(self.bins):
            running += c
            if running >= need:
                return self.maximum if k == last else min((k + 1) * self.bin_us, self.maximum)
        return self.maximum

    def summary(self) -> dict[str, float]:
        return {"min": self.minimum if self.count else math.nan, "mean": self.mean,
                "p50": self.percentile(0.5), "p99": self.percentile(0.99),
                "max": self.maximum if self.count else math.nan, "count": self.count}
