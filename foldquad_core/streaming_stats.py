"""Percentiles of an unbounded stream in constant memory (timing figures of long sessions).

A process that runs until it is stopped cannot keep every tick's compute time or jitter
to take percentiles at exit. :class:`LogHistogram` counts samples in geometric bins
(ratio ``1 + relative_resolution``), so a percentile is known to within half a bin
(±0.5 % by default) whatever the number of samples, in a fixed ~20 kB.
"""

from __future__ import annotations

import math

import numpy as np


class LogHistogram:
    """Counts of non-negative samples in geometric bins from ``lowest`` to ``highest``.

    Parameters
    ----------
    lowest, highest : float
        Range of the bins (same unit as the samples); samples below ``lowest`` (and 0)
        count in the first bin, above ``highest`` in the last.
    relative_resolution : float
        Bin width relative to its lower edge.
    """

    def __init__(self, lowest: float = 0.01, highest: float = 1e9, relative_resolution: float = 0.01) -> None:
        if not (0.0 < lowest < highest and relative_resolution > 0.0):
            raise ValueError("need 0 < lowest < highest and relative_resolution > 0")
        self.lowest = float(lowest)
        self._log_ratio = math.log1p(relative_resolution)
        self._ratio = 1.0 + relative_resolution
        self.n_bins = int(math.ceil(math.log(highest / lowest) / self._log_ratio)) + 1
        self.counts = np.zeros(self.n_bins, dtype=np.int64)
        self.count = 0
        self.max = -math.inf
        self.min = math.inf

    def add(self, value: float) -> None:
        """Count one sample (NaN and negative values are ignored)."""
        if not value >= 0.0:      # also False for NaN
            return
        if value > self.lowest:
            i = int(math.log(value / self.lowest) / self._log_ratio)
            if i >= self.n_bins:
                i = self.n_bins - 1
        else:
            i = 0
        self.counts[i] += 1
        self.count += 1
        if value > self.max:
            self.max = value
        if value < self.min:
            self.min = value

    def percentile(self, q: float) -> float | None:
        """The q-th percentile (0–100): the geometric centre of its bin, clipped to [min, max]."""
        if self.count == 0:
            return None
        rank = q / 100.0 * self.count
        i = int(np.searchsorted(np.cumsum(self.counts), max(rank, 1e-9), side="left"))
        centre = self.lowest * self._ratio ** (i + 0.5)
        return float(min(max(centre, self.min), self.max))





class RunningStats:
    """Count, mean, min and max of a stream in constant memory."""

    def __init__(self) -> None:
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, value: float) -> None:
        v = float(value)
        self.count += 1
        self.total += v
        if v < self.min:
            self.min = v
        if v > self.max:
            self.max = v

    @property
    def mean(self) -> float | None:
        return self.total / self.count if self.count else None
__all__ = ["LogHistogram", "RunningStats"]
