"""Real-time shell: CPU choice, SCHED_FIFO/affinity granted or refused with a warning, everything undone after."""

from __future__ import annotations

import gc
import os
import sys

import pytest

from fasmc_hil.config import LoopConfig
from fasmc_hil.realtime import realtime_thread, run_cpu, tuned_interpreter


def test_cpu_choice() -> None:
    allowed = os.sched_getaffinity(0)
    assert run_cpu(LoopConfig(cpu_affinity="off")) is None
    assert run_cpu(LoopConfig(cpu_affinity=min(allowed))) == min(allowed)
    assert run_cpu(LoopConfig(cpu_affinity="auto")) in allowed


def test_realtime_thread_grants_or_warns_and_restores_the_thread() -> None:
    policy, cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    with realtime_thread(LoopConfig(realtime_priority=10, cpu_affinity="auto"), priority_drop=1) as grant:
        if grant.sched_fifo_priority is None:
            assert any("SCHED_FIFO priority 9 refused" in w for w in grant.warnings)
        else:
            assert grant.sched_fifo_priority == 9
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 9
        assert grant.cpu is not None and os.sched_getaffinity(0) == {grant.cpu}
    assert os.sched_getscheduler(0) == policy and os.sched_getaffinity(0) == cpus


def test_no_realtime_asked_means_none_tried() -> None:
    with realtime_thread(LoopConfig(realtime_priority=None, cpu_affinity="off")) as grant:
        assert grant.sched_fifo_priority is None and grant.cpu is None and grant.warnings == []


def test_tuned_interpreter_freezes_gc_and_restores_it() -> None:
    interval, enabled = sys.getswitchinterval(), gc.isenabled()
    with tuned_interpreter(LoopConfig(switch_interval_s=2e-4)):
        assert not gc.isenabled()
        assert sys.getswitchinterval() == pytest.approx(2e-4)
        assert gc.get_freeze_count() > 0
    assert sys.getswitchinterval() == interval and gc.isenabled() == enabled and gc.get_freeze_count() == 0
