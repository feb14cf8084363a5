"""DurationHistogram's Prometheus-style form: cumulative counts at the bucket bounds match counting directly."""

from __future__ import annotations

import numpy as np
import pytest

from fasmc_hil.run_metrics import TIMING_BUCKETS_S, DurationHistogram


def test_cumulative_buckets_count_the_cycles_below_each_bound_and_all_of_them_at_inf() -> None:
    rng = np.random.default_rng(3)
    durations_s = np.concatenate([rng.exponential(2e-4, 5_000), [np.nan, -1e-7, 0.05]])  # NaN, early, overflow
    histogram = DurationHistogram()
    for chunk in np.array_split(durations_s, 7):
        histogram.update(chunk)
    buckets = histogram.cumulative_buckets()
    finite = np.maximum(durations_s[np.isfinite(durations_s)], 0.0)
    assert buckets["le_s"] == list(TIMING_BUCKETS_S)
    binned_us = np.floor(finite / 1e-6)  # the histogram's 1 µs bins: exact on the bounds' grid
    assert buckets["cumulative"][:-1] == [int(np.sum(binned_us < round(b * 1e6))) for b in TIMING_BUCKETS_S]
    assert buckets["cumulative"][-1] == finite.size == histogram.summary_us()["n"]
    assert buckets["cumulative"] == sorted(buckets["cumulative"])
    assert buckets["sum_s"] == pytest.approx(finite.sum())


def test_an_empty_histogram_has_zero_counts() -> None:
    buckets = DurationHistogram().cumulative_buckets((1e-6, 2e-6))
    assert buckets == {"le_s": [1e-6, 2e-6], "cumulative": [0, 0, 0], "sum_s": 0.0}


@pytest.mark.parametrize("bounds_s", [(1e-5, 5e-6), (0.0,), (0.03,)])
def test_bounds_off_the_histogram_are_refused(bounds_s: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="bounds_s"):
        DurationHistogram().cumulative_buckets(bounds_s)
