"""A device's own clock mapped onto the host's: the least delay seen.

A device that stamps its samples with its own clock (the I/O node's 1 ms tick, the Bota
sensor's µs counter) says when each sample was taken; the host knows when it arrived. The
offset between the two clocks is taken as the least delay seen (arrival − source time),
allowed to grow by :data:`CLOCK_SKEW` per second of source time (two ±100 ppm crystals
drift apart at most that fast), and falling at once to any sample that came with less
delay. A sample's host time is then its source time plus the offset: never younger than
its arrival, as old as the device latched it, and spaced by the device's clock — a host
that reads late or jitters cannot make old data look fresh or slow data look fast.
Allocation-free: plain floats, updated in place.
"""

from __future__ import annotations

import math

CLOCK_SKEW = 2e-4


class LeastDelayClock:
    __slots__ = ("offset_s", "_source_s")

    def __init__(self) -> None:
        self.offset_s = math.inf           # host time − source time (inf: nothing seen)
        self._source_s = -math.inf         # the newest source time the offset was set at

    def reset(self) -> None:
        """Forget the mapping (the host's clock stepped, or the device restarted)."""
        self.offset_s = math.inf
        self._source_s = -math.inf

    def observe(self, source_s: float, arrival_s: float, follow: bool = False) -> None:
        """A sample taken at ``source_s`` (device clock, s) arrived at ``arrival_s``.
        ``follow``: take this sample's delay as it is (re-learning after a clock step,
        when earlier arrivals were stamped in another base)."""
        delay = arrival_s - source_s
        offset = self.offset_s
        if offset == math.inf or follow:
            self.offset_s = delay
            self._source_s = source_s
            return
        if source_s > self._source_s:
            offset += CLOCK_SKEW * (source_s - self._source_s)
            self._source_s = source_s
        self.offset_s = delay if delay < offset else offset

    def host_time(self, source_s: float) -> float:
        """Host-clock time of a source time (−inf before any sample)."""
        offset = self.offset_s
        return -math.inf if offset == math.inf else source_s + offset
