"""Whole HIL runs: the real controller, run loop and safety layer against the real plant emulator over
python-can's ``virtual`` bus, with encoder quantisation (4096 counts/rev), at 1 kHz. Runs are 1-3 s long.

Nothing here asserts on timing figures (the machine is shared); the assertions are about the physics, the
safety layer's decisions and what the run directory holds.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from cartpole.mechanics import BeltPulley, LeadScrew, MechanicsConfig
from cartpole.params import CartPoleParams
from cartpole.sensors import EncoderConfig
from fasmc_hil.config import RunConfig
from fasmc_hil.control.pendulum import make_pendulum_controller
from fasmc_hil.controllers import PENDULUM_INTERNALS_NAMES
from fasmc_hil.realtime import realtime_thread
from fasmc_hil.recorder import RunRecorder, TraceBuffer
from fasmc_hil.run import RunCallbacks, execute_run, make_run_loop, run_metrics
from fasmc_hil.runloop import RunLoop, trace_columns
from hil_protocol.bus_config import BusConfig
from hil_protocol.cia402.config import Cia402Config
from hil_protocol.codec import Codec, load_database
from hil_protocol.frames import DriveSession, EncoderFeedback, ForceCommand, QuickStop
from hil_protocol.odrive.config import OdriveConfig
from hil_protocol.odrive.enums import OdriveFirmware
from hil_protocol.states import FaultCode, NodeState, QuickStopSource
from plant_emulator.config import EmulatorConfig, EmulatorSettings, FaultInjectionConfig, OdriveEmulatorConfig
from plant_emulator.emulator import PlantEmulator

DELTA = 0.51
PERIOD_S = 1e-3
ONE_COUNT_RAD = 2 * math.pi / 4096


def config(**values: Any) -> RunConfig:
    """A run on a virtual channel of its own (no cross-talk between tests); unless given, the paper's case: u7 from
    (0.5, 0.8) on an infinite track (RunConfig's defaults are the cart loop on a ±0.4 m track)."""
    values.setdefault("duration_s", 2.0)
    values.setdefault("controller", {"name": "u7"})
    values.setdefault("x0", (0.5, 0.8))
    values["emulator"] = {"track_half_length_m": None, **values.get("emulator", {})}
    values["bus"] = {"channel": f"test-{uuid.uuid4().hex[:12]}", **values.get("bus", {})}
    return RunConfig.model_validate(values)


def read_trace(run_dir: Path) -> np.ndarray:
    trace = np.genfromtxt(run_dir / "trace.csv", delimiter=",", names=True)
    assert trace.dtype.names == trace_columns(PENDULUM_INTERNALS_NAMES)
    return trace


def run(tmp_path: Path, **values: Any) -> tuple[dict[str, Any], np.ndarray]:
    metrics = execute_run(config(**values), tmp_path / "run")
    return metrics, read_trace(tmp_path / "run")


def first_fault_row(trace: np.ndarray) -> int:
    rows = np.flatnonzero(trace["safety_state"] >= NodeState.FAULT_REACTION)
    assert rows.size, "the safety layer never tripped"
    return int(rows[0])


def assert_force_zero_from(trace: np.ndarray, row: int) -> None:
    assert np.all(trace["force_applied_n"][row:] == 0.0), "force must be zero from the trip on"


@pytest.mark.parametrize("x0", [(0.3, 0.5), (0.5, 0.8)])
def test_u7_with_the_default_100_n_limit_converges_inside_the_constraint(
    tmp_path: Path, x0: tuple[float, float]
) -> None:
    metrics, trace = run(tmp_path, x0=x0, duration_s=2.5)
    assert metrics["outcome"] == "completed", metrics["reason"]
    paper = metrics["paper"]
    assert paper["max_abs_x1_rad"] < DELTA and not paper["reached_delta"]
    assert np.max(np.abs(trace["x1_rad"])) < DELTA
    assert paper["s_coarse_settled_t_s"] is not None and paper["s_coarse_settled_t_s"] < 1.5
    assert abs(trace["x1_rad"][-1]) < 0.02, "near the upright at the end"
    assert np.max(np.abs(trace["force_applied_n"])) <= 100.0
    assert metrics["safety"]["trips"] == {}
    assert metrics["safety"]["state"] == "DISABLED", "the run ends with a controlled stop"
    assert trace["force_applied_n"][-1] == 0.0


def test_a_30_n_limit_cannot_hold_the_pole_and_the_boundary_trips(tmp_path: Path) -> None:
    metrics, trace = run(tmp_path, x0=(0.5, 0.8), safety={"force_limit_n": 30.0})
    assert metrics["outcome"] == "faulted"
    assert metrics["safety"]["fault"] == "CONSTRAINT"
    assert [f["fault"] for f in metrics["safety"]["faults"]] == ["CONSTRAINT"]
    row = first_fault_row(trace)
    assert abs(trace["x1_rad"][row]) >= DELTA
    assert np.all(np.abs(trace["x1_rad"][:row]) < DELTA)
    assert np.max(np.abs(trace["force_applied_n"][:row])) <= 30.0
    assert_force_zero_from(trace, row)


def test_u8_without_barrier_is_caught_by_the_boundary(tmp_path: Path) -> None:
    metrics, trace = run(tmp_path, controller={"name": "u8"}, x0=(0.5, 0.8), duration_s=1.5)
    assert metrics["outcome"] == "faulted" and metrics["safety"]["fault"] == "CONSTRAINT"
    row = first_fault_row(trace)
    assert_force_zero_from(trace, row)


class SignFlipped:
    """A deliberately wrong controller: u7 with its force negated (it pushes the pole over)."""

    def __init__(self) -> None:
        self.inner = make_pendulum_controller("u7")
        self.name = "u7-sign-flipped"

    def reset(self) -> None:
        self.inner.reset()

    def step(self, y: np.ndarray, dt_s: float) -> float:
        return -self.inner.step(y, dt_s)

    @property
    def internals_names(self) -> tuple[str, ...]:
        return self.inner.internals_names

    @property
    def internals(self) -> np.ndarray:
        return self.inner.internals


def test_a_wrong_controller_is_caught_within_one_period_past_delta_and_the_force_goes_to_zero(
    tmp_path: Path,
) -> None:
    cfg = config(x0=(0.3, 0.5), duration_s=2.0)
    metrics = execute_run(cfg, tmp_path / "run", controller=SignFlipped())  # type: ignore[arg-type]
    trace = read_trace(tmp_path / "run")
    assert metrics["outcome"] == "faulted" and metrics["safety"]["fault"] == "CONSTRAINT"
    row = first_fault_row(trace)
    x1 = np.abs(trace["x1_rad"])
    assert np.all(x1[:row] < DELTA), "no sample beyond δ before the trip"
    one_period_motion = np.max(np.abs(trace["x2_est_rad_s"][: row + 1])) * PERIOD_S
    assert x1[row] - DELTA <= one_period_motion + ONE_COUNT_RAD
    assert_force_zero_from(trace, row)
    tail = trace["t_s"][-1] - trace["t_s"][row]
    assert tail >= cfg.loop.fault_tail_s - 2 * PERIOD_S, "the run keeps recording for the fault tail"


def test_the_run_directory_holds_everything(tmp_path: Path) -> None:
    states: list[str] = []
    telemetry: list[dict[str, Any]] = []
    snapshots: list[dict[str, Any]] = []
    callbacks = RunCallbacks(
        on_state=lambda state, reason: states.append(state),
        on_telemetry=telemetry.append,
        on_metrics=snapshots.append,
    )
    cfg = config(x0=(0.3, 0.5), duration_s=1.5)
    final = execute_run(cfg, tmp_path / "run", callbacks=callbacks)
    run_dir = tmp_path / "run"
    assert RunConfig.model_validate_json((run_dir / "config.json").read_text()) == cfg
    assert json.loads((run_dir / "metrics.json").read_text()) == json.loads(json.dumps(final))
    assert final["outcome"] == "completed"
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    assert [e["state"] for e in events if e["kind"] == "state"] == ["READY", "ENABLED", "DISABLED"]
    assert states == ["starting", "READY", "ENABLED", "running", "stopping", "DISABLED", "completed"]
    assert len(telemetry) == pytest.approx(1.5 * 50, rel=0.1)
    assert set(telemetry[0]) == {"t", "x1", "x2", "cart_x", "force_n", "s", "safety_state", "force_min_n",
                                 "force_max_n", "period_error_s", "compute_s", "progress", "eta_s"}  # fmt: skip
    assert snapshots and snapshots[-1]["outcome"] == "running"

    trace = read_trace(run_dir)
    assert trace.shape[0] == final["trace"]["rows"] > 1400
    database = load_database()
    codec = Codec(cfg.bus.node_id)
    with open(run_dir / "can.log") as log:
        entries = list(cantools.logreader.Parser(log))
    decoded_names = {
        database.decode_message(e.frame_id, e.data) and database.get_message_by_frame_id(e.frame_id).name
        for e in entries
    }
    assert {"EncoderFeedback", "ForceCommand", "DriveStatus", "ControllerStatus"} <= decoded_names
    assert len(entries) == final["frames"]["sent"] + final["frames"]["received"]
    commands = [e for e in entries if e.frame_id == codec.frame_id(ForceCommand)]
    assert len(commands) >= trace.shape[0]
    blf = list(can.BLFReader(run_dir / "can.blf"))
    assert len(blf) == len(entries)
    plots = sorted(p.name for p in (run_dir / "plots").glob("*.png"))
    assert plots == ["cart.png", "force.png", "pendulum.png", "phase.png", "timing.png"]
    assert all((run_dir / "plots" / name).stat().st_size > 5_000 for name in plots)


def test_a_stop_mid_run_ramps_the_force_down_and_leaves_the_data(tmp_path: Path) -> None:
    stop = threading.Event()
    states: list[str] = []

    def on_state(state: str, reason: str) -> None:
        states.append(state)
        if state == "running":
            threading.Timer(0.8, stop.set).start()

    cfg = config(x0=(0.3, 0.5), duration_s=30.0, safety={"quick_stop_ramp_n_per_s": 1_000.0})
    metrics = execute_run(cfg, tmp_path / "run", stop, RunCallbacks(on_state=on_state))
    assert metrics["outcome"] == "stopped"
    trace = read_trace(tmp_path / "run")
    assert 0.5 < trace["t_s"][-1] < 5.0
    assert trace["force_applied_n"][-1] == 0.0
    force_steps = np.abs(np.diff(trace["force_applied_n"][-20:]))
    assert np.all(force_steps <= 1_000.0 * PERIOD_S + 1e-6), "the last force steps follow the quick-stop ramp"
    assert states[-3:] == ["stopping", "DISABLED", "stopped"]
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["outcome"] == "stopped"


def test_malformed_frames_on_the_bus_are_counted_and_dropped(tmp_path: Path) -> None:
    cfg = config(x0=(0.3, 0.5), duration_s=1.5)
    codec = Codec(cfg.bus.node_id, session_nonce=1)  # any session: these frames are malformed in every one
    good = codec.encode(EncoderFeedback(0, 0, 0))
    bad_crc = can.Message(
        arbitration_id=good.arbitration_id,
        data=bytes([good.data[0] ^ 0xFF]) + bytes(good.data[1:]),
        is_extended_id=False,
    )
    short = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:5]), is_extended_id=False)
    stop_injecting = threading.Event()

    def inject() -> None:
        with can.Bus(interface="virtual", channel=cfg.bus.channel) as bus:
            while not stop_injecting.wait(0.05):
                bus.send(bad_crc)
                bus.send(short)

    injector = threading.Thread(target=inject)
    injector.start()
    try:
        metrics = execute_run(cfg, tmp_path / "run")
    finally:
        stop_injecting.set()
        injector.join()
    assert metrics["outcome"] == "completed", metrics["reason"]
    rejected = metrics["frames"]["rejected_by_reason"]
    assert rejected["crc"] >= 10 and rejected["length"] >= 10
    assert metrics["frames"]["rejected"] == sum(v for k, v in rejected.items() if k != "unknown_id")
    assert metrics["paper"]["max_abs_x1_rad"] < DELTA


@contextlib.contextmanager
def emulator_on_bus(cfg: RunConfig, stop: threading.Event | None = None) -> Iterator[PlantEmulator]:
    """The real emulator in a thread on the run's virtual channel, controlled by the test (not by execute_run);
    setting ``stop`` (the test's own, or one of its own) stops it."""
    stop = stop or threading.Event()
    with can.Bus(interface="virtual", channel=cfg.bus.channel) as bus:
        emulator = PlantEmulator(bus, cfg.emulator_settings())

        def serve() -> None:
            with realtime_thread(cfg.loop):  # as execute_run runs its emulator: same priority and CPU as the loop
                emulator.run(stop)

        thread = threading.Thread(target=serve)
        thread.start()
        try:
            yield emulator
        finally:
            stop.set()
            thread.join()


def run_loop(run_dir: Path, cfg: RunConfig, controller: Any = None) -> tuple[dict[str, Any], RunLoop]:
    """One run loop with its recorder on the run's virtual channel, wired by hand."""
    recorder = RunRecorder(run_dir, cfg, trace_columns(PENDULUM_INTERNALS_NAMES))
    recorder.start()
    with can.Bus(interface="virtual", channel=cfg.bus.channel) as bus:
        loop = make_run_loop(bus, cfg, controller or make_pendulum_controller("u7"), recorder, threading.Event())
        try:
            result = loop.run()
        finally:
            recorder.close(plots=False)
    return {"outcome": result.outcome, "reason": result.reason}, loop


def attach_config(**values: Any) -> RunConfig:
    """Attach mode is for real buses (the config refuses it on virtual); the loop itself takes any bus, so the
    tests give it a virtual one on which an emulator started by the test plays "the drive already on the bus"."""
    cfg = config(emulator={"enabled": False}, bus={"interface": "socketcan", "channel": "vcan0"}, **values)
    return cfg.model_copy(update={"bus": cfg.bus.model_copy(update={"channel": f"test-{uuid.uuid4().hex[:12]}"})})


def logged_commands(run_dir: Path, codec: Codec) -> list[ForceCommand]:
    """The run's ForceCommands from its can.log, decoded in the drive's session (its DriveSession in the log)."""
    with open(run_dir / "can.log") as log:
        entries = list(cantools.logreader.Parser(log))
    if codec.session_nonce is None:
        session_id = codec.frame_id(DriveSession)
        first = next(e for e in entries if e.frame_id == session_id)
        session = codec.decode(can.Message(arbitration_id=first.frame_id, data=first.data, is_extended_id=False))  # type: ignore[misc]
        assert isinstance(session, DriveSession)
        codec.set_session(session.session_nonce)
    return [
        codec.decode(can.Message(arbitration_id=e.frame_id, data=e.data, is_extended_id=False))  # type: ignore[misc]
        for e in entries
        if e.frame_id == codec.frame_id(ForceCommand)
    ]


def test_feedback_lost_mid_run_trips_the_stale_feedback_watchdog(tmp_path: Path) -> None:
    # The feedback stops 1 s into the operational run (not 1 s after the emulator starts: a loaded machine can
    # take longer than that to bring the drive up). Before it, the run must not trip on a stall of the loaded
    # machine: the stale limit (200 ms) and the drive watchdog (0.5 s) lie above the stalls measured here under
    # load (47-110 ms at load average 7-16); the trip it waits for is by time either way.
    cfg = config(
        x0=(0.3, 0.5),
        duration_s=5.0,
        safety={"stale_feedback_periods": 200},
        emulator={"drive_watchdog_timeout_s": 0.5},
    )
    feedback_off = threading.Event()
    with (
        emulator_on_bus(cfg, stop=feedback_off),
        can.Bus(interface="virtual", channel=cfg.bus.channel) as bus,
    ):
        loop, recorder = loop_on(bus, tmp_path / "run", cfg)
        when_operational(loop, feedback_off.set, after_s=1.0)
        try:
            result = loop.run()
        finally:
            recorder.close(plots=False)
    assert result.outcome == "faulted", result.reason
    assert loop.safety.fault.name == "STALE_FEEDBACK"
    trace = read_trace(tmp_path / "run")
    row = first_fault_row(trace)
    assert np.all(trace["feedback_fresh"][row:] == 0.0), "the trip came after the feedback stopped"
    # liveness is by time: the newest sample's age (from its arrival, not from the cycle that drained it)
    match = re.search(r"no fresh feedback sample for ([0-9.]+) ms", loop.safety.fault_reason)
    assert match is not None, loop.safety.fault_reason
    assert float(match.group(1)) > cfg.safety.stale_feedback_periods * PERIOD_S * 1e3
    assert_force_zero_from(trace, row)


class StallingBus(VirtualBus):
    """A virtual bus whose next send blocks for ``stall_s`` once it is set: the loop thread held up in a send
    (what a full transmit queue, a page fault storm or SIGSTOP does to the loop)."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.stall_s: float | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        stall_s = self.stall_s
        if stall_s is not None:  # cleared only here, after the test's one write: no lost update
            self.stall_s = None
            time.sleep(stall_s)
        super().send(msg, timeout)


def loop_on(bus: can.BusABC, run_dir: Path, cfg: RunConfig) -> tuple[RunLoop, RunRecorder]:
    recorder = RunRecorder(run_dir, cfg, trace_columns(PENDULUM_INTERNALS_NAMES))
    recorder.start()
    return make_run_loop(bus, cfg, make_pendulum_controller("u7"), recorder, threading.Event()), recorder


def when_operational(loop: RunLoop, action: Any, after_s: float) -> threading.Thread:
    """Call ``action()`` ``after_s`` after the loop's drive became operational (in a thread of its own)."""

    def wait_then_act() -> None:
        deadline = time.monotonic() + 10.0
        while loop.counters.operation_started_after_s is None and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(after_s)
        action()

    thread = threading.Thread(target=wait_then_act, daemon=True)
    thread.start()
    return thread


def test_a_stalled_cycle_trips_stale_feedback_on_the_next_cycle_by_time(tmp_path: Path) -> None:
    """The loop held for a second in a send; the queue then holds a second of fresh-looking frames. Counting
    cycles without a frame would see nothing wrong; the feedback age (measured in time) trips at once."""
    cfg = config(x0=(0.3, 0.5), duration_s=3.0, emulator={"drive_watchdog_timeout_s": 5.0})  # the drive stays up
    with emulator_on_bus(cfg), StallingBus(cfg.bus.channel) as bus:
        loop, recorder = loop_on(bus, tmp_path / "run", cfg)

        def stall() -> None:
            bus.stall_s = 1.0

        when_operational(loop, stall, after_s=0.5)
        try:
            result = loop.run()
        finally:
            recorder.close(plots=False)
    assert result.outcome == "faulted", result.reason
    assert loop.safety.fault is FaultCode.STALE_FEEDBACK, loop.safety.fault_reason
    trace = read_trace(tmp_path / "run")
    gap = int(np.argmax(np.diff(trace["t_s"]))) + 1  # the first cycle after the stall
    assert trace["t_s"][gap] - trace["t_s"][gap - 1] >= 0.9
    assert first_fault_row(trace) == gap, "tripped on the first cycle after the stall"
    assert_force_zero_from(trace, gap)
    assert loop.clock.skipped_periods >= 900, "the grid was kept: the missed deadlines were skipped"


class StallingWriterRecorder(RunRecorder):
    """A recorder whose writer thread is held up once, for ``stall_s``, when it is first handed a row from
    ``stall_from_s`` of run time on (a disk that stalls, or a writer starved of CPU); the loop thread goes on."""

    def __init__(self, *args: Any, stall_from_s: float, stall_s: float, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.stall_from_s: float | None = stall_from_s
        self.stall_s = stall_s

    def _write_rows(self, rows: np.ndarray) -> None:
        if self.stall_from_s is not None and rows[-1, 0] >= self.stall_from_s:
            self.stall_from_s = None
            time.sleep(self.stall_s)
        super()._write_rows(rows)


def test_a_writer_that_falls_behind_drops_counted_rows_and_the_run_time_is_still_the_loops(tmp_path: Path) -> None:
    """The writer stalls near the end of the run with 0.2 s of trace memory: the loop never waits for it, the rows
    it cannot store are dropped and counted, and metrics.json's ``t_s`` is the run time the loop reached (the run
    completed its duration), not that of the last row the writer got to store (found under load in the vcan VM:
    a completed 5 s run reported t_s = 5.0 - 5e-12 after 5 dropped rows)."""
    cfg = config(x0=(0.3, 0.5), duration_s=1.5)
    with emulator_on_bus(cfg), can.Bus(interface="virtual", channel=cfg.bus.channel) as bus:
        recorder = StallingWriterRecorder(
            tmp_path / "run", cfg, trace_columns(PENDULUM_INTERNALS_NAMES), stall_from_s=1.0, stall_s=2.0
        )
        recorder.trace = TraceBuffer(len(recorder.columns), rows_per_chunk=11, n_chunks=20)  # 0.2 s at 1 kHz
        recorder.start()
        loop = make_run_loop(bus, cfg, make_pendulum_controller("u7"), recorder, threading.Event())
        try:
            result = loop.run()
        finally:
            recorder.close(plots=False)
    metrics = run_metrics(cfg, recorder, loop, result.outcome, result.reason)
    assert result.outcome == "completed", result.reason
    assert metrics["trace"]["rows_dropped"] > 0, "the writer's stall outlasted the trace memory"
    stored_until_s = read_trace(tmp_path / "run")["t_s"][-1]
    assert stored_until_s < cfg.duration_s, "the dropped rows are the run's last ones"
    assert metrics["t_s"] == loop.run_time_s >= cfg.duration_s


def test_a_receive_queue_that_never_empties_bounds_each_cycle_and_cannot_end_completed_on_stale_data(
    tmp_path: Path,
) -> None:
    """A node floods the bus faster than the loop may read per cycle: every drain stops at its bound, the
    feedback frames wait behind the flood and age, and the run trips instead of completing on old samples."""
    max_frames = 4
    cfg = config(x0=(0.3, 0.5), duration_s=3.0, loop={"drain_max_frames": max_frames})
    flooding = threading.Event()
    stop_flooding = threading.Event()

    def flood() -> None:
        with can.Bus(interface="virtual", channel=cfg.bus.channel) as flooder:
            foreign = can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
            flooding.set()
            while not stop_flooding.is_set():
                flooder.send(foreign)

    with emulator_on_bus(cfg), can.Bus(interface="virtual", channel=cfg.bus.channel) as bus:
        loop, recorder = loop_on(bus, tmp_path / "run", cfg)
        flooder = threading.Thread(target=flood, daemon=True)
        when_operational(loop, flooder.start, after_s=0.3)
        try:
            result = loop.run()
        finally:
            stop_flooding.set()
            recorder.close(plots=False)
    assert flooding.is_set(), "the flood started while the drive was operational"
    assert result.outcome == "faulted", result.reason
    assert loop.safety.fault is FaultCode.STALE_FEEDBACK, loop.safety.fault_reason
    frames = loop.io.counters
    assert frames.drains_bounded > 0 and frames.foreign_frames > 0
    assert frames.frames_received <= max_frames * loop.counters.cycles, "no cycle read more than its bound"
    assert_force_zero_from(read_trace(tmp_path / "run"), first_fault_row(read_trace(tmp_path / "run")))


def test_an_unarmed_attach_only_ever_sends_disabled_zero_force_frames(tmp_path: Path) -> None:
    cfg = attach_config(x0=(0.3, 0.5), duration_s=0.5)
    with emulator_on_bus(cfg) as emulator:
        result, loop = run_loop(tmp_path / "run", cfg)
    assert result["outcome"] == "completed"
    assert loop.safety.state is NodeState.READY
    codec = Codec(cfg.bus.node_id)
    commands = logged_commands(tmp_path / "run", codec)
    assert len(commands) > 300
    assert all(not c.enable and c.force_n == 0.0 and not c.fault_reset for c in commands)
    with open(tmp_path / "run" / "can.log") as log:
        ids = [e.frame_id for e in cantools.logreader.Parser(log)]
    first_sent = ids.index(codec.frame_id(ForceCommand))
    assert ids[:first_sent].count(codec.frame_id(EncoderFeedback)) >= cfg.loop.live_feedback_frames, (
        "nothing sent before the feedback was live"
    )
    assert emulator.drive.state is not NodeState.ENABLED
    assert np.allclose(emulator.plant_state[:2], cfg.x0), "the plant stayed held: the drive was never enabled"


def test_an_armed_attach_clears_a_latched_drive_fault_before_enabling(tmp_path: Path) -> None:
    # On plant time (lockstep): the claim is about the frames of bring-up, not timing, and in real time the outcome
    # hung on the host keeping 1 kHz (under two CPU hogs one run saw a 21.7 ms feedback gap after enabling and
    # tripped STALE_FEEDBACK, as it should, instead of completing).
    cfg = attach_config(x0=(0.3, 0.5), duration_s=1.0, armed=True, loop={"lockstep": True})
    codec = Codec(cfg.bus.node_id)
    with emulator_on_bus(cfg) as emulator, can.Bus(interface="virtual", channel=cfg.bus.channel) as operator:
        operator.send(codec.encode(QuickStop(QuickStopSource.OPERATOR)))
        deadline = time.monotonic() + 5.0
        while emulator.drive.state is not NodeState.FAULT and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emulator.drive.fault is FaultCode.QUICK_STOP, "the drive latched the quick stop"
        result, _ = run_loop(tmp_path / "run", cfg)
    assert result["outcome"] == "completed", result["reason"]
    commands = logged_commands(tmp_path / "run", codec)
    first_enable = next(i for i, c in enumerate(commands) if c.enable)
    assert any(c.fault_reset for c in commands[:first_enable]), "fault-reset pulses before enabling"
    assert not any(c.fault_reset for c in commands[first_enable:])
    assert not any(c.enable for c in commands[:first_enable])
    assert read_trace(tmp_path / "run")["t_s"][-1] >= 1.0


class FailsAfter(SignFlipped):
    """A controller that raises after some steps (a bug in a controller, say)."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = self.steps_left = steps

    def reset(self) -> None:
        super().reset()
        self.steps_left = self.steps

    def step(self, y: np.ndarray, dt_s: float) -> float:
        self.steps_left -= 1
        if self.steps_left < 0:
            raise RuntimeError("controller bug")
        return self.inner.step(y, dt_s)


def test_a_failing_controller_fails_the_run_and_records_why(tmp_path: Path) -> None:
    metrics = execute_run(config(x0=(0.3, 0.5)), tmp_path / "run", controller=FailsAfter(300))  # type: ignore[arg-type]
    assert metrics["outcome"] == "failed"
    assert "RuntimeError: controller bug" in metrics["reason"] and "controller bug" in metrics["error"]
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "error" and "Traceback" in e["traceback"] for e in events)
    assert events[-1]["state"] == "failed"
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["outcome"] == "failed"
    assert read_trace(tmp_path / "run").shape[0] == 300


def test_after_a_loop_failure_the_drive_is_disabled_at_once_not_by_its_watchdog(tmp_path: Path) -> None:
    cfg = config(x0=(0.3, 0.5), duration_s=5.0)
    with emulator_on_bus(cfg) as emulator:
        with pytest.raises(RuntimeError, match="controller bug"):
            run_loop(tmp_path / "run", cfg, FailsAfter(200))
        time.sleep(0.3)  # well past the drive's 50 ms watchdog
        assert emulator.drive.state is NodeState.READY, "a disabled command arrived before the watchdog fired"
        assert emulator.drive.fault is FaultCode.NONE


def test_the_emulator_process_command_carries_every_setting_of_the_run() -> None:
    from fasmc_hil.run import emulator_command
    from plant_emulator.__main__ import build_parser, settings_from_args

    cfg = RunConfig.model_validate(
        {
            "bus": {"interface": "socketcan", "channel": "vcan0", "bitrate": 500_000, "node_id": 3},
            "x0": (0.3, -0.2),
            "rate_hz": 200.0,
            "encoder": {"pole_counts_per_rev": 8192},
            "emulator": {
                "drive_watchdog_timeout_s": 0.2,
                "track_half_length_m": 3.0,
                "faults": {"sensor_noise_rad": 0.001, "disturbance": "sine"},
            },
        }
    )
    command = emulator_command(cfg)
    assert command[1:3] == ["-m", "plant_emulator"]
    assert settings_from_args(build_parser().parse_args(command[3:])) == cfg.emulator_settings()


def test_the_emulator_command_line_rebuilds_settings_with_every_option_changed() -> None:
    from plant_emulator.__main__ import build_parser, command_line_args, settings_from_args

    plant = CartPoleParams(
        cart_mass_kg=1.5,
        pole_mass_kg=0.2,
        pole_half_length_m=0.4,
        gravity_m_s2=9.7,
        cart_friction_n_s_m=0.3,
        pivot_friction_n_m_s=0.01,
    )
    faults = FaultInjectionConfig(
        sensor_noise_rad=1e-3,
        disturbance="step",
        disturbance_amplitude_n=2.5,
        disturbance_frequency_hz=3.0,
        disturbance_start_s=0.5,
        pole_noise_std_rad_s2=0.1,
        frame_drop_probability=0.01,
        extra_latency_s=1e-3,
        seed=7,
    )
    settings = EmulatorSettings(
        bus=BusConfig(
            interface="socketcan",
            channel="vcan1",
            bitrate=250_000,
            node_id=4,
            native_base_id=0x100,
            options={"fd": True},
        ),
        encoder=EncoderConfig(pole_counts_per_rev=2048, cart_counts_per_m=5_000),
        emulator=EmulatorConfig(
            plant=plant,
            faults=faults,
            internal_step_s=5e-5,
            drive_force_limit_n=40.0,
            drive_watchdog_timeout_s=0.2,
            track_half_length_m=2.0,
            odrive=OdriveEmulatorConfig(
                encoder_period_s=0.01,
                watchdog_timeout_s=0.3,
                inject_error_bits=0x800,
                inject_error_at_s=1.5,
                heartbeats_stop_at_s=2.5,
            ),
        ),
        odrive=OdriveConfig(
            cart_node_id=5,
            pole_node_id=6,
            firmware=OdriveFirmware.V0_6,
            pole_upright_offset_turns=0.25,
            heartbeat_period_s=0.05,
            watchdog_probe=True,
            watchdog_probe_max_timeout_s=0.3,
        ),
        profile="cia402",
        mechanics=MechanicsConfig(
            transmission=LeadScrew(lead_m=0.005),
            gear_ratio=3.0,
            torque_constant_nm_per_a=0.1,
            rated_torque_nm=2.5,
            cart_counts_per_motor_rev=4096,
            pole_counts_per_rev=8192,
            cart_direction=-1,
            pole_direction=-1,
            pole_upright_offset_counts=100,
            pole_single_turn=True,
        ),
        cia402=Cia402Config(
            pole_source="cia406",
            encoder_node_id=9,
            drive_heartbeat_ms=20,
            controller_node_id=100,
            drive_consumer_heartbeat_ms=300,
        ),
        rate_hz=250.0,
        status_period_s=0.2,
        initial_state=(0.1, -0.2, 0.3, -0.4),
        hold_until_enabled=False,
        lockstep=True,
        lockstep_backstop_s=7.5,
    )
    changed, default = (
        by_option(command_line_args(settings)),
        by_option(command_line_args(EmulatorSettings())),
    )
    settable = {o for a in build_parser()._actions for o in a.option_strings if o.startswith("--")}
    # --pulley-radius and --screw-lead are the two kinds of one transmission: this test sets the screw
    assert set(changed) == settable - {"--help", "--duration", "--counters-json", "--log-level", "--pulley-radius"}
    pulley = settings.model_copy(
        update={"mechanics": settings.mechanics.model_copy(update={"transmission": BeltPulley(radius_m=0.02)})}
    )
    assert settings_from_args(build_parser().parse_args(command_line_args(pulley))) == pulley
    assert all(changed[option] != default.get(option) for option in changed), "the test leaves an option at default"
    assert settings_from_args(build_parser().parse_args(command_line_args(settings))) == settings


def by_option(args: list[str]) -> dict[str, list[str]]:
    """``["--a", "1", "--b", "2", "3"]`` as ``{"--a": ["1"], "--b": ["2", "3"]}``."""
    grouped: dict[str, list[str]] = {}
    for arg in args:
        if arg.startswith("--"):
            option = arg
            grouped[option] = []
        else:
            grouped[option].append(arg)
    return grouped
