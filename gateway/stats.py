"""Loop statistics with constant memory and O(1) per-cycle cost.

:class:`Histogram` counts values in 1-microsecond bins (plus an overflow bin; the exact maximum is
kept separately), so percentiles of an arbitrarily long run cost nothing per cycle and stay exact to
1 us.  :class:`Counters` counts events by name (reject reasons, send errors, ...).
"""
from __future__ import annotations

import math
from array import array

import numpy as np


class Histogram:
    """Histogram of non-negative nanosecond values in ``bin_ns`` bins up to ``max_ns``."""

    __slots__ = ("bin_ns", "nbins", "counts", "n", "total", "max", "min", "overflow")

    def __init__(self, max_ns: int = 20_000_000, bin_ns: int = 1000):
        self.bin_ns = int(bin_ns)
        self.nbins = int(max_ns // bin_ns) + 1
        # last = overflow; an int64 array, not a list: the cyclic garbage collector does not traverse it
        # (a list of 20,001 ints is visited element by element by every collection that sees it)
        self.counts = array("q", (0,)) * (self.nbins + 1)
        self.n = 0
        self.total = 0
        self.max = 0
        self.min: int | None = None
        self.overflow = 0

    def add(self, v: int) -> None:
        if v < 0:
            v = 0
        i = v // self.bin_ns
        if i >= self.nbins:
            i = self.nbins
            self.overflow += 1
        self.counts[i] += 1
        self.n += 1
        self.total += v
        if v > self.max:
            self.max = v
        if self.min is None or v < self.min:
            self.min = v

    def add_array(self, values_ns) -> None:
        """Add many values at once (a numpy array of ns; negative entries are ignored)."""
        v = np.asarray(values_ns, dtype=np.int64)
        v = v[v >= 0]
        if not v.size:
            return
        idx = np.minimum(v // self.bin_ns, self.nbins)
        counts = np.bincount(idx, minlength=self.nbins + 1)
        np.frombuffer(self.counts, dtype=np.int64)[:] += counts
        self.n += int(v.size)
        self.total += int(v.sum())
        self.overflow += int(counts[self.nbins])
        self.max = max(self.max, int(v.max()))
        mn = int(v.min())
        self.min = mn if self.min is None else min(self.min, mn)

    def merge(self, other: Histogram) -> None:
        assert other.bin_ns == self.bin_ns and other.nbins == self.nbins
        np.frombuffer(self.counts, dtype=np.int64)[:] += np.frombuffer(other.counts, dtype=np.int64)
        self.n += other.n
        self.total += other.total
        self.overflow += other.overflow
        self.max = max(self.max, other.max)
        if other.min is not None:
            self.min = other.min if self.min is None else min(self.min, other.min)

    def percentile_ns(self, q: float) -> float:
        """Lower edge of the 1-us bin holding the q-th percentile (0 < q <= 100): exact to one bin."""
        if self.n == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * self.n))
        # only the bins up to the maximum's (the overflow bin included if the maximum is in it) can count
        hi = min(self.nbins, self.max // self.bin_ns) + 1
        cum = np.cumsum(np.frombuffer(self.counts, dtype=np.int64)[:hi])
        i = int(np.searchsorted(cum, rank))          # the first bin whose cumulative count reaches rank
        if i >= self.nbins:
            return float(self.max)
        # values in bin i are in [i*bin, (i+1)*bin); a 0-lateness bin reports 0
        return float(min(i * self.bin_ns, self.max))

    def summary_us(self, qs=(50, 99, 99.9)) -> dict:
        out: dict[str, float | None] = {"n": self.n}
        for q in qs:
            key = f"p{q:g}"
            v = self.percentile_ns(q)
            out[key + "_us"] = None if math.isnan(v) else round(v / 1000.0, 1)
        out["max_us"] = round(self.max / 1000.0, 1) if self.n else None
        out["mean_us"] = round(self.total / self.n / 1000.0, 2) if self.n else None
        if self.overflow:
            out["overflow"] = self.overflow
        return out


def percentiles_us(values_ns, qs=(50, 99, 99.9)) -> dict:
    """Exact percentiles of a numpy array of ns values (for the bare loop)."""
    v = np.asarray(values_ns, dtype=np.int64)
    out: dict[str, float | None] = {"n": int(v.size)}
    for q in qs:
        out[f"p{q:g}_us"] = round(float(np.percentile(v, q, method="higher")) / 1000.0, 1) if v.size else None
    out["max_us"] = round(float(v.max()) / 1000.0, 1) if v.size else None
    out["mean_us"] = round(float(v.mean()) / 1000.0, 2) if v.size else None
    return out


class Counters(dict):
    """A dict of event name -> count with ``inc``."""

    def inc(self, key, n: int = 1) -> None:
        self[key] = self.get(key, 0) + n
