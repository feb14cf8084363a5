"""The emulated twin of fasmc_hil/drives/native.py: the project's DBC protocol on the drive's side.

Each twin is one drive session: it draws a random session nonce when it starts, announces it in DriveSession with
every heartbeat, and accepts only commands bound to it (hil_protocol.codec), so a replayed log of an earlier
session cannot enable it: those frames fail their CRC and are counted as rejected.

Frames in: ForceCommand (the watchdog judged on the command's arrival time first; then the alive counter, a new stream
after a watchdog gap starts afresh) and QuickStop; frames out: EncoderFeedback (quantised counts of the plant state,
optionally noisy, delayed and dropped as configured) and DriveStatus. Drive decisions are plant_emulator.drive's
(pure). Before a command changes the force, the plant is integrated up to the command's arrival with the old force, so
the held force switches when the command arrives, not at the next tick.
"""

from __future__ import annotations

import logging
import math
import secrets
from collections import deque
from collections.abc import Callable

import can
import numpy as np

from hil_protocol.alive_counter import AliveCounterCheck, next_alive_counter
from hil_protocol.codec import MAX_SESSION_NONCE, Codec, FrameError, RejectReason
from hil_protocol.frames import DriveSession, DriveStatus, EncoderFeedback, ForceCommand, QuickStop
from hil_protocol.scaling import cart_m_to_counts, pole_rad_to_counts
from hil_protocol.states import FaultCode, NodeState
from plant_emulator.config import EmulatorSettings
from plant_emulator.counters import REPEATED_COUNTER, EmulatorCounters
from plant_emulator.drive import Drive, DriveLimits, accept_command, check_watchdog, trip
from plant_emulator.plant import Plant

logger = logging.getLogger("plant_emulator")


class NativeDriveTwin:
    """The drive node of ``settings.bus`` speaking fasmc_hil.dbc, in front of ``plant``."""

    def __init__(
        self,
        settings: EmulatorSettings,
        plant: Plant,
        counters: EmulatorCounters,
        rng: np.random.Generator,
        send: Callable[[can.Message], bool],
    ) -> None:
        self.settings = settings
        self._plant = plant
        self.counters = counters
        self._rng = rng
        self._send = send
        #: drawn from the OS's randomness, not from the seeded ``rng``: every start of a drive is a new session
        self.session_nonce = 1 + secrets.randbelow(MAX_SESSION_NONCE)
        self._codec = Codec(settings.bus.node_id, settings.bus.native_base_id, session_nonce=self.session_nonce)
        self._limits = DriveLimits(settings.emulator.drive_force_limit_n, settings.emulator.drive_watchdog_timeout_s)
        self._faults = settings.emulator.faults
        # load the encoders' compiled kernel now: on its first call in the first tick it held the loop ~0.3 s
        # (seconds under load) just after serving began (tests/test_emulator_warm_start.py)
        pole_rad_to_counts(0.0, settings.encoder)
        self._pole_count_range = self._codec.signal_range(EncoderFeedback, "pole_counts")
        self._cart_count_range = self._codec.signal_range(EncoderFeedback, "cart_counts")
        latency_slots = math.ceil(self._faults.extra_latency_s * settings.rate_hz) + 2
        self._delay_line: deque[tuple[float, int, int]] = deque(maxlen=latency_slots)
        self._command_check = AliveCounterCheck()
        self._encoder_counter = 0
        self._status_counter = 0
        self._session_counter = 0
        self.drive = Drive()

    @property
    def watchdog_armed(self) -> bool:
        """The watchdog runs while the drive is ENABLED."""
        return self.drive.state is NodeState.ENABLED

    @property
    def watchdog_timeout_s(self) -> float:
        return self._limits.watchdog_timeout_s

    # --- the shell's calls ---------------------------------------------------------------------------------
    def handle(self, msg: can.Message, now_s: float) -> None:
        """A frame arrived at ``now_s``."""
        self._advance_plant_to(now_s)
        try:
            frame = self._codec.decode(msg)
        except FrameError as error:
            if error.reason is RejectReason.UNKNOWN_ID:
                self.counters.frames_ignored += 1
            else:
                self.counters.count_rejected(error.reason.value)
                logger.debug("rejected frame: %s", error)
            return
        if isinstance(frame, ForceCommand):
            self._handle_command(frame, now_s)
        elif isinstance(frame, QuickStop):
            self.counters.quick_stops += 1
            self._set_drive(trip(self.drive, FaultCode.QUICK_STOP), f"quick stop from {frame.source.name}")
        else:
            self.counters.frames_ignored += 1

    def tick(self, now_s: float) -> None:
        """Once per feedback period: integrate up to now, check the watchdog, publish an encoder frame."""
        self._advance_plant_to(now_s)
        drive = check_watchdog(self.drive, now_s, self._limits)
        self._note_watchdog(drive)
        self._set_drive(drive, "watchdog")
        self._publish_encoder(now_s)

    def publish_status(self, now_s: float) -> None:
        """The drive's heartbeat: its session, then state, fault, applied force, frames rejected."""
        session = DriveSession(self.session_nonce, self._session_counter)
        self._session_counter = next_alive_counter(self._session_counter)
        self._send(self._codec.encode(session))
        drive = self.drive
        status = DriveStatus(
            state=drive.state,
            fault=drive.fault,
            applied_force_n=round(drive.applied_force_n, 2),
            rejected_frames=min(self.counters.rejected_total, 0xFFFF),
            counter=self._status_counter,
        )
        self._status_counter = next_alive_counter(self._status_counter)
        if self._send(self._codec.encode(status)):
            self.counters.status_frames_sent += 1

    # --- frames in ------------------------------------------------------------------------------------------
    def _handle_command(self, command: ForceCommand, now_s: float) -> None:
        if self._faults.frame_drop_probability and self._rng.random() < self._faults.frame_drop_probability:
            self.counters.injected_drops += 1
            return
        watched = check_watchdog(self.drive, now_s, self._limits)  # on time, before anything of this command acts
        self._note_watchdog(watched)
        self._set_drive(watched, "watchdog: command after a silence longer than the timeout")
        last_s = watched.last_command_s
        if last_s is None or now_s - last_s > self._limits.watchdog_timeout_s:
            self._command_check.reset()  # a new command stream (e.g. a restarted controller) starts afresh
        check = self._command_check.check(command.counter)
        if not check.accepted:
            self.counters.count_rejected(REPEATED_COUNTER)
            return
        self.counters.commands_lost += check.lost
        drive = accept_command(watched, command, now_s, self._limits)
        self.counters.commands_accepted += 1
        self.counters.saturated_commands += drive.saturated
        self._set_drive(drive, "command")
        if drive.state is NodeState.ENABLED and self._plant.held:
            self._plant.release(now_s)
            logger.info("drive enabled: plant released from its initial state %s", self.settings.initial_state)

    def _note_watchdog(self, drive: Drive) -> None:
        """Count a watchdog trip that ``drive`` (the result of check_watchdog) is about to latch."""
        if drive.fault is FaultCode.WATCHDOG and self.drive.state is not NodeState.FAULT:
            self.counters.watchdog_trips += 1

    def _set_drive(self, drive: Drive, reason: str) -> None:
        if drive.state is not self.drive.state:
            logger.info(
                "drive %s -> %s (%s, fault %s)",
                self.drive.state.name,
                drive.state.name,
                reason,
                drive.fault.name,
            )
        self.drive = drive

    def _advance_plant_to(self, now_s: float) -> None:
        if self._plant.advance_to(now_s, self.drive.applied_force_n):
            x = float(self._plant.state[2])
            self._set_drive(trip(self.drive, FaultCode.END_STOP), f"end stop at x = {x:+.3f} m")

    # --- frames out -----------------------------------------------------------------------------------------
    def _publish_encoder(self, now_s: float) -> None:
        state = self._plant.state
        angle_rad = float(state[0])
        if self._faults.sensor_noise_rad > 0.0:
            angle_rad += self._faults.sensor_noise_rad * float(self._rng.standard_normal())
        encoder = self.settings.encoder  # quantised as the simulator does (cartpole.measurement)
        pole = _clamp_count(pole_rad_to_counts(angle_rad, encoder), self._pole_count_range)
        cart = _clamp_count(cart_m_to_counts(float(state[2]), encoder), self._cart_count_range)
        self._delay_line.append((now_s + self._faults.extra_latency_s, pole, cart))
        while self._delay_line and self._delay_line[0][0] <= now_s:
            _, pole, cart = self._delay_line.popleft()
            counter = self._encoder_counter
            self._encoder_counter = next_alive_counter(counter)
            if self._faults.frame_drop_probability and self._rng.random() < self._faults.frame_drop_probability:
                self.counters.injected_drops += 1
                continue
            if self._send(self._codec.encode(EncoderFeedback(pole, cart, counter))):
                self.counters.encoder_frames_sent += 1


def _clamp_count(counts: int, count_range: tuple[float, float]) -> int:
    """Saturate an encoder count at its signal's range (the frame cannot carry more)."""
    return int(max(count_range[0], min(count_range[1], counts)))
