"""Issue 11, finding 3: the emulated drive judges its watchdog on time before it applies a command.

A command that arrives after a silence longer than the watchdog timeout (e.g. queued while the drive's loop
was held up) must trip FAULT (WATCHDOG), not be taken as the start of a new stream. The real twin, the real
plant and frames from the real codec; the twin's frames go out on a real virtual bus.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np

from hil_protocol import Codec, FaultCode, ForceCommand, NodeState, next_alive_counter
from plant_emulator.config import EmulatorSettings
from plant_emulator.counters import EmulatorCounters
from plant_emulator.drive import Drive, DriveLimits, accept_command
from plant_emulator.emulator import PlantEmulator
from plant_emulator.plant import Plant
from plant_emulator.profiles.native import NativeDriveTwin

LIMITS = DriveLimits(force_limit_n=100.0, watchdog_timeout_s=0.05)


def test_a_command_after_a_silence_longer_than_the_timeout_trips_the_watchdog_first() -> None:
    drive = accept_command(Drive(), ForceCommand(0.0, enable=False), 0.0, LIMITS)
    drive = accept_command(drive, ForceCommand(40.0, enable=True), 0.001, LIMITS)
    assert drive.state is NodeState.ENABLED
    late = accept_command(drive, ForceCommand(40.0, enable=True), 0.301, LIMITS)
    assert late.state is NodeState.FAULT and late.fault is FaultCode.WATCHDOG and late.applied_force_n == 0.0
    in_time = accept_command(drive, ForceCommand(40.0, enable=True), 0.051, LIMITS)
    assert in_time.state is NodeState.ENABLED and in_time.applied_force_n == 40.0


def test_the_twin_faults_on_a_queued_command_after_300_ms_of_silence() -> None:
    settings = EmulatorSettings(rate_hz=200.0)
    counters = EmulatorCounters()
    rng = np.random.default_rng(0)
    with can.Bus(interface="virtual", channel="hardening-watchdog") as bus:

        def send(msg: can.Message) -> bool:
            bus.send(msg)
            return True

        twin = NativeDriveTwin(settings, Plant(settings, counters, rng), counters, rng, send)
        codec = Codec(settings.bus.node_id, settings.bus.native_base_id, session_nonce=twin.session_nonce)
        counter = 0
        t = 100.0
        for force_n, enable in ((0.0, False), (40.0, True), (40.0, True)):
            twin.handle(codec.encode(ForceCommand(force_n, enable, counter=counter)), t)
            counter = next_alive_counter(counter)
            t += 0.005
        assert twin.drive.state is NodeState.ENABLED and twin.drive.applied_force_n == 40.0
        silence_s = 6 * settings.emulator.drive_watchdog_timeout_s  # no tick ran: the drive's loop was held up
        twin.handle(codec.encode(ForceCommand(40.0, True, counter=counter)), t + silence_s)
        assert twin.drive.state is NodeState.FAULT and twin.drive.fault is FaultCode.WATCHDOG
        assert twin.drive.applied_force_n == 0.0 and counters.watchdog_trips == 1


def test_a_drive_loop_slower_than_the_bus_reads_its_whole_backlog_each_pass() -> None:
    """The emulator's loop held up (each tick 40 ms at 50 Hz: ticks skipped, as in the loaded vcan guest) while
    commands arrive at 100 Hz: every pass must read all that arrived, so commands are applied without a backlog and
    the watchdog trips one timeout after the last command on the bus. (Reading one frame per pass, the emulator fell
    seconds behind the bus: in the guest under two CPU hogs a 5 s watchdog tripped 6.9 s after the last command.)"""
    tick_hold_s = 0.04
    settings = EmulatorSettings(rate_hz=50.0, emulator={"drive_watchdog_timeout_s": 0.5})
    with (
        can.Bus(interface="virtual", channel="hardening-backlog") as emulator_bus,
        can.Bus(interface="virtual", channel="hardening-backlog") as bus,
    ):
        emulator = PlantEmulator(emulator_bus, settings)
        profile = emulator.profile
        real_tick = profile.tick

        def held_tick(now_s: float) -> None:
            real_tick(now_s)
            time.sleep(tick_hold_s)

        profile.tick = held_tick
        stop = threading.Event()
        thread = threading.Thread(target=emulator.run, args=(stop,), daemon=True)
        thread.start()
        try:
            deadline_s = time.monotonic() + 30.0
            while emulator.counters.encoder_frames_sent < 3:  # serving (the plant's kernels compiled)
                assert time.monotonic() < deadline_s, "the emulator never served"
                time.sleep(0.01)
            codec = Codec(settings.bus.node_id, settings.bus.native_base_id, session_nonce=profile.session_nonce)
            counter = 0
            sent = 0
            start_s = time.monotonic()
            while (now_s := time.monotonic()) < start_s + 2.0:  # 100 Hz by time for 2 s
                bus.send(codec.encode(ForceCommand(0.001, enable=sent > 0, counter=counter)))
                last_sent_s = now_s
                counter = next_alive_counter(counter)
                sent += 1
                time.sleep(max(0.0, start_s + sent * 0.01 - time.monotonic()))
            while emulator.drive.state is not NodeState.FAULT:
                assert time.monotonic() < last_sent_s + 30.0, "the watchdog never tripped"
                time.sleep(0.01)
        finally:
            stop.set()
            thread.join(10.0)
    drive = emulator.drive
    assert drive.fault is FaultCode.WATCHDOG and emulator.counters.watchdog_trips == 1
    assert emulator.counters.commands_accepted == sent
    assert emulator.counters.skipped_ticks > 0, "the loop was slower than its ticks"
    # one pass late at most: the longest tick lateness the emulator measured, the hold and a period
    bound_s = emulator.counters.max_tick_lateness_s + tick_hold_s + 1.0 / settings.rate_hz
    assert drive.last_command_s is not None and drive.last_command_s - last_sent_s <= bound_s, (
        drive.last_command_s - last_sent_s,
        bound_s,
    )
