"""Message latencies of a link in log-spaced bins, for its percentiles.

A :class:`LatencyHistogram` counts every delivered message's latency (send to delivery) in
0.5 %-wide logarithmic bins from 1 us to 1000 s (bin 0: below 1 us, the last: above); the
percentiles are the bins' geometric centres (at most 0.25 % off), the maximum is exact.
"""

from __future__ import annotations

import math

import numpy as np

_HIST_FLOOR_S = 1e-6
_HIST_RATIO = 1.005
_HIST_INV_LN = 1.0 / math.log(_HIST_RATIO)
_HIST_BINS = int(math.log(1e3 / _HIST_FLOOR_S) * _HIST_INV_LN) + 2


class LatencyHistogram:
    """The latencies of one link's delivered messages."""

    def __init__(self) -> None:
        self._hist = np.zeros(_HIST_BINS, dtype=np.int64)
        self._lo = _HIST_BINS  # the non-empty bins lie in [lo, hi]
        self._hi = -1
        self.max_s = 0.0

    def add(self, delivered_s: float, sent_s: list[float]) -> None:
        """The messages sent at ``sent_s``, delivered (in one datagram) at ``delivered_s``."""
        hist = self._hist
        top = _HIST_BINS - 1
        for s in sent_s:
            lat = delivered_s - s
            if lat > self.max_s:
                self.max_s = lat
            if lat < _HIST_FLOOR_S:
                k = 0
            else:
                k = int(math.log(lat / _HIST_FLOOR_S) * _HIST_INV_LN) + 1
                if k > top:
                    k = top
            hist[k] += 1
            if k < self._lo:
                self._lo = k
            if k > self._hi:
                self._hi = k

    def percentiles_ms(self, qs: tuple[float, ...]) -> list[float]:
        """Latency percentiles (bin geometric centres), ms, for ascending ``qs``."""
        lo, hi = self._lo, self._hi
        if hi < 0:
            return [0.0] * len(qs)
        cumulative = self._hist[lo : hi + 1].cumsum()  # (the bins outside are empty)
        total = int(cumulative[-1])
        # the first bin whose cumulative count reaches q of the total (at least the first
        # non-empty bin, which a target of half a count finds)
        targets = np.maximum(np.asarray(qs) * total, 0.5)
        bins = (np.searchsorted(cumulative, targets) + lo).tolist()
        return [0.0 if k == 0 else _HIST_FLOOR_S * _HIST_RATIO ** (k - 0.5) * 1e3 for k in bins]
