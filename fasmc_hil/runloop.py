"""The controller's fixed-rate loop over any ``can.BusABC``: feedback in, safety-limited force out, every period.

``RunLoop`` keeps only the order of a cycle, its timing and the wiring; everything it calls is passed in (built by
run.py's ``make_run_loop``), so each part can be swapped: the drive profile (fasmc_hil/drives/), the safety layer,
the estimator, the controller. One cycle: wait for the deadline (loop/clock.py) → the feedback and heartbeat
ages → drain the bus through the profile (loop/io.py, bounded) → estimate → bring-up (bringup.py) or liveness
check, controller and safety → send → trace row. During the run the interpreter is tuned and the loop thread asks
for SCHED_FIFO and a CPU (fasmc_hil/realtime.py), with a warning when the system refuses.

Liveness is by time: the feedback age is the time since the newest fresh sample arrived, taken at the start of a
cycle (before its drain), so a cycle held up by anything (a stall, a drain that never ends, SIGSTOP) trips
STALE_FEEDBACK on the next one, as does a silent drive. Run time t = 0 is the first operational cycle; the run
lasts ``duration_s`` from there and ends with a controlled stop (force ramped to zero by the safety layer).
Lockstep (``loop.lockstep``): the clock is loop/clock.py's PlantTimeClock, so a cycle starts when the next
feedback sample arrives and the loop's time is plant time (ages, run time, bring-up timeout); every bring-up cycle
answers its sample (or held period, for samples slower than the loop: the profile's ``lockstep_sample_period_s``)
with a disabled frame, because a lockstep emulator only advances on commands.
Lifecycle: configure = ``profile.configure`` and warm-up; activate = bring-up; deactivate = controlled stop;
failure (an exception) = ``profile.safe_stop()`` sent at once. A shadow run (``config.shadow``) has its bus wrapped
listen-only, skips ``configure`` and enables the safety layer when operation starts, sending nothing.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass

import can

from fasmc_hil.bringup import Bringup, Phase, SafetyCommand, step_bringup
from fasmc_hil.config import RunConfig
from fasmc_hil.control.base import Controller, measurement
from fasmc_hil.drives.base import DriveProfile
from fasmc_hil.estimation import StateEstimator
from fasmc_hil.loop.clock import DeadlineClock, PlantTimeClock
from fasmc_hil.loop.io import FrameIO
from fasmc_hil.outcomes import RunOutcome
from fasmc_hil.realtime import realtime_thread, tuned_interpreter
from fasmc_hil.recorder import RunRecorder
from fasmc_hil.safety import FORCE_STATES, SafetyLayer
from hil_protocol.bus_config import ListenOnlyBus
from hil_protocol.states import FaultCode, NodeState

log = logging.getLogger(__name__)

#: Columns of one trace row before the controller's internals, in the order the loop writes them.
TRACE_COLUMNS_BEFORE_INTERNALS = (
    "t_s",
    "pole_counts",
    "cart_counts",
    "x1_rad",
    "cart_x_m",
    "x2_est_rad_s",
    "cart_v_est_m_s",
)
#: Columns after the internals.
TRACE_COLUMNS_AFTER_INTERNALS = (
    "force_cmd_n",
    "force_applied_n",
    "safety_state",
    "drive_state",
    "feedback_fresh",
    "period_error_s",
    "compute_s",
)


def trace_columns(internals_names: tuple[str, ...]) -> tuple[str, ...]:
    """The columns of one trace row (the recorder's trace.csv header) for a controller with these internals."""
    return TRACE_COLUMNS_BEFORE_INTERNALS + internals_names + TRACE_COLUMNS_AFTER_INTERNALS


@dataclass
class LoopCounters:
    """Live counters of the loop itself (the clock, the frame I/O and the profile keep their own)."""

    cycles: int = 0
    operation_started_after_s: float | None = None


@dataclass(frozen=True)
class LoopResult:
    """How the loop ended (completed, stopped or faulted) and why."""

    outcome: RunOutcome
    reason: str


class RunLoop:
    """One HIL run's loop: a controller, a safety layer, an estimator and a drive profile on a bus."""

    def __init__(
        self,
        bus: can.BusABC,
        config: RunConfig,
        controller: Controller,
        recorder: RunRecorder,
        stop: threading.Event,
        *,
        drive: DriveProfile,
        safety: SafetyLayer,
        estimator: StateEstimator,
    ) -> None:
        if config.shadow and not isinstance(bus, ListenOnlyBus):
            bus = ListenOnlyBus(bus, silent=False)  # a shadow run never writes, whatever bus it was given
        self.bus = bus
        self.config = config
        self.controller = controller
        self._nan_internals = (math.nan,) * len(controller.internals_names)
        self.recorder = recorder
        self.stop = stop
        self.drive = drive
        self.safety = safety
        self.estimator = estimator
        self.period_s = config.period_s
        self.lockstep = config.loop.lockstep
        self.io = FrameIO(
            bus,
            drive,
            recorder,
            safety,
            max_frames=config.loop.drain_max_frames,
            max_s=config.loop.drain_max_fraction * self.period_s,
            send_error_limit=config.safety.stale_feedback_periods,
            wall_time_base=not self.lockstep,
        )
        self.clock: DeadlineClock | PlantTimeClock = (
            PlantTimeClock(
                self.period_s,
                config.loop.lockstep_backstop_s,
                self.io.await_fresh,
                lambda: drive.view.sample_stamp_s,
                sample_period_s=drive.lockstep_sample_period_s,
            )
            if self.lockstep
            else DeadlineClock(self.period_s, config.loop.spin_window_s)
        )
        self.counters = LoopCounters()
        self._reported_transitions = 0
        self._quick_stops_seen = 0
        self._feedback_faults_seen = 0
        self._may_enable = config.may_enable_drive
        self._t = 0.0
        self._started_s: float | None = None
        self._ended_s: float | None = None

    # -- the loop -----------------------------------------------------------------------------------------------

    def run(self) -> LoopResult:
        """Run until the duration is over, the stop event is set or a trip's tail is recorded."""
        if not self.config.shadow:  # set-up writes to the drive (SDO, NMT); a shadow run reads the drive as it is
            self.drive.configure(self.bus)
        self._warm_up()
        with tuned_interpreter(self.config.loop), realtime_thread(self.config.loop) as grant:
            self.recorder.set_realtime(grant)
            try:
                return self._run_timed()
            except BaseException:
                self._send_safe_stop_after_failure()
                raise
            finally:
                self._ended_s = time.perf_counter()
                self.drive.close()

    def _send_safe_stop_after_failure(self) -> None:
        """Fail safe: after an exception in the loop, tell the drive to stop now rather than at its watchdog."""
        with contextlib.suppress(Exception):
            for msg in self.drive.safe_stop():
                self.bus.send(msg)

    def _warm_up(self) -> None:
        """Load the controller's compiled kernel (a first call costs milliseconds) before timing."""
        self.controller.step(measurement(self.config.x0[0], self.config.x0[1]), self.period_s)
        self.controller.reset()

    @property
    def run_time_s(self) -> float:
        """Run time the loop has reached (0 until the drive is operational): the run's own clock, which the
        trace's last stored row understates when the writer fell behind and rows were dropped."""
        return self._t

    def achieved_rate_hz(self) -> float | None:
        """Cycles per second of wall time since the loop started (None before it started)."""
        if self._started_s is None:
            return None
        elapsed = (self._ended_s if self._ended_s is not None else time.perf_counter()) - self._started_s
        return self.counters.cycles / elapsed if elapsed > 0.0 else None

    def _run_timed(self) -> LoopResult:
        cfg = self.config
        clock = time.perf_counter
        deadlines = self.clock
        wait = deadlines.wait
        finish = deadlines.finish
        io = self.io
        drain = io.drain
        send = io.send
        drive = self.drive
        view = drive.view
        safety = self.safety
        check_liveness = safety.check_liveness
        estimate = self.estimator.update
        control_cycle = self._control_cycle
        counters = self.counters
        may_enable = self._may_enable
        heartbeat_every = max(1, round(cfg.loop.heartbeat_period_s / self.period_s))
        bringup = Bringup(cfg.loop.live_feedback_frames, cfg.loop.feedback_timeout_s)
        self._started_s = clock()
        start = deadlines.start()  # on the loop's time base: wall time, or plant time from 0 in lockstep
        t0: float | None = None  # deadline of the first operational cycle: run time zero
        ending: LoopResult | None = None
        fault_seen_t: float | None = None
        while True:
            woke = wait()
            deadline = deadlines.deadline_s
            period_error = woke - deadline
            feedback_age = woke - io.feedback_arrival_s  # before the drain: a held-up cycle shows as age
            heartbeat_age = woke - io.heartbeat_arrival_s
            fresh = drain(woke)
            if fresh:
                estimate(view.x1_rad, view.cart_x_m, view.sample_stamp_s)
            if view.quick_stops != self._quick_stops_seen:
                self._quick_stops_seen = view.quick_stops
                safety.emergency_stop(self._t, view.quick_stop_text)
            if view.feedback_faults != self._feedback_faults_seen:
                self._feedback_faults_seen = view.feedback_faults
                safety.trip(self._t, FaultCode.BAD_FEEDBACK, view.feedback_fault_text)
            if t0 is None:
                bringup, step = step_bringup(bringup, fresh, view, may_enable, deadline - start)
                if step.safety_command is not SafetyCommand.NONE:
                    self._command_safety(step.safety_command, step.reason)
                if step.align and cfg.loop.align_to_feedback:
                    self._align_to_feedback()
                    deadline = deadlines.deadline_s
                if step.operational:
                    if cfg.shadow:  # run the controller and the safety layer as if enabled; nothing is sent
                        self._command_safety(SafetyCommand.ENABLE, "shadow run: enabled in the trace only, no frames")
                    t0 = deadline
                    counters.operation_started_after_s = t0 - start
                    self.recorder.event("run", "drive operational: running", 0.0, state="running")
                elif self.stop.is_set():
                    return LoopResult(RunOutcome.STOPPED, "stop requested before the drive was operational")
                elif bringup.phase is Phase.TIMED_OUT:
                    safety.trip(0.0, FaultCode.STALE_FEEDBACK, bringup.reason)
                    self._report_transitions()
                    return LoopResult(RunOutcome.FAULTED, f"{safety.fault.name}: {safety.fault_reason}")
                elif (fresh or self._held_period()) if self.lockstep else step.send:
                    # lockstep: every sample (and every held period between slower samples) is answered (the
                    # emulator waits for it), and only those are: a second command would advance it twice
                    send(drive.command(0.0, False, True) if step.fault_reset else drive.idle(), 0.0)
                else:
                    send(drive.poll(), 0.0)
            if t0 is not None:
                t = deadline - t0
                self._t = t
                if ending is None:
                    if self.stop.is_set():
                        ending = LoopResult(RunOutcome.STOPPED, "stop requested: controlled stop")
                    elif t >= cfg.duration_s:
                        ending = LoopResult(
                            RunOutcome.COMPLETED, f"duration {cfg.duration_s} s reached: controlled stop"
                        )
                    if ending is not None:
                        self.recorder.event("run", ending.reason, t, state="stopping")
                        safety.controlled_stop()
                check_liveness(t, feedback_age, heartbeat_age, view.state, view.fault)
                control_cycle(t, fresh, period_error, deadlines.woke_wall_s)
                if safety.state is NodeState.FAULT:
                    fault_seen_t = t if fault_seen_t is None else fault_seen_t
                    if t - fault_seen_t >= cfg.loop.fault_tail_s:
                        return LoopResult(RunOutcome.FAULTED, f"{safety.fault.name}: {safety.fault_reason}")
                elif ending is not None and safety.state not in FORCE_STATES:
                    return ending
            if counters.cycles % heartbeat_every == 0 and bringup.sending:
                send(drive.status(safety.state, safety.fault), self._t)
            counters.cycles += 1
            finish(clock())

    def _held_period(self) -> bool:
        """Lockstep: this cycle is a period between two samples slower than the loop (loop/clock.py)."""
        return isinstance(self.clock, PlantTimeClock) and self.clock.held_period

    # -- one control cycle ---------------------------------------------------------------------------------------

    def _control_cycle(self, t: float, fresh: bool, period_error: float, woke_wall_s: float) -> None:
        safety = self.safety
        est = self.estimator
        view = self.drive.view
        commanded = 0.0
        internals = self._nan_internals
        if safety.state is NodeState.ENABLED and not safety.stopping:
            commanded = self.controller.step(est.measurement, self.period_s)
            internals = self.controller.internals.tolist()
        applied = safety.step(t, est.x1_rad, est.cart_x_m, fresh, commanded, est.cart_v_m_s)
        if len(safety.transitions) != self._reported_transitions:
            self._report_transitions()
        self.io.send(self.drive.command(applied, safety.state in FORCE_STATES and self._may_enable, False), t)
        self.recorder.trace.append(
            (
                t,
                view.pole_raw,
                view.cart_raw,
                est.x1_rad,
                est.cart_x_m,
                est.x2_rad_s,
                est.cart_v_m_s,
                *internals,
                commanded,
                applied,
                float(safety.state),
                float(view.state) if view.heartbeats else math.nan,
                1.0 if fresh else 0.0,
                period_error,
                time.perf_counter() - woke_wall_s,
            )
        )

    # -- bring-up helpers ------------------------------------------------------------------------------------------

    def _command_safety(self, command: SafetyCommand, reason: str) -> None:
        if command is SafetyCommand.SWITCH_ON:
            self.safety.switch_on(0.0, reason)
        elif command is SafetyCommand.ENABLE:
            self.safety.enable(0.0, reason)
        self._report_transitions()

    def _align_to_feedback(self) -> None:
        """Shift the deadline grid (later, by less than a period) to wake a fixed phase after the feedback frames.

        The drive sends feedback on its own clock at the same rate. Waking just after its frames arrive gives
        the controller the newest sample, one frame per cycle (no cycles without and then with two), and keeps
        the cycles of an in-process emulator from colliding with ours. The phase is the circular mean of the
        arrival times so far (the frames' receive timestamps on the loop's clock, when they are wall time).
        """
        if not isinstance(self.clock, DeadlineClock):
            return  # lockstep: no grid, the cycles follow the samples already
        period = self.period_s
        now = time.perf_counter()
        phases = [
            (arrival % period) / period * math.tau for arrival in self.io.feedback_arrivals_s if now - arrival < 1.0
        ]
        if not phases:
            return
        mean = math.atan2(sum(map(math.sin, phases)), sum(map(math.cos, phases))) / math.tau * period
        wake = mean + self.config.loop.feedback_phase_fraction * period
        shift = (wake - (self.clock.deadline_s + period)) % period
        self.clock.shift(shift)
        self.recorder.event("run", f"deadline grid shifted by {shift * 1e6:.0f} µs to follow the feedback frames")

    # -- bookkeeping -------------------------------------------------------------------------------------------

    def _report_transitions(self) -> None:
        for transition in self.safety.transitions[self._reported_transitions :]:
            self.recorder.state_change(transition)
        self._reported_transitions = len(self.safety.transitions)
