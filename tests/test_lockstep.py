"""Lockstep (loop.lockstep, plant-emulator --lockstep): one period of plant time per command, so a run's trajectory
is independent of how fast the machine runs and matches the offline HIL-conditions simulator.

In-process on python-can's virtual bus (the emulator in a thread); the cross-process version over vcan0 is in
tests/test_vcan_cross_process.py.
"""

from __future__ import annotations

import contextlib
import csv
import math
import re
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from cartpole.dynamics import integrate_held_force
from fasmc_hil.config import RunConfig
from fasmc_hil.control.registry import build_controller
from fasmc_hil.controllers import PENDULUM_INTERNALS_NAMES
from fasmc_hil.lockstep import simulation_settings
from fasmc_hil.loop.clock import PlantTimeClock
from fasmc_hil.outcomes import RunOutcome
from fasmc_hil.recorder import RunRecorder
from fasmc_hil.run import execute_run, make_run_loop
from fasmc_hil.runloop import trace_columns
from fasmc_hil.simulation import simulate_pendulum
from hil_protocol import Codec, DriveSession, DriveStatus, EncoderFeedback, FaultCode, ForceCommand, NodeState
from plant_emulator.__main__ import build_parser, command_line_args, settings_from_args
from plant_emulator.config import EmulatorSettings
from plant_emulator.emulator import LOCKSTEP_REPEAT_S, PlantEmulator


def lockstep_config(**values: Any) -> RunConfig:
    """The real settings (u7 from (0.5, 0.8), 1 kHz, 100 N, 4096 counts) in lockstep on a channel of its own."""
    values.setdefault("record_plots", False)
    values.setdefault("bus", {"channel": f"lockstep-{uuid.uuid4().hex[:12]}"})
    loop = {"lockstep": True, **values.pop("loop", {})}
    values.setdefault("controller", {"name": "u7"})
    values.setdefault("x0", (0.5, 0.8))
    values["emulator"] = {"track_half_length_m": None, **values.get("emulator", {})}  # the paper's infinite track
    return RunConfig.model_validate({"loop": loop, **values})


def read_trace(run_dir: Path) -> dict[str, np.ndarray]:
    with open(run_dir / "trace.csv") as f:
        rows = list(csv.DictReader(f))
    return {name: np.array([float(row[name]) for row in rows]) for name in rows[0]}


@pytest.mark.parametrize("uptime_s", [None, 2.0**20], ids=["this-machine", "up-12-days"])
def test_a_lockstep_run_is_the_hil_conditions_simulation_sample_for_sample(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, uptime_s: float | None
) -> None:
    """4 s of plant time through the whole stack (codec, safety layer, estimator, recorder, emulated drive and
    plant) against ``simulate_pendulum`` under the matching SimulationSettings.

    What each side does, and why they agree:
    * x0 (0.5, 0.8), cart at rest at 0; the plant is held at x0 until the drive is enabled, so sample 0 is x0.
    * Plant: both RK4 at internal_step_s = 1e-4 with the force held over the period (the emulator's
      ``integrate_held_force`` and the simulator's ``rk4_components``: the same kernel arithmetic).
    * Exchange: feedback of plant time k·T, then the command computed from it acts over [kT, (k+1)T): the
      simulator with ``measurement_delay = False`` (no period of delay).
    * Measurement: the emulator's encoder rounds to 4096 counts/rev (cartpole.measurement.encoder_count), the
      simulator quantises the same way; the estimator's rate is the same backward difference and low-pass, over
      stamps k·T (round-off in the stamp differences only).
    * Force: the safety layer clips to 100 N (the slew limit, 200 N per period, never binds after a clip to
      ±100 N), the ForceCommand signal carries it in steps of 1 mN (the DBC's scale), the drive clips to its own
      100 N: the simulator's force_limit_n and force_resolution_n. Without force_resolution_n the two part at a
      sample where the true angle lies within a fraction of a count of a count boundary (at 1.219 s in this run,
      measured): a 1 mN difference of force moves the state by ~1e-9 rad per period, which the saturated loop
      amplifies, until one count flips.
    * Cart: the loop measures it through the encoder, the simulator passes the exact cart state; u7 reads only
      x1 and x2, so this does not enter (the forces below agree).
    So the encoder counts are equal sample for sample, exactly; the angles, forces and controller internals agree
    to the trace's 9 significant digits (trace.csv is written with %.9g; underneath, counts·2π/4096 against
    rint(x/step)·step and the rate over stamp differences against over T differ in the last bits only).

    ``up-12-days``: ``time.perf_counter`` (CLOCK_MONOTONIC, about the machine's uptime) reads 2^20 s more, as on a
    machine up 12 days. Run time is plant time, not a wall epoch plus the stamp: once a machine was up 2^15 s
    (9.1 h) the epoch's rounding unit (7.3e-12 s) showed in the trace's t_s, and this test failed there.
    """
    if uptime_s is not None:
        monotonic = time.perf_counter
        monkeypatch.setattr(time, "perf_counter", lambda: monotonic() + uptime_s)
    duration_s = 4.0  # longer than the recorder's 3.2 s of trace memory: it must keep up (no row dropped)
    config = lockstep_config(duration_s=duration_s)
    metrics = execute_run(config, tmp_path)
    assert metrics["outcome"] == "completed", metrics["reason"]
    assert metrics["trace"]["rows_dropped"] == 0
    trace = read_trace(tmp_path)
    running = trace["t_s"] < duration_s - 0.5 * config.period_s  # before the controlled stop
    n = int(np.count_nonzero(running))
    assert n == round(duration_s * config.rate_hz)
    k = np.arange(n)
    np.testing.assert_allclose(trace["t_s"][:n], k * config.period_s, rtol=0, atol=1e-12)  # run time = plant time
    assert np.all(trace["feedback_fresh"][:n] == 1.0) and np.all(np.abs(trace["period_error_s"][:n]) < 1e-9)
    assert np.all(trace["compute_s"][:n] > 0.0), "compute = wall time of the cycle"

    simulation = simulation_settings(config, duration_s)
    sim = simulate_pendulum(build_controller(config.controller), config.x0, simulation)
    every = simulation.control_steps
    step_rad = math.tau / config.encoder.pole_counts_per_rev
    sim_counts = np.rint(sim.x1[::every][:n] / step_rad)
    np.testing.assert_array_equal(trace["pole_counts"][:n], sim_counts)
    np.testing.assert_allclose(trace["x1_rad"][:n], sim_counts * step_rad, rtol=1e-8, atol=0)
    np.testing.assert_allclose(trace["force_cmd_n"][:n], sim.u_command[::every][:n], rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(trace["force_applied_n"][:n], np.clip(sim.u_command[::every][:n], -100, 100), atol=1e-6)
    for name in ("s", "n_hat", "m_hat", "barrier_gain"):
        np.testing.assert_allclose(trace[name][:n], sim.internals[name][::every][:n], rtol=1e-8, atol=1e-9)
    assert metrics["frames"]["lost"] == 0 and metrics["frames"]["rejected"] == 0
    assert metrics["emulator"]["counters"]["lockstep_backstops"] == 0


@contextlib.contextmanager
def lockstep_emulator(
    settings: EmulatorSettings, stop_when: Callable[[], bool] | None = None
) -> Iterator[tuple[PlantEmulator, can.BusABC]]:
    """A lockstep emulator in a thread (stopped as soon as ``stop_when()`` if given), and the test's own bus on
    its channel (playing the controller)."""
    stop = threading.Event()
    with (
        can.Bus(interface="virtual", channel=settings.bus.channel) as emulator_bus,
        can.Bus(interface="virtual", channel=settings.bus.channel) as bus,
    ):
        emulator = PlantEmulator(emulator_bus, settings)
        thread = threading.Thread(target=emulator.run, args=(stop,))
        thread.start()
        if stop_when is not None:
            threading.Thread(target=_stop_when, args=(stop_when, stop), daemon=True).start()
        try:
            yield emulator, bus
        finally:
            stop.set()
            thread.join()


def _stop_when(condition: Callable[[], bool], stop: threading.Event) -> None:
    while not condition() and not stop.wait(0.01):
        pass
    stop.set()


def next_frame(bus: can.BusABC, codec: Codec, frame_type: type, timeout_s: float = 5.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(remaining)
        if msg is not None and msg.arbitration_id == codec.frame_id(DriveSession):
            codec.set_session(codec.decode(msg).session_nonce)  # sent in clear with every heartbeat
        if msg is not None and msg.arbitration_id == codec.frame_id(frame_type):
            return codec.decode(msg)
    pytest.fail(f"no {frame_type.__name__} within {timeout_s} s")


def emulator_settings(**values: Any) -> EmulatorSettings:
    return EmulatorSettings.model_validate(
        {"lockstep": True, "bus": {"channel": f"lockstep-{uuid.uuid4().hex[:12]}"}, **values}
    )


def test_the_lockstep_emulator_integrates_exactly_one_period_per_command_and_repeats_while_waiting() -> None:
    settings = emulator_settings(hold_until_enabled=False, initial_state=(0.1, 0.0, 0.0, 0.0))
    codec = Codec(settings.bus.node_id)
    with lockstep_emulator(settings) as (emulator, bus):
        first = next_frame(bus, codec, EncoderFeedback)
        repeat = next_frame(bus, codec, EncoderFeedback, timeout_s=4 * LOCKSTEP_REPEAT_S)
        assert repeat == first, "no command: the same sample again, alive counter included"
        counters = []
        for i in range(5):
            bus.send(codec.encode(ForceCommand(0.0, enable=False, counter=i)))
            counters.append(next_frame(bus, codec, EncoderFeedback).counter)
        time.sleep(1.5 * LOCKSTEP_REPEAT_S)  # no command: repeats only, the plant stands still
        plant_state = emulator.plant_state
        assert emulator.counters.commands_accepted == 5
        assert emulator.counters.plant_time_s == pytest.approx(5 * 1e-3)
    assert counters == [(first.counter + i + 1) % 16 for i in range(5)]
    steps = round(5 * 1e-3 / settings.emulator.internal_step_s)
    expected = integrate_held_force(
        np.array(settings.initial_state),
        0.0,
        settings.emulator.internal_step_s,
        steps,
        settings.emulator.plant.as_array(),
    )
    np.testing.assert_array_equal(plant_state, expected)


def test_a_silent_controller_trips_the_lockstep_drive_watchdog_after_the_wall_backstop() -> None:
    backstop_s = 0.3
    settings = emulator_settings(lockstep_backstop_s=backstop_s)
    codec = Codec(settings.bus.node_id)
    with lockstep_emulator(settings) as (emulator, bus):
        next_frame(bus, codec, EncoderFeedback)
        bus.send(codec.encode(ForceCommand(0.0, enable=False, counter=0)))
        next_frame(bus, codec, EncoderFeedback)
        bus.send(codec.encode(ForceCommand(1.0, enable=True, counter=1)))
        next_frame(bus, codec, EncoderFeedback)
        assert emulator.drive.state is NodeState.ENABLED
        silent_from = time.monotonic()
        time.sleep(0.5 * backstop_s)
        assert emulator.drive.state is NodeState.ENABLED, "emulator time stands still without commands"
        status = next_frame(bus, codec, DriveStatus, timeout_s=10 * backstop_s)
        while status.state is not NodeState.FAULT:
            status = next_frame(bus, codec, DriveStatus, timeout_s=10 * backstop_s)
        assert time.monotonic() - silent_from >= backstop_s
        assert status.fault is FaultCode.WATCHDOG and status.applied_force_n == 0.0
        assert emulator.counters.lockstep_backstops == 1 and emulator.counters.watchdog_trips == 1


def test_a_dead_emulator_trips_stale_feedback_in_lockstep_by_the_wall_backstop(tmp_path: Path) -> None:
    """The emulator stops mid-run: the loop's clock waits the backstop in wall time, then liveness trips
    STALE_FEEDBACK, and the fault tail ends the run (after the backstop the clock waits one period at a time)."""
    backstop_s = 0.5
    config = lockstep_config(duration_s=600.0, loop={"lockstep_backstop_s": backstop_s})
    recorder = RunRecorder(tmp_path, config, trace_columns(PENDULUM_INTERNALS_NAMES))
    recorder.start()
    loops: list[Any] = []

    def running_for_a_while() -> bool:  # operational, and 100 cycles (0.1 s of plant time) on
        counters = loops[0].counters if loops else None
        return counters is not None and counters.operation_started_after_s is not None and counters.cycles > 400

    with (
        lockstep_emulator(config.emulator_settings(), stop_when=running_for_a_while),
        can.Bus(interface="virtual", channel=config.bus.channel) as bus,
    ):
        loop = make_run_loop(bus, config, build_controller(config.controller), recorder, threading.Event())
        loops.append(loop)
        began = time.monotonic()
        try:
            result = loop.run()
        finally:
            recorder.close(plots=False)
    assert result.outcome is RunOutcome.FAULTED, result.reason
    assert loop.safety.fault is FaultCode.STALE_FEEDBACK
    match = re.search(r"no fresh feedback sample for ([0-9.]+) ms", loop.safety.fault_reason)
    assert match is not None and float(match.group(1)) >= backstop_s * 1e3, loop.safety.fault_reason
    assert time.monotonic() - began < backstop_s + 30.0, "the fault tail ran on wall periods"


def test_a_controller_that_starts_before_its_emulator_still_runs_the_simulators_trajectory(tmp_path: Path) -> None:
    """As with two processes: the loop waits through its backstop (then one wall period per cycle) before the
    emulator exists, sends nothing without a sample, and once the emulator answers, the exchange is one command
    per sample from the first one: the same trajectory as the simulator."""
    duration_s = 0.5
    config = lockstep_config(duration_s=duration_s, loop={"lockstep_backstop_s": 0.2})
    recorder = RunRecorder(tmp_path, config, trace_columns(PENDULUM_INTERNALS_NAMES))
    recorder.start()
    result: list[Any] = []
    with can.Bus(interface="virtual", channel=config.bus.channel) as bus:
        loop = make_run_loop(bus, config, build_controller(config.controller), recorder, threading.Event())
        thread = threading.Thread(target=lambda: result.append(loop.run()))
        thread.start()
        time.sleep(1.0)  # the loop is waiting, one wall period per cycle by now
        with lockstep_emulator(config.emulator_settings()) as (emulator, _):
            thread.join(timeout=60.0)
        recorder.close(plots=False)
    assert result and result[0].outcome is RunOutcome.COMPLETED, result
    command_id = Codec(config.bus.node_id).frame_id(ForceCommand)
    trace = read_trace(tmp_path)
    n = round(duration_s * config.rate_hz)
    simulation = simulation_settings(config, duration_s)
    sim = simulate_pendulum(build_controller(config.controller), config.x0, simulation)
    step_rad = math.tau / config.encoder.pole_counts_per_rev
    sim_counts = np.rint(sim.x1[:: simulation.control_steps][:n] / step_rad)
    np.testing.assert_array_equal(trace["pole_counts"][:n], sim_counts)
    commands = [line for line in (tmp_path / "can.log").read_text().splitlines() if f" {command_id:03X}#" in line]
    assert len(commands) == loop.drive.counters.feedback_frames, "one command per sample, none without one"
    assert emulator.counters.commands_accepted == len(commands)


def test_the_plant_time_clock_follows_the_samples_and_falls_back_to_wall_time_when_they_stop() -> None:
    stamps = iter([0.001, 0.002, 0.004])
    current = [0.0]
    answers = iter([True, True, True, False, False])
    timeouts: list[float] = []
    wall = iter(np.arange(100) * 0.5)

    def await_sample(timeout_s: float) -> bool:
        timeouts.append(timeout_s)
        fresh = next(answers)
        if fresh:
            current[0] = next(stamps)
        return fresh

    clock = PlantTimeClock(1e-3, 2.0, await_sample, lambda: current[0], wall=lambda: float(next(wall)))
    assert clock.start() == 0.0, "plant time from 0, whatever the wall clock reads"
    times = []
    errors = []
    for _ in range(5):
        times.append(clock.wait())
        errors.append(times[-1] - clock.deadline_s)
        clock.finish(0.0)
    assert times[:3] == [0.001, 0.002, 0.004]  # the first sample on the first deadline, the stamps exactly
    assert errors[:3] == pytest.approx([0.0, 0.0, 0.001])  # a lost sample shows as one period of error
    assert times[3] == pytest.approx(0.004 + 0.5) and times[4] == pytest.approx(0.004 + 1.0)  # wall time waited
    assert timeouts == [2.0, 2.0, 2.0, 2.0, 1e-3], "after a timeout: one period at a time"
    assert clock.overruns == 0 and clock.skipped_periods == 0


def test_lockstep_reaches_the_emulator_and_its_command_line() -> None:
    config = lockstep_config(loop={"lockstep_backstop_s": 8.0})
    settings = config.emulator_settings()
    assert settings.lockstep and settings.lockstep_backstop_s == 8.0
    args = command_line_args(settings)
    assert "--lockstep" in args
    assert settings_from_args(build_parser().parse_args(args)) == settings


def test_lockstep_refuses_injected_frame_drops_and_latency_naming_the_fields() -> None:
    for faults in ({"frame_drop_probability": 0.01}, {"extra_latency_s": 0.002}):
        with pytest.raises(ValueError, match="frame_drop_probability = 0 and extra_latency_s = 0"):
            lockstep_config(emulator={"faults": faults})
