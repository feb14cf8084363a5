"""The run directory, written while the run goes: config, events, trace, CAN logs, metrics, plots.

The loop thread only appends: trace rows into preallocated numpy chunks, CAN frames and events into bounded
deques (``collections.deque`` appends are atomic). The loop hands its chunk of rows over at least every
TRACE_HANDOVER_S of run time, full or not; a writer thread turns what it was handed into files every
WRITER_POLL_S and flushes each file after every batch, so a killed process loses at most about
TRACE_LOSS_BOUND_S (20 ms) of trace, at any rate (at rates below 100 Hz: the row being made). It also
feeds the streaming metrics, calls the run's callbacks (telemetry decimated to ~50 Hz, state changes, metrics
~1 Hz) and rewrites ``metrics.json`` about once a second. Memory is bounded: when the writer falls behind, rows
and frames are dropped and counted, never queued without limit.

Layout of a run directory::

    config.json    the RunConfig of the run
    events.jsonl   one JSON object per line: run start/end, every safety state change with its reason, warnings
    trace.csv      one row per control cycle after the feedback went live (runloop.trace_columns)
    can.log        every frame the controller received or sent, candump -L format (python-can CanutilsLogWriter)
    can.blf        the same frames as Vector BLF (python-can BLFWriter; complete only after a clean end)
    metrics.json   the run's metrics (rewritten ~1 Hz while running, final at the end)
    plots/*.png    pendulum angle with the δ band, force, phase portrait, cart, loop timing, each also as .svg
                   (at the end; none when the run's record_plots is false)
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from fasmc_hil.config import RunConfig
from fasmc_hil.metrics import TrajectoryMetrics
from fasmc_hil.realtime import realtime_thread
from fasmc_hil.run_metrics import DurationHistogram
from fasmc_hil.safety import Transition
from hil_protocol.states import NodeState

#: The writer thread wakes this often and writes (and flushes) whatever the loop has handed over.
WRITER_POLL_S = 0.01
#: The loop hands its current chunk of trace rows over at least this often (in run time), full or not.
TRACE_HANDOVER_S = 0.01
#: At most this much run time of trace rows is lost when the process is killed (one period more at rates below
#: 1 / TRACE_HANDOVER_S, where every row is handed over as it is made), plus the writer's own wake-up latency.
TRACE_LOSS_BOUND_S = TRACE_HANDOVER_S + WRITER_POLL_S
METRICS_EVERY_S = 1.0
TELEMETRY_HZ = 50.0
#: Preallocated trace memory, in run time: the writer may fall this far behind before rows are dropped.
TRACE_BUFFER_S = 3.2
FRAME_QUEUE_CAPACITY = 200_000
PLOT_POINTS = 20_000


class RunCallbacks:
    """What a caller of execute_run hears about a running run. Every callback is optional.

    Pass callables (``RunCallbacks(on_state=f)``) or subclass and override. They are called from the run's
    recorder thread, never from the control loop, so a slow callback cannot delay a period; an exception in
    one is recorded as a warning event and the run goes on. ``on_state`` gets the run's own states in lower
    case ("running", "stopping", then the outcome) and every safety state change as the NodeState name
    ("READY", "ENABLED", "FAULT_REACTION", "FAULT", "DISABLED"), each with its reason.
    """

    def __init__(
        self,
        on_state: Callable[[str, str], None] | None = None,
        on_telemetry: Callable[[dict[str, Any]], None] | None = None,
        on_metrics: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        for name, function in (
            ("on_state", on_state),
            ("on_telemetry", on_telemetry),
            ("on_metrics", on_metrics),
        ):
            if function is not None:
                setattr(self, name, function)

    def on_state(self, state: str, reason: str) -> None:
        """A run or safety state change."""

    def on_telemetry(self, sample: dict[str, Any]) -> None:
        """~50 Hz, one sample per TELEMETRY_HZ interval: t, x1, x2, cart_x, force_n, s, safety_state of the
        latest cycle; period_error_s and compute_s of that cycle; force_min_n / force_max_n, the applied force's
        range over every cycle since the previous sample (an envelope that does not alias the switching);
        progress (0..1) and eta_s (run time left) against the configured duration."""

    def on_metrics(self, snapshot: dict[str, Any]) -> None:
        """~1 Hz: the live metrics (same keys as metrics.json)."""


def run_progress(t_s: float, duration_s: float) -> tuple[float, float]:
    """(progress 0..1, run time left in s) of a run at run time ``t_s`` of ``duration_s`` (pure)."""
    if not math.isfinite(t_s) or duration_s <= 0.0:
        return 0.0, max(duration_s, 0.0)
    done = min(max(t_s / duration_s, 0.0), 1.0)
    return done, max(duration_s - t_s, 0.0)


class TraceBuffer:
    """Loop side of the trace: rows go into preallocated chunks, handed to the writer thread when full or when
    `handover_s` of run time (column 0) has passed since the last hand-over, so that neither the file nor the
    live telemetry waits for a chunk to fill."""

    def __init__(
        self, n_columns: int, rows_per_chunk: int, n_chunks: int, handover_s: float = TRACE_HANDOVER_S
    ) -> None:
        self._free: deque[np.ndarray] = deque(np.empty((rows_per_chunk, n_columns)) for _ in range(n_chunks))
        self.ready: deque[tuple[np.ndarray, int]] = deque()
        self._chunk: np.ndarray | None = self._free.popleft()
        self._row = 0
        self.dropped_rows = 0
        self.rows = 0
        self.last_t_s = 0.0
        self._handover_s = handover_s
        self._handed_over_t_s = -math.inf

    def append(self, row: Sequence[float]) -> None:
        """Store one row (column 0 is the run time); drops and counts it when no chunk is free."""
        if self._chunk is None:
            if not self._free:
                self.dropped_rows += 1
                return
            self._chunk = self._free.popleft()
        self._chunk[self._row] = row
        self.last_t_s = row[0]
        self.rows += 1
        self._row += 1
        if self._row == self._chunk.shape[0] or row[0] - self._handed_over_t_s >= self._handover_s:
            self.publish()

    def publish(self) -> None:
        """Hand the current (possibly partial) chunk to the writer."""
        if self._chunk is None or self._row == 0:
            return
        self._handed_over_t_s = self.last_t_s
        self.ready.append((self._chunk, self._row))
        self._chunk = self._free.popleft() if self._free else None
        self._row = 0

    def recycle(self, chunk: np.ndarray) -> None:
        """Writer side: give a written chunk back."""
        self._free.append(chunk)


@dataclass
class _PlotSeries:
    """A decimated copy of the trace for the plots (bounded: about PLOT_POINTS rows)."""

    stride: int
    rows: list[np.ndarray]
    seen: int = 0

    def add(self, chunk: np.ndarray) -> None:
        first = (-self.seen) % self.stride
        self.rows.append(chunk[first :: self.stride].copy())
        self.seen += chunk.shape[0]

    def array(self, n_columns: int) -> np.ndarray:
        return np.concatenate(self.rows) if self.rows else np.empty((0, n_columns))


class RunRecorder:
    """Writes one run directory; the loop calls ``trace.append``, ``log_frame``, ``event`` and ``state_change``."""

    def __init__(
        self,
        run_dir: Path,
        config: RunConfig,
        columns: Sequence[str],
        callbacks: RunCallbacks | None = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.config = config
        self.columns = tuple(columns)
        self.callbacks = callbacks if callbacks is not None else RunCallbacks()
        self.callback_errors = 0
        self._col = {name: i for i, name in enumerate(self.columns)}
        rows_per_chunk = math.ceil(config.rate_hz * TRACE_HANDOVER_S) + 1
        n_chunks = math.ceil(TRACE_BUFFER_S / max(TRACE_HANDOVER_S, config.period_s))
        self.trace = TraceBuffer(len(self.columns), rows_per_chunk, n_chunks)
        self._frames: deque[can.Message] = deque()
        self.frames_dropped = 0
        self._events: deque[dict[str, Any]] = deque()
        self.metrics_provider: Callable[[], dict[str, Any]] = self.figures
        self.trajectory = TrajectoryMetrics(delta_rad=config.safety.constraint_delta_rad)
        self.period_error = DurationHistogram()
        self.compute_time = DurationHistogram()
        self.realtime: dict[str, Any] = {}
        self._telemetry_stride = max(1, round(config.rate_hz / TELEMETRY_HZ))
        self._telemetry_seen = 0
        self._force_since_sample_n = (math.inf, -math.inf)  # (min, max) of the cycles after the last sample
        expected_rows = config.duration_s * config.rate_hz
        self._plot = _PlotSeries(stride=max(1, math.ceil(expected_rows / PLOT_POINTS)), rows=[])
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self.writer_error: BaseException | None = None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(config.model_dump_json(indent=2) + "\n")
        self._events_file = open(self.run_dir / "events.jsonl", "w", encoding="utf-8")  # noqa: SIM115
        self._trace_file = open(self.run_dir / "trace.csv", "w", encoding="utf-8")  # noqa: SIM115
        self._trace_file.write(",".join(self.columns) + "\n")
        self._trace_file.flush()
        self._candump = can.CanutilsLogWriter(self.run_dir / "can.log", channel=str(config.bus.channel))
        self._blf = can.BLFWriter(self.run_dir / "can.blf")

    # -- loop side (cheap, never blocks) --------------------------------------------------------------------

    def log_frame(self, msg: can.Message) -> None:
        """Queue one received or sent frame for the CAN logs (dropped and counted when the queue is full)."""
        if len(self._frames) < FRAME_QUEUE_CAPACITY:
            self._frames.append(msg)
        else:
            self.frames_dropped += 1

    def event(self, kind: str, message: str, t_s: float | None = None, **fields: Any) -> None:
        """Queue one event for events.jsonl (written and flushed by the writer within ~20 ms)."""
        self._events.append({"wall_time": time.time(), "t_s": t_s, "kind": kind, "message": message, **fields})

    def state_change(self, transition: Transition) -> None:
        """Queue a safety state change; the writer also calls ``on_state`` with it."""
        self.event(
            "state",
            transition.reason,
            transition.t_s,
            state=transition.to_state.name,
            from_state=transition.from_state.name,
            fault=transition.fault.name,
        )

    def set_realtime(self, grant: Any) -> None:
        """Record what real-time scheduling the loop got (and warn in events.jsonl when refused)."""
        self.realtime = {
            "sched_fifo_priority": grant.sched_fifo_priority,
            "cpu": grant.cpu,
            "warnings": grant.warnings,
        }
        for warning in grant.warnings:
            self.event("warning", warning)

    # -- lifecycle ------------------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the writer thread."""
        self._thread = threading.Thread(target=self._write_loop, name="fasmc-hil-recorder", daemon=True)
        self._thread.start()

    def close(
        self, final_metrics: Callable[[], dict[str, Any]] | None = None, plots: bool = True
    ) -> dict[str, Any] | None:
        """Write out everything queued, then the final metrics.json (from ``final_metrics``, called once all
        rows are in) and the plots; close the files. Returns the final metrics."""
        self.trace.publish()
        self._closing.set()
        if self._thread is not None:
            self._thread.join()
        self._drain()
        final = None
        if final_metrics is not None:
            final = final_metrics()
            self.write_metrics(final)
        if plots:
            try:
                self._write_plots()
            except Exception as error:
                self.event("warning", f"plots failed: {error!r}")
                self._drain_events()
        self._candump.stop()
        self._blf.stop()
        self._trace_file.close()
        self._events_file.close()
        return final

    def _write_plots(self) -> None:
        from fasmc_hil.run_plots import write_run_plots  # matplotlib only at the end

        write_run_plots(
            self.run_dir / "plots",
            self._plot.array(len(self.columns)),
            self._col,
            self.config,
            self.period_error,
            self.compute_time,
        )

    def figures(self) -> dict[str, Any]:
        """What the recorder itself measured: the paper's trajectory figures and the loop-timing statistics."""
        return {
            "paper": self.trajectory.summary(),
            "period_error_us": self.period_error.summary_us(),
            "compute_time_us": self.compute_time.summary_us(),
            "timing_buckets": {
                "period_error": self.period_error.cumulative_buckets(),
                "compute_time": self.compute_time.cumulative_buckets(),
            },
            "trace_rows": self.trace.rows,
            "trace_rows_dropped": self.trace.dropped_rows,
            "can_log_frames_dropped": self.frames_dropped,
            "realtime": self.realtime,
        }

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        """Atomically replace metrics.json."""
        path = self.run_dir / "metrics.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(metrics, indent=2, default=str, allow_nan=False) + "\n")
        os.replace(tmp, path)

    # -- writer thread -----------------------------------------------------------------------------------------

    def _write_loop(self) -> None:
        next_metrics = time.monotonic() + METRICS_EVERY_S
        try:
            with realtime_thread(self.config.loop, priority_drop=1):
                self._write_until_closed(next_metrics)
        except BaseException as error:
            self.writer_error = error

    def _write_until_closed(self, next_metrics: float) -> None:
        while not self._closing.wait(WRITER_POLL_S):
            self._drain()
            if time.monotonic() >= next_metrics:
                next_metrics += METRICS_EVERY_S
                snapshot = self.metrics_provider()
                self.write_metrics(snapshot)
                self._call(self.callbacks.on_metrics, snapshot)

    def _drain(self) -> None:
        self._drain_events()
        # all that was handed over since the last wake, as one block: a writer that fell behind (at rates up to
        # 100 Hz every row is a chunk of its own) pays its per-write costs (format, flush, metrics) once
        batch: list[np.ndarray] = []
        while self.trace.ready:
            chunk, n = self.trace.ready.popleft()
            batch.append(chunk[:n].copy())
            self.trace.recycle(chunk)
        if batch:
            self._write_rows(np.concatenate(batch))
        self._drain_frames()

    def _drain_events(self) -> None:
        if not self._events:
            return
        while self._events:
            record = self._events.popleft()
            self._events_file.write(json.dumps(record, default=str) + "\n")
            if "state" in record:
                self._call(self.callbacks.on_state, record["state"], record["message"])
        self._events_file.flush()

    def _drain_frames(self) -> None:
        if not self._frames:
            return
        while self._frames:
            msg = self._frames.popleft()
            msg.channel = None  # both logs name the run's one channel themselves (BLF needs a number)
            self._candump.on_message_received(msg)
            self._blf.on_message_received(msg)
        self._candump.file.flush()

    def _write_rows(self, rows: np.ndarray) -> None:
        np.savetxt(self._trace_file, rows, delimiter=",", fmt="%.9g")
        self._trace_file.flush()
        col = self._col
        t, x1 = rows[:, col["t_s"]], rows[:, col["x1_rad"]]
        usable = np.isfinite(x1)
        # s = x1 (spec A10): the metrics use the measured angle, also after a trip when the controller is off.
        self.trajectory.update(
            t[usable],
            x1[usable],
            x1[usable],
            rows[usable, col["force_applied_n"]],
            rows[usable, col["cart_x_m"]],
        )
        self.period_error.update(rows[:, col["period_error_s"]])
        self.compute_time.update(rows[:, col["compute_s"]])
        self._plot.add(rows)
        self._send_telemetry(rows)

    def _send_telemetry(self, rows: np.ndarray) -> None:
        first = (-self._telemetry_seen) % self._telemetry_stride
        self._telemetry_seen += rows.shape[0]
        col = self._col
        picked = np.arange(first, rows.shape[0], self._telemetry_stride)
        force = rows[:, col["force_applied_n"]]
        carried_min, carried_max = self._force_since_sample_n
        if picked.size == 0:
            self._force_since_sample_n = (_fmin(carried_min, force), _fmax(carried_max, force))
            return
        starts = np.concatenate(([0], picked[:-1] + 1))
        covered = force[: picked[-1] + 1]
        with np.errstate(invalid="ignore"):
            lows, highs = np.fmin.reduceat(covered, starts), np.fmax.reduceat(covered, starts)
        lows[0], highs[0] = min(carried_min, lows[0]), max(carried_max, highs[0])
        self._force_since_sample_n = (
            _fmin(math.inf, force[picked[-1] + 1 :]),
            _fmax(-math.inf, force[picked[-1] + 1 :]),
        )
        for row, low, high in zip(rows[picked], lows, highs, strict=True):
            x1 = float(row[col["x1_rad"]])
            t = float(row[col["t_s"]])
            progress, eta_s = run_progress(t, self.config.duration_s)
            self._call(
                self.callbacks.on_telemetry,
                {
                    "t": t,
                    "x1": x1,
                    "x2": float(row[col["x2_est_rad_s"]]),
                    "cart_x": float(row[col["cart_x_m"]]),
                    "force_n": float(row[col["force_applied_n"]]),
                    "s": x1,
                    "safety_state": NodeState(int(row[col["safety_state"]])).name,
                    "force_min_n": float(low),
                    "force_max_n": float(high),
                    "period_error_s": float(row[col["period_error_s"]]),
                    "compute_s": float(row[col["compute_s"]]),
                    "progress": progress,
                    "eta_s": eta_s,
                },
            )

    def _call(self, callback: Callable[..., None], *args: Any) -> None:
        """Call one of the caller's callbacks; its failure is recorded, never allowed to stop the recording."""
        try:
            callback(*args)
        except Exception as error:
            self.callback_errors += 1
            if self.callback_errors == 1:
                self.event("warning", f"callback {getattr(callback, '__name__', callback)} failed: {error!r}")


def _fmin(start: float, values: np.ndarray) -> float:
    """min(start, the finite-or-not values ignoring NaN)."""
    return min(start, float(np.nanmin(values))) if values.size and not np.all(np.isnan(values)) else start


def _fmax(start: float, values: np.ndarray) -> float:
    """max(start, values ignoring NaN)."""
    return max(start, float(np.nanmax(values))) if values.size and not np.all(np.isnan(values)) else start
