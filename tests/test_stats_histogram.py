"""gateway.stats.Histogram: percentiles by numpy over the int64 bins equal the definition (a walk over the bins)."""
from __future__ import annotations

import math
import random

import numpy as np

from gateway.stats import Histogram


def _walk(h: Histogram, q: float) -> float:
    """The definition: the lower edge of the first bin whose cumulative count reaches the rank."""
    if h.n == 0:
        return math.nan
    rank = max(1, math.ceil(q / 100.0 * h.n))
    acc = 0
    for i, c in enumerate(h.counts):
        acc += c
        if acc >= rank:
            return float(h.max) if i >= h.nbins else float(min(i * h.bin_ns, h.max))
    return float(h.max)


def test_percentiles_equal_the_bin_walk_on_random_histograms():
    rng = random.Random(2)
    for trial in range(120):
        h = Histogram(max_ns=rng.choice([5000, 1_000_000]), bin_ns=rng.choice([1000, 70]))
        for _ in range(rng.randint(1, 300)):
            h.add(rng.choice([rng.randint(-10, 30000), rng.randint(0, 10**8)]))   # overflows too
        if trial % 2:
            h.add_array(np.array([rng.randint(-5, 10**7) for _ in range(50)]))
        if trial % 3 == 0:
            g = Histogram(max_ns=h.nbins * h.bin_ns - h.bin_ns, bin_ns=h.bin_ns)
            g.add(rng.randint(0, 10**6))
            h.merge(g)
        for q in (0.1, 1, 50, 99, 99.9, 100):
            assert h.percentile_ns(q) == _walk(h, q), (trial, q)


def test_an_empty_histogram_has_no_percentile():
    assert math.isnan(Histogram().percentile_ns(50))
