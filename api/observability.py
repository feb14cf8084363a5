"""Prometheus figures of the service: runs by state, the active runs' loop figures, HTTP requests.

Each app has its own registry (several apps can live in one process, as in the tests). Run figures are read
at scrape time from the latest ~1 Hz snapshot a run reported, so the reader threads only store a dict.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector

from api.states import RUN_STATES


class RunObserver(Collector):
    """Holds each active run's latest metrics snapshot and exposes it as Prometheus metric families."""

    def __init__(self, count_runs_by_state: Callable[[], Mapping[str, int]]) -> None:
        self._count_runs_by_state = count_runs_by_state
        self._lock = threading.Lock()
        self._snapshots: dict[str, dict[str, Any]] = {}

    def snapshot(self, run_id: str, snapshot: dict[str, Any]) -> None:
        with self._lock:
            self._snapshots[run_id] = snapshot

    def run_ended(self, run_id: str) -> None:
        with self._lock:
            self._snapshots.pop(run_id, None)

    def collect(self) -> Iterator[Metric]:
        counts = self._count_runs_by_state()
        runs = GaugeMetricFamily("fasmc_runs", "Runs recorded, by state", labels=["state"])
        for state in RUN_STATES:
            runs.add_metric([state], counts.get(state, 0))
        yield runs
        with self._lock:
            snapshots = dict(self._snapshots)
        yield from active_run_families(snapshots)


def _histogram(name: str, documentation: str, key: str, snapshots: dict[str, dict[str, Any]]) -> Metric:
    family = HistogramMetricFamily(name, documentation, labels=["run_id"])
    for run_id, snapshot in snapshots.items():
        histogram = snapshot.get(key)
        if not histogram:
            continue
        cumulative, buckets = 0, []
        for upper_s, count in zip(histogram["upper_bounds_s"], histogram["counts"], strict=True):
            cumulative += int(count)
            buckets.append((repr(float(upper_s)) if upper_s != float("inf") else "+Inf", cumulative))
        if buckets[-1][0] != "+Inf":
            buckets.append(("+Inf", cumulative))
        family.add_metric([run_id], buckets, sum_value=float(histogram.get("sum_s", 0.0)))
    return family


_RUN_COUNTERS = (
    ("fasmc_loop_overruns", "Loop periods that overran their deadline (active run)", "overruns"),
    ("fasmc_frames_lost", "Feedback frames lost (alive-counter gaps, active run)", "frames_lost"),
    ("fasmc_frames_rejected", "Frames rejected as malformed (active run)", "frames_rejected"),
    ("fasmc_safety_trips", "Safety-layer trips (active run)", "safety_trips"),
)


def active_run_families(snapshots: dict[str, dict[str, Any]]) -> Iterator[Metric]:
    """Metric families of the active runs' snapshots (pure: snapshots in, families out)."""
    yield _histogram(
        "fasmc_loop_period_error_seconds", "Loop period error of the active run", "period_error_histogram", snapshots
    )
    yield _histogram(
        "fasmc_loop_compute_time_seconds", "Loop compute time of the active run", "compute_time_histogram", snapshots
    )
    for name, documentation, key in _RUN_COUNTERS:
        family = CounterMetricFamily(name, documentation, labels=["run_id"])
        for run_id, snapshot in snapshots.items():
            if key in snapshot:
                family.add_metric([run_id], float(snapshot[key]))
        yield family


class HttpMetrics:
    """Request counts and latencies by method, route template and status."""

    def __init__(self, registry: CollectorRegistry) -> None:
        self.requests = Counter(
            "fasmc_http_requests", "HTTP requests handled", ["method", "route", "status"], registry=registry
        )
        self.latency = Histogram(
            "fasmc_http_request_duration_seconds", "HTTP request handling time", ["method", "route"],
            registry=registry,
        )

    def observe(self, method: str, route: str, status: int, duration_s: float) -> None:
        self.requests.labels(method, route, str(status)).inc()
        self.latency.labels(method, route).observe(duration_s)
