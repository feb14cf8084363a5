"""One whole HIL run: bus, plant emulator, controller, run loop and recorder, wired together and torn down.

``execute_run`` builds the bus from ``config.bus`` with python-can. On the ``virtual`` interface (the embedded
default: no kernel CAN, no root) the plant emulator runs in a thread of this process on its own virtual bus
instance on the same channel; on a real interface it runs as its own process (``python -m plant_emulator``)
unless ``config.emulator.enabled`` is false, in which case the loop attaches to whatever drive is on the bus.
A shadow run (``config.shadow``) opens the bus listen-only and sends nothing (docs/hil-run.md "Shadow runs").
Before the bus is opened the planned bus load is checked, before an attach run the bus is listened to for id
collisions (fasmc_hil/attach.py); a refusal ends the run "failed" with ``metrics["refused"]`` saying why.
The run ends "completed" (duration reached, controlled stop), "stopped" (the stop event: controlled stop),
"faulted" (a safety trip, with its reason) or "failed" (an exception, recorded in events.jsonl and
metrics.json). The returned dict is the final metrics.json.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, Literal

import can

from fasmc_hil.attach import RunRefusedError, check_bus_load, check_collisions
from fasmc_hil.config import RunConfig
from fasmc_hil.control.base import Controller
from fasmc_hil.control.registry import build_controller
from fasmc_hil.drives.base import DriveProfile
from fasmc_hil.drives.registry import make_drive, units_line
from fasmc_hil.estimation import StateEstimator
from fasmc_hil.outcomes import RunOutcome
from fasmc_hil.realtime import realtime_thread
from fasmc_hil.recorder import RunCallbacks, RunRecorder
from fasmc_hil.runloop import RunLoop, trace_columns
from fasmc_hil.safety import SafetyLayer
from hil_protocol.bus_config import BusConfig, open_bus
from hil_protocol.codec import Codec
from hil_protocol.states import NodeState
from plant_emulator.__main__ import checked_command_line_args
from plant_emulator.emulator import PlantEmulator
from plant_emulator.parent_death import PARENT_PID_ENV

__all__ = ["RunCallbacks", "execute_run", "make_run_loop", "refuse_existing_drive", "start_emulator_process"]

log = logging.getLogger(__name__)

EMULATOR_STOP_TIMEOUT_S = 5.0
#: how long to listen for a drive already on the bus before starting one (several of its heartbeat periods)
ORPHAN_LISTEN_S = 0.3


def execute_run(
    config: RunConfig,
    run_dir: Path,
    stop: threading.Event | None = None,
    callbacks: RunCallbacks | None = None,
    *,
    controller: Controller | None = None,
) -> dict[str, Any]:
    """Run one HIL experiment into ``run_dir``; returns the final metrics (``"outcome"``: a RunOutcome).

    ``controller`` replaces the configured one (same interface), e.g. a deliberately wrong controller to show
    that the safety layer holds anyway.
    """
    stop = stop if stop is not None else threading.Event()
    if controller is None:
        controller = build_controller(config.controller, config.emulator.plant)
    recorder = RunRecorder(Path(run_dir), config, trace_columns(controller.internals_names), callbacks)
    recorder.event("run", f"run of {config.controller.name} from x0 = {config.x0} starting", state="starting")
    if config.drive != "native":  # a real drive profile: torque, not newtons, on the bus
        recorder.event("run", f"drive {config.drive} units: {units_line(config)}")
    recorder.start()
    emulator: dict[str, Any] = {}
    loop: RunLoop | None = None
    error: str | None = None
    refused: str | None = None
    try:
        drive = make_drive(config)
        _warn(recorder, check_bus_load(config, drive))
        with _open_bus(config.bus, listen_only=config.shadow) as bus, _plant_emulator(config, recorder, emulator):
            if config.shadow:
                recorder.event("run", _shadow_note(config, bus))
            elif not config.emulator.enabled:
                _warn(recorder, check_collisions(config, drive, bus)[1])
            loop = make_run_loop(bus, config, controller, recorder, stop, drive=drive)
            recorder.metrics_provider = lambda: run_metrics(config, recorder, loop, "running", "", emulator)
            result = loop.run()
            outcome, reason = result.outcome, result.reason
    except RunRefusedError as refusal:
        outcome, reason = RunOutcome.FAILED, str(refusal)
        refused = reason
        recorder.event("error", reason)
    except Exception as exc:
        outcome, reason = RunOutcome.FAILED, f"{type(exc).__name__}: {exc}"
        error = traceback.format_exc()
        recorder.event("error", reason, traceback=error)
    if recorder.writer_error is not None and outcome is not RunOutcome.FAILED:
        outcome, reason = RunOutcome.FAILED, f"recorder failed: {recorder.writer_error!r}"
    recorder.event("run", reason, state=outcome)
    final = recorder.close(
        lambda: run_metrics(config, recorder, loop, outcome, reason, emulator, error, refused),
        plots=config.record_plots,
    )
    assert final is not None
    return final


def _warn(recorder: RunRecorder, warning: str | None) -> None:
    if warning is not None:
        log.warning("%s", warning)
        recorder.event("warning", warning)


def _shadow_note(config: RunConfig, bus: can.BusABC) -> str:
    silent = getattr(bus, "silent", False)
    mode = "opened listen-only" if silent else "has no listen-only mode: nothing is ever written to it"
    drive = "the emulated drive is never enabled: its pole is held still at x0" if config.emulator.enabled else ""
    return f"shadow run: {config.bus.interface}:{config.bus.channel} {mode}" + (f"; {drive}" if drive else "")


def make_run_loop(
    bus: can.BusABC,
    config: RunConfig,
    controller: Controller,
    recorder: RunRecorder,
    stop: threading.Event,
    *,
    drive: DriveProfile | None = None,
) -> RunLoop:
    """The run loop with this run's parts: the drive profile (``config.drive``, or the one given), safety layer
    and estimator."""
    return RunLoop(
        bus,
        config,
        controller,
        recorder,
        stop,
        drive=drive if drive is not None else make_drive(config),
        safety=SafetyLayer(config.safety, config.period_s),
        estimator=StateEstimator(config.encoder, config.rate_estimator),
    )


def run_metrics(
    config: RunConfig,
    recorder: RunRecorder,
    loop: RunLoop | None,
    outcome: RunOutcome | Literal["running"],
    reason: str,
    emulator: dict[str, Any] | None = None,
    error: str | None = None,
    refused: str | None = None,
) -> dict[str, Any]:
    """metrics.json: the paper's trajectory figures beside the HIL figures (timing, frames, safety).

    ``outcome`` is a RunOutcome at the end, "running" for the live snapshots."""
    figures = recorder.figures()
    metrics: dict[str, Any] = {
        "outcome": outcome,
        "reason": reason,
        "shadow": config.shadow,
        "refused": refused,
        "controller": config.controller.name,
        "preset": getattr(config.controller, "preset", None),
        "x0": list(config.x0),
        "duration_s": config.duration_s,
        "t_s": recorder.trace.last_t_s,
        "paper": figures["paper"],
        "loop": {
            "rate_hz": config.rate_hz,
            "period_error_us": figures["period_error_us"],
            "compute_time_us": figures["compute_time_us"],
            "timing_buckets": figures["timing_buckets"],
            "realtime": figures["realtime"],
        },
        "trace": {"rows": figures["trace_rows"], "rows_dropped": figures["trace_rows_dropped"]},
        "emulator": emulator or None,
        "error": error,
    }
    if loop is None:
        return metrics
    safety = loop.safety
    frames = loop.io.counters
    decoded = loop.drive.counters
    metrics["t_s"] = loop.run_time_s
    metrics["loop"].update(
        achieved_rate_hz=loop.achieved_rate_hz(),
        cycles=loop.counters.cycles,
        overruns=loop.clock.overruns,
        skipped_periods=loop.clock.skipped_periods,
        drains_bounded=frames.drains_bounded,
        operation_started_after_s=loop.counters.operation_started_after_s,
    )
    metrics["frames"] = {
        "sent": frames.frames_sent,
        "withheld": frames.frames_withheld,
        "received": frames.frames_received,
        "feedback": decoded.feedback_frames,
        "lost": decoded.frames_lost,
        "repeated": decoded.frames_repeated,
        "rejected": decoded.rejected_total,
        "rejected_by_reason": dict(decoded.rejected),
        "foreign": frames.foreign_frames,
        "send_errors": frames.send_errors,
        "can_log_dropped": figures["can_log_frames_dropped"],
    }
    safety_counters = safety.counters
    metrics["safety"] = {
        "state": safety.state.name,
        "fault": safety.fault.name,
        "fault_reason": safety.fault_reason,
        "interventions": safety_counters.interventions,
        "saturated_cycles": safety_counters.saturated_cycles,
        "slew_limited_cycles": safety_counters.slew_limited_cycles,
        "warning_zone_cycles": safety_counters.warning_zone_cycles,
        "warning_zone_entries": safety_counters.warning_zone_entries,
        "stale_feedback_cycles": safety_counters.stale_feedback_cycles,
        "trips": dict(safety_counters.trips),
        "faults": [
            {"t_s": tr.t_s, "fault": tr.fault.name, "reason": tr.reason}
            for tr in list(safety.transitions)
            if tr.to_state is NodeState.FAULT_REACTION
        ],
    }
    view = loop.drive.view
    seen = view.heartbeats > 0
    metrics["drive"] = {
        "profile": config.drive,
        "state": view.state.name if seen else None,
        "fault": view.fault.name if seen else None,
        "fault_text": view.fault_text if seen else None,  # the drive's own words, e.g. ODrive error bit names
    }
    return metrics


# -- the shells around the loop -----------------------------------------------------------------------------------


@contextlib.contextmanager
def _open_bus(bus: BusConfig, *, listen_only: bool = False) -> Iterator[can.BusABC]:
    with open_bus(bus, listen_only=listen_only) as opened:
        yield opened


@contextlib.contextmanager
def _plant_emulator(config: RunConfig, recorder: RunRecorder, report: dict[str, Any]) -> Iterator[None]:
    """The run's emulator for the lifetime of the block: a thread (virtual), a process (real bus) or none."""
    if not config.emulator.enabled:
        recorder.event("run", f"attach mode: no emulator, drive on {config.bus.interface}:{config.bus.channel}")
        yield
    elif config.bus.interface == "virtual":
        with _emulator_thread(config, report):
            yield
    else:
        with _emulator_process(config, recorder, report):
            yield


@contextlib.contextmanager
def _emulator_thread(config: RunConfig, report: dict[str, Any]) -> Iterator[None]:
    settings = config.emulator_settings()
    stop = threading.Event()
    with _open_bus(config.bus) as bus:
        emulator = PlantEmulator(bus, settings)

        def serve() -> None:
            try:
                with realtime_thread(config.loop):  # the plant is real-time too: same priority and CPU as the loop
                    emulator.run(stop)
            except Exception as exc:
                report["error"] = f"{type(exc).__name__}: {exc}"
                log.exception("emulator thread failed")

        thread = threading.Thread(target=serve, name="fasmc-hil-emulator", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(EMULATOR_STOP_TIMEOUT_S)
            report.update(mode="thread", counters=emulator.counters.as_dict())


def emulator_command(config: RunConfig) -> list[str]:
    """``python -m plant_emulator ...`` with every setting of this run's emulator spelled out; ValueError (one
    line, naming the field) when a setting cannot be carried, so the process never runs with other units or ids."""
    settings = config.emulator_settings()
    return [sys.executable, "-m", "plant_emulator", *checked_command_line_args(settings)]


def start_emulator_process(config: RunConfig, stderr: IO[str]) -> subprocess.Popen[str]:
    """``python -m plant_emulator`` for this run, bound to this process.

    It dies with us (its parent-death signal, and our pid in ``PARENT_PID_ENV`` that it checks) and runs in its
    own process group (a terminal's Ctrl-C reaches the controller, which stops the drive in order, not the
    emulator). Call it from the thread that stops it (see plant_emulator/parent_death.py).
    """
    env = {**os.environ, PARENT_PID_ENV: str(os.getpid())}
    return subprocess.Popen(
        emulator_command(config), stdout=subprocess.PIPE, stderr=stderr, text=True, env=env, process_group=0
    )


def refuse_existing_drive(config: RunConfig, listen_s: float = ORPHAN_LISTEN_S) -> None:
    """Listen on the run's bus for ``listen_s``; RuntimeError (one line) if a drive already answers on our ids.

    Before an emulator is started on a channel: an orphaned emulator of an earlier run (or any drive on this
    node's ids) would answer beside the new one, and the loop would read its state.
    """
    inbound = make_drive(config).inbound_ids
    names = Codec(config.bus.node_id, config.bus.native_base_id).frame_names() if config.drive == "native" else {}
    seen: dict[int, int] = {}
    deadline = time.monotonic() + listen_s
    with _open_bus(config.bus) as probe:
        while (left := deadline - time.monotonic()) > 0.0:
            msg = probe.recv(left)
            if msg is not None and not msg.is_extended_id and msg.arbitration_id in inbound:
                seen[msg.arbitration_id] = seen.get(msg.arbitration_id, 0) + 1
    if seen:
        frames = ", ".join(
            f"{names.get(frame_id, 'id')} {frame_id:#05x} x{count}" for frame_id, count in sorted(seen.items())
        )
        raise RuntimeError(
            f"{config.bus.interface}:{config.bus.channel}: a drive already answers on our ids ({frames} in "
            f"{listen_s:g} s): an orphaned plant emulator or another drive; stop it before starting a run here"
        )


@contextlib.contextmanager
def _emulator_process(config: RunConfig, recorder: RunRecorder, report: dict[str, Any]) -> Iterator[None]:
    try:
        command = emulator_command(config)
    except ValueError as error:
        raise RunRefusedError(str(error)) from None
    refuse_existing_drive(config)
    log_path = recorder.run_dir / "emulator.log"
    recorder.event("run", "starting the emulator process: " + " ".join(command[1:]))
    with open(log_path, "w", encoding="utf-8") as stderr:
        process = start_emulator_process(config, stderr)
        try:
            _wait_for_emulator(config, process)
            yield
        finally:
            process.terminate()
            try:
                stdout, _ = process.communicate(timeout=EMULATOR_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                stdout, _ = process.communicate()
            report.update(mode="process", pid=process.pid, returncode=process.returncode, log=log_path.name)
            with contextlib.suppress(json.JSONDecodeError, IndexError):
                report["counters"] = json.loads(stdout.strip().splitlines()[-1])


def _wait_for_emulator(config: RunConfig, process: subprocess.Popen[str]) -> None:
    """Block until the emulator process sends its first frame (it takes a second or two to import and start)."""
    timeout_s = config.loop.emulator_start_timeout_s
    deadline = time.monotonic() + timeout_s
    with _open_bus(config.bus, listen_only=True) as probe:
        while time.monotonic() < deadline:
            if process.poll() is not None:
                raise RuntimeError(f"emulator process exited with code {process.returncode} before sending a frame")
            if probe.recv(0.1) is not None:
                return
    raise RuntimeError(f"emulator process sent no frame within {timeout_s:g} s (loop.emulator_start_timeout_s)")
