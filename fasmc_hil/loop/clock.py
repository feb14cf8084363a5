"""The run loop's clocks: absolute deadlines on ``time.perf_counter`` (real time), or the plant's samples (lockstep).

``DeadlineClock`` (real time): ``wait`` sleeps until ``spin_s`` before the deadline (the OS wakes threads late by
tens of µs), then busy-waits to it. ``finish`` moves to the next deadline with hil_protocol.cycle's policy, shared
with the plant emulator: a cycle that ended after the next deadline is an overrun and the missed deadlines are
skipped (the grid is kept, no burst of catch-up cycles). ``PlantTimeClock`` (lockstep): a cycle per feedback
sample, the loop's time is plant time from 0, with a wall-clock backstop for a dead peer. Both offer ``start``
(returns the start on the loop's time base), ``wait``, ``finish``, ``deadline_s``, ``woke_wall_s``, ``overruns``
and ``skipped_periods`` to the run loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from hil_protocol.cycle import next_deadline


class DeadlineClock:
    """The deadline grid of one loop: ``start``, then per cycle ``wait`` and ``finish``."""

    def __init__(
        self,
        period_s: float,
        spin_s: float,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.period_s = period_s
        self.spin_s = spin_s
        self.clock = clock
        self._sleep = sleep
        self.deadline_s = 0.0
        self.woke_wall_s = 0.0  # when the latest wait returned (the same clock: this loop's time is wall time)
        self.overruns = 0
        self.skipped_periods = 0

    def start(self) -> float:
        """Start now: the first deadline is one period on. Returns the start on this clock (the loop's time base)."""
        now_s = self.clock()
        self.deadline_s = now_s + self.period_s
        return now_s

    def wait(self) -> float:
        """Block until the current deadline; returns the time woken (its lateness is the period error)."""
        clock = self.clock
        deadline = self.deadline_s
        wait = deadline - self.spin_s - clock()
        if wait > 0.0:
            self._sleep(wait)
        while (now := clock()) < deadline:
            pass
        self.woke_wall_s = now
        return now

    def finish(self, done_s: float) -> int:
        """The cycle ended at ``done_s``: on to the next deadline ahead; returns the deadlines missed (0: in time)."""
        self.deadline_s, missed = next_deadline(self.deadline_s, self.period_s, done_s)
        if missed:
            self.overruns += 1
            self.skipped_periods += missed
        return missed

    def shift(self, delta_s: float) -> None:
        """Move the grid (e.g. to a phase after the drive's feedback frames)."""
        self.deadline_s += delta_s


class PlantTimeClock:
    """Lockstep: a cycle starts when the next feedback sample arrives, and the loop's time is the plant's.

    ``await_sample(timeout_s)`` blocks until a fresh sample was received (True) or ``timeout_s`` of wall time has
    passed (False); ``sample_stamp()`` is that sample's stamp on the drive's time base (native: k · period). The
    loop's time starts at 0 and is the stamp plus a fixed offset that puts the first sample on the first deadline,
    so run time is plant time and ``wait() - deadline_s`` (the period error) is 0 unless samples were lost. No
    sample for ``backstop_s`` of wall time: the peer counts as dead, the loop's time runs on by the wall time waited
    (so liveness trips and a fault tail ends), and until the next sample the cycles wait one period of wall time
    each.
    There are no deadlines to miss: ``overruns`` and ``skipped_periods`` stay 0. ``woke_wall_s`` is the wall time
    (``time.perf_counter``) the cycle started, for its compute time.

    Samples slower than the loop (``sample_period_s``, a whole number of periods; ODrive estimates at 100 Hz under
    a 1 kHz loop): after a sample the cycles of the periods before the next one do not wait (``held_period``: the
    cycle is a period of plant time with the sample held, its command advances the plant as a sample's does).
    """

    def __init__(
        self,
        period_s: float,
        backstop_s: float,
        await_sample: Callable[[float], bool],
        sample_stamp: Callable[[], float],
        wall: Callable[[], float] = time.perf_counter,
        sample_period_s: float | None = None,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        if sample_period_s is not None and sample_period_s < period_s:
            raise ValueError(f"sample_period_s must be at least the period {period_s}, got {sample_period_s}")
        if not backstop_s > 0.0:
            raise ValueError(f"backstop_s must be positive, got {backstop_s}")
        self.period_s = period_s
        self.backstop_s = backstop_s
        self._await_sample = await_sample
        self._sample_stamp = sample_stamp
        self._wall = wall
        self.time_s = 0.0
        self.deadline_s = 0.0
        self.woke_wall_s = 0.0
        self.sample_period_s = period_s if sample_period_s is None else sample_period_s
        self.held_period = False  # the latest wait returned at once: a period between two samples
        self._next_sample_s = 0.0  # the loop time the next sample is expected at
        self.silent = False  # the latest wait ran into a timeout: the peer is taken for dead until a sample arrives
        self.overruns = 0
        self.skipped_periods = 0
        self._offset_s: float | None = None  # loop time = stamp + offset (None: no sample yet)

    def start(self) -> float:
        """The loop's time starts at 0 (plant time, not a wall epoch: an epoch of 2^15 s, a machine up 9 h, has a
        rounding unit of 7.3e-12 s that would show in every cycle's time); the first sample is expected one period
        later. Returns 0.0, the start on the loop's time base."""
        self.time_s = 0.0
        self.deadline_s = self.period_s
        return 0.0

    def wait(self) -> float:
        """Block until the next sample (or the timeout); returns the cycle's time on the loop's (plant) time base."""
        wall = self._wall
        began = wall()
        self.held_period = (
            self._offset_s is not None
            and not self.silent
            and self.deadline_s < self._next_sample_s - 0.5 * self.period_s
        )
        if self.held_period:
            self.woke_wall_s = began
            self.time_s = self.deadline_s
            return self.time_s
        fresh = self._await_sample(self.period_s if self.silent else self.backstop_s)
        self.woke_wall_s = woke = wall()
        if fresh:
            stamp = self._sample_stamp()
            if self._offset_s is None:
                self._offset_s = self.deadline_s - stamp
            self.time_s = self._offset_s + stamp
            self._next_sample_s = self.time_s + self.sample_period_s
            self.silent = False
        else:
            waited = woke - began
            self.time_s += waited
            if self._offset_s is not None:
                self._offset_s += waited
            self.silent = True
        return self.time_s

    def finish(self, done_s: float) -> int:
        """The cycle ended (``done_s``, wall time, unused: nothing is late in lockstep); the next sample is
        expected one period on. Returns 0 (no deadline missed)."""
        self.deadline_s = self.time_s + self.period_s
        return 0
