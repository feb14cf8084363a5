"""The plant emulator: an emulated drive profile and the nonlinear cart-pole behind a CAN bus, as a thin shell.

The plant (plant_emulator/plant.py: state, integration with the held force, disturbances, end stops, the hold
until the drive is first enabled) is shared by every emulated drive profile; the frames are the profile's
(plant_emulator/profiles/native.py for the project's DBC protocol). This shell owns the bus and the timing.

Timing: one loop waits on the bus until the next tick (1 / rate_hz, absolute deadlines on the monotonic clock),
handing every frame to the profile as it arrives; each pass reads all frames waiting (up to
``RECEIVE_BATCH_MAX_FRAMES``), so a loop held up does not fall behind the bus. Each tick the profile integrates up
to now, checks its watchdog and publishes feedback; status goes out every ``status_period_s``. Missed ticks follow
hil_protocol.cycle's policy, the run loop's too: the grid is kept and the missed ticks are skipped (no burst of
stale frames).

Lockstep (``settings.lockstep``, as PX4 SITL with its simulator): no wall-clock ticks. The emulator publishes the
feedback of emulator time k·T, waits for a command, and each accepted command (``lockstep_exchange``, a function of
the profile and the frame only) advances exactly one period with that command's force and publishes sample k+1;
status goes out every ``status_period_s`` of emulator time, before that sample. So the trajectory depends on the
exchange only, not on how fast either side runs. While it waits, the latest sample is repeated unchanged every
``LOCKSTEP_REPEAT_S`` of wall time (same alive counter: the controller counts it as a repeat, not a new sample),
for a controller that was not listening yet. The drive's watchdog runs on emulator time, plus a wall backstop:
``lockstep_backstop_s`` of wall time without a command while ENABLED lets emulator time run on to the watchdog's
timeout (the plant integrating the held force meanwhile, as a real drive's would), so a dead controller is
detected by time and the drive latches WATCHDOG.

Until the drive is first ENABLED the plant is held at its initial state (``hold_until_enabled``, default on),
so the pendulum does not fall while the controller process starts; after that it runs freely, also when the
drive faults (then with zero force).
"""

from __future__ import annotations

import importlib
import logging
import math
import threading
import time
from typing import Any, Protocol

import can
import numpy as np

from hil_protocol.cycle import next_deadline
from plant_emulator.config import EmulatorSettings
from plant_emulator.counters import EmulatorCounters
from plant_emulator.drive import Drive
from plant_emulator.plant import Plant
from plant_emulator.profiles import EMULATED_PROFILES

logger = logging.getLogger("plant_emulator")

#: real time: frames handed to the profile in one pass of the loop at most. A pass reads every frame that arrived
#: (reading one per pass, a loop slowed below the bus's frame rate fell seconds behind it: stale commands applied,
#: the watchdog judged late), and the bound keeps a flood of frames from starving the ticks.
RECEIVE_BATCH_MAX_FRAMES = 256

#: lockstep: repeat the latest sample after this much wall time without a command (a controller not yet listening).
#: Long against an exchange even in the slow vcan VM (tens of ms there): a repeat is extra work for the controller.
LOCKSTEP_REPEAT_S = 0.5


class SteppedProfile(Protocol):
    """What lockstep needs of an emulated drive profile (plant_emulator/profiles/)."""

    counters: EmulatorCounters

    @property
    def watchdog_armed(self) -> bool:
        """The drive's watchdog is running (native: ENABLED; ODrive: the cart axis in closed loop)."""
        ...

    @property
    def watchdog_timeout_s(self) -> float | None:
        """The drive's watchdog timeout (None: no watchdog), for the lockstep backstop's jump."""
        ...

    def handle(self, msg: can.Message, now_s: float) -> None: ...
    def tick(self, now_s: float) -> None: ...
    def publish_status(self, now_s: float) -> None: ...


def lockstep_time_s(k: int, period_s: float, internal_step_s: float) -> float:
    """Emulator time of lockstep sample k: k periods, read half an internal step late.

    The plant counts whole internal steps as int((t - release) / step) with the release at an exact k·period, so
    half a step of margin makes that count exact (k · steps per period) despite binary round-off.
    """
    return k * period_s + 0.5 * internal_step_s


def lockstep_exchange(
    profile: SteppedProfile, msg: can.Message, k: int, period_s: float, internal_step_s: float, status_every: int
) -> int:
    """A frame arrived while the plant stands at sample ``k``: hand it to the profile at that time; if it was an
    accepted command, integrate one period with it, publish status (every ``status_every`` samples) and sample
    k+1. Returns the sample the plant stands at now."""
    accepted = profile.counters.commands_accepted
    profile.handle(msg, k * period_s)
    if profile.counters.commands_accepted == accepted:
        return k
    k += 1
    now_s = lockstep_time_s(k, period_s, internal_step_s)
    if k % status_every == 0:
        profile.publish_status(now_s)
    profile.tick(now_s)
    return k


class PlantEmulator:
    """Drive + cart-pole on ``bus`` for the drive node id of ``settings.bus``; ``run`` until ``stop`` is set."""

    def __init__(self, bus: can.BusABC, settings: EmulatorSettings | None = None) -> None:
        settings = settings or EmulatorSettings()
        self._bus = bus
        self.settings = settings
        self._period_s = 1.0 / settings.rate_hz
        self.counters = EmulatorCounters()
        rng = np.random.default_rng(settings.emulator.faults.seed)
        self._plant = Plant(settings, self.counters, rng)
        module_name, class_name = EMULATED_PROFILES[settings.profile]
        twin = getattr(importlib.import_module(module_name), class_name)
        self._profile = twin(settings, self._plant, self.counters, rng, self._send)
        #: lockstep: the frames sent since the latest sample began (what a repeat sends again)
        self._sample_frames: list[can.Message] = []

    # --- read-only views for the embedding process (thread-safe: values are replaced, never mutated) -------
    @property
    def plant_state(self) -> np.ndarray:
        """True plant state [phi, phi_dot, x, x_dot] (a copy)."""
        return self._plant.state.copy()

    @property
    def profile(self) -> Any:
        """The emulated drive profile (plant_emulator/profiles), for tests that act on the drive itself."""
        return self._profile

    @property
    def drive(self) -> Drive:
        return self._profile.drive

    # --- loop ---------------------------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> EmulatorCounters:
        """Serve the bus until ``stop`` is set; returns the counters."""
        if self.settings.lockstep:
            self._run_lockstep(stop)
        else:
            self._run_timed(stop)
        if hasattr(self._profile, "close"):  # optional: a profile with threads of its own (python-canopen's heartbeat)
            self._profile.close()
        logger.info("emulator stopped: %s", self.counters.as_dict())
        return self.counters

    def _run_timed(self, stop: threading.Event) -> None:
        start_s = time.monotonic()
        if not self.settings.hold_until_enabled:
            self._plant.release(start_s)
        next_tick_s = start_s
        next_status_s = start_s
        logger.info(
            "emulator serving drive node %d at %g Hz (%s)",
            self.settings.bus.node_id,
            self.settings.rate_hz,
            "plant held until the drive is enabled" if self._plant.held else "plant running",
        )
        profile = self._profile
        while not stop.is_set():
            msg = self._receive(max(0.0, next_tick_s - time.monotonic()))
            now_s = time.monotonic()
            handled = 0
            while msg is not None:  # every frame that arrived: a pass never leaves a backlog for the next
                profile.handle(msg, now_s)
                handled += 1
                msg = self._receive(0.0) if handled < RECEIVE_BATCH_MAX_FRAMES else None
            if now_s >= next_tick_s:
                profile.tick(now_s)
                if now_s - next_tick_s > self.counters.max_tick_lateness_s:
                    self.counters.max_tick_lateness_s = now_s - next_tick_s
                next_tick_s, skipped = next_deadline(next_tick_s, self._period_s, now_s)
                self.counters.skipped_ticks += skipped
            if now_s >= next_status_s:
                profile.publish_status(now_s)
                next_status_s, _ = next_deadline(next_status_s, self.settings.status_period_s, now_s)

    def _run_lockstep(self, stop: threading.Event) -> None:
        """One period per accepted command; the wall clock only for repeats and the watchdog's backstop."""
        settings = self.settings
        period_s = self._period_s
        step_s = settings.emulator.internal_step_s
        status_every = max(1, round(settings.status_period_s / period_s))
        profile = self._profile
        watchdog_periods = math.ceil((profile.watchdog_timeout_s or settings.lockstep_backstop_s) / period_s) + 1
        if not settings.hold_until_enabled:
            self._plant.release(0.0)
        logger.info(
            "emulator serving drive node %d in lockstep, %g Hz of plant time (%s)",
            settings.bus.node_id,
            settings.rate_hz,
            "plant held until the drive is enabled" if self._plant.held else "plant running",
        )
        k = 0
        profile.publish_status(lockstep_time_s(k, period_s, step_s))
        self._sample_frames.clear()
        profile.tick(lockstep_time_s(k, period_s, step_s))
        last_command_wall_s = time.monotonic()
        while not stop.is_set():
            msg = self._receive(LOCKSTEP_REPEAT_S)
            now_wall_s = time.monotonic()
            if msg is not None:
                sample = k
                frames = list(self._sample_frames)
                self._sample_frames.clear()
                k = lockstep_exchange(profile, msg, k, period_s, step_s, status_every)
                if k != sample:
                    last_command_wall_s = now_wall_s
                    continue
                self._sample_frames[:0] = frames  # not a command: the latest sample stays the one to repeat
            if now_wall_s - last_command_wall_s > settings.lockstep_backstop_s and profile.watchdog_armed:
                k += watchdog_periods  # the controller is gone: emulator time runs on to the watchdog's timeout
                self.counters.lockstep_backstops += 1
                self._sample_frames.clear()
                profile.tick(lockstep_time_s(k, period_s, step_s))
                profile.publish_status(lockstep_time_s(k, period_s, step_s))
                last_command_wall_s = now_wall_s
            elif msg is None:
                self.counters.lockstep_repeats += 1
                frames = list(self._sample_frames)
                # the heartbeat too (with the drive's session): a controller that joined late learns the session,
                # else its commands could never be accepted and the exchange would never start
                profile.publish_status(lockstep_time_s(k, period_s, step_s))
                self._sample_frames[:] = frames
                for frame in frames:  # unchanged, alive counter included: a repeat, not a new sample
                    self._transmit(frame)

    def _receive(self, timeout_s: float) -> can.Message | None:
        try:
            return self._bus.recv(timeout=timeout_s)
        except can.CanError as error:
            self.counters.receive_errors += 1
            logger.warning("receive failed: %s", error)
            time.sleep(max(timeout_s, self._period_s))  # a failing bus must not turn the loop into a spin
            return None

    def _send(self, msg: can.Message) -> bool:
        """The profile's sends; in lockstep also kept as the latest sample's frames, for repeats."""
        if self.settings.lockstep:
            self._sample_frames.append(msg)
        return self._transmit(msg)

    def _transmit(self, msg: can.Message) -> bool:
        try:
            self._bus.send(msg, timeout=self._period_s)
        except can.CanError as error:
            self.counters.send_errors += 1
            logger.debug("send failed: %s", error)
            return False
        return True
