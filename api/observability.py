"""Prometheus figures of the service: runs by state, the active runs' loop timing and counters, HTTP requests.

Each app has its own registry (several apps can live in one process, as in the tests). Loop timing comes from
the per-cycle `period_error_s` and `compute_s` columns the run appends to its trace.csv, read incrementally by
the run's reader thread about once a second; counters come from the run's ~1 Hz metrics snapshot.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector

from api.states import RUN_STATES

#: Histogram bucket upper bounds (s) for loop period error and compute time; +Inf is implicit.
TIMING_BUCKETS_S = (5e-6, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2)
TIMING_COLUMNS = {"period_error": "period_error_s", "compute_time": "compute_s"}
_MAX_TAIL_BYTES = 8 << 20


class TraceTimingTail:
    """Reads the timing columns of the rows appended to a trace.csv since the previous call (whole lines only)."""

    def __init__(self, path: Path) -> None:
        self._path = path
        self._offset = 0
        self._columns: list[str] | None = None

    def poll(self) -> dict[str, np.ndarray]:
        """{"period_error": seconds, "compute_time": seconds} of the new rows (empty dict when none)."""
        try:
            with self._path.open("rb") as trace:
                trace.seek(self._offset)
                data = trace.read(_MAX_TAIL_BYTES)
        except FileNotFoundError:
            return {}
        data = data[: data.rfind(b"\n") + 1]
        self._offset += len(data)
        if self._columns is None and data:
            header, _, data = data.partition(b"\n")
            self._columns = header.decode().strip().split(",")
        wanted = [column for column in TIMING_COLUMNS.values() if column in (self._columns or ())]
        if not data or not wanted:
            return {}
        table = pa_csv.read_csv(
            pa.py_buffer(data),
            read_options=pa_csv.ReadOptions(column_names=self._columns),
            convert_options=pa_csv.ConvertOptions(
                include_columns=wanted, column_types={column: pa.float64() for column in wanted}
            ),
        )
        return {
            name: table[column].to_numpy(zero_copy_only=False)
            for name, column in TIMING_COLUMNS.items()
            if column in wanted
        }


@dataclass
class TimingHistogram:
    """Cumulative Prometheus-style buckets of durations (s); NaNs (cycles without a figure) are skipped."""

    counts: np.ndarray = field(default_factory=lambda: np.zeros(len(TIMING_BUCKETS_S) + 1, dtype=np.int64))
    sum_s: float = 0.0

    def add(self, values_s: np.ndarray) -> None:
        values_s = values_s[np.isfinite(values_s)]
        indices = np.searchsorted(TIMING_BUCKETS_S, values_s, side="left")  # le semantics: v <= bound
        self.counts += np.bincount(indices, minlength=self.counts.size)
        self.sum_s += float(values_s.sum())

    def buckets(self) -> list[tuple[str, float]]:
        cumulative = np.cumsum(self.counts)
        bounds = [repr(bound) for bound in TIMING_BUCKETS_S] + ["+Inf"]
        return list(zip(bounds, cumulative.tolist(), strict=True))


@dataclass
class _RunFigures:
    tail: TraceTimingTail
    snapshot: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, TimingHistogram] = field(
        default_factory=lambda: {name: TimingHistogram() for name in TIMING_COLUMNS}
    )


def _section(snapshot: dict[str, Any], section: str) -> dict[str, Any]:
    return snapshot.get(section) or {}


#: (metric name, help, how to read it from a metrics snapshot: keys as in metrics.json) of the active runs.
RUN_COUNTERS: tuple[tuple[str, str, Callable[[dict[str, Any]], Any]], ...] = (
    (
        "fasmc_loop_overruns",
        "Loop periods that overran (active run)",
        lambda m: _section(m, "loop").get("overruns"),
    ),
    (
        "fasmc_frames_lost",
        "Feedback frames lost: alive-counter gaps (active run)",
        lambda m: _section(m, "frames").get("lost"),
    ),
    (
        "fasmc_frames_rejected",
        "Frames rejected as malformed (active run)",
        lambda m: _section(m, "frames").get("rejected"),
    ),
    (
        "fasmc_safety_trips",
        "Safety-layer trips (active run)",
        lambda m: sum(_section(m, "safety").get("trips", {}).values()) if "safety" in m else None,
    ),
    (
        "fasmc_safety_interventions",
        "Cycles in which the safety layer changed the force (active run)",
        lambda m: _section(m, "safety").get("interventions"),
    ),
)


class RunObserver(Collector):
    """Per active run: its timing histograms and latest snapshot, exposed as Prometheus metric families."""

    def __init__(self, count_runs_by_state: Callable[[], Mapping[str, int]]) -> None:
        self._count_runs_by_state = count_runs_by_state
        self._lock = threading.Lock()
        self._runs: dict[str, _RunFigures] = {}

    def run_started(self, run_id: str, trace_path: Path) -> None:
        with self._lock:
            self._runs[run_id] = _RunFigures(TraceTimingTail(trace_path))

    def update(self, run_id: str, snapshot: dict[str, Any]) -> None:
        """Take a new snapshot and the trace rows written since the last one (called from the reader thread)."""
        with self._lock:
            figures = self._runs.get(run_id)
        if figures is None:
            return
        new_rows = figures.tail.poll()
        with self._lock:
            figures.snapshot = snapshot
            for name, values in new_rows.items():
                figures.timing[name].add(values)

    def run_ended(self, run_id: str) -> None:
        with self._lock:
            self._runs.pop(run_id, None)

    def collect(self) -> Iterator[Metric]:
        counts = self._count_runs_by_state()
        runs = GaugeMetricFamily("fasmc_runs", "Runs recorded, by state", labels=["state"])
        for state in RUN_STATES:
            runs.add_metric([state], counts.get(state, 0))
        yield runs
        with self._lock:
            timing = {
                run_id: {k: (v.buckets(), v.sum_s) for k, v in f.timing.items()}
                for run_id, f in self._runs.items()
            }
            snapshots = {run_id: dict(figures.snapshot) for run_id, figures in self._runs.items()}
        for name in TIMING_COLUMNS:
            family = HistogramMetricFamily(
                f"fasmc_loop_{name}_seconds",
                f"Loop {name.replace('_', ' ')} per cycle of the active run",
                labels=["run_id"],
            )
            for run_id, histograms in timing.items():
                buckets, sum_s = histograms[name]
                family.add_metric([run_id], buckets, sum_value=sum_s)
            yield family
        for metric_name, documentation, extract in RUN_COUNTERS:
            family = CounterMetricFamily(metric_name, documentation, labels=["run_id"])
            for run_id, snapshot in snapshots.items():
                value = extract(snapshot)
                if value is not None:
                    family.add_metric([run_id], float(value))
            yield family


class HttpMetrics:
    """Request counts and latencies by method, route template and status."""

    def __init__(self, registry: CollectorRegistry) -> None:
        self.requests = Counter(
            "fasmc_http_requests", "HTTP requests handled", ["method", "route", "status"], registry=registry
        )
        self.latency = Histogram(
            "fasmc_http_request_duration_seconds",
            "HTTP request handling time",
            ["method", "route"],
            registry=registry,
        )

    def observe(self, method: str, route: str, status: int, duration_s: float) -> None:
        self.requests.labels(method, route, str(status)).inc()
        self.latency.labels(method, route).observe(duration_s)
