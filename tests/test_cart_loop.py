"""The cart loop around u7 (fasmc_hil.control.cart_outer): in the simulator under HIL conditions on a ±0.4 m track,
over the embedded bus with the real emulator, and the end stops when the cart is driven into them."""

from __future__ import annotations

import math
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numba import njit

from fasmc_hil.config import RunConfig
from fasmc_hil.control.base import KERNEL_SIGNATURE, Controller
from fasmc_hil.control.cart_outer import catch_rate
from fasmc_hil.control.configs import CartLoopConfig, LqrConfig
from fasmc_hil.control.registry import build_controller
from fasmc_hil.params import CONSTRAINT_DELTA_RAD
from fasmc_hil.run import execute_run
from fasmc_hil.simulation import SimulationSettings, simulate_pendulum
from hil_protocol.states import NodeState

HIL = SimulationSettings(
    duration_s=60.0,
    control_period_s=1e-3,
    force_limit_n=100.0,
    measurement_delay=True,
    encoder_counts_per_rev=4096,
    rate_filter_time_constant_s=0.002,
    cart_counts_per_m=10_000,
    track_half_length_m=0.4,
)


@pytest.mark.parametrize("x0", [(0.1, 0.0), (0.2, 0.0)])
def test_u7_in_the_cart_loop_balances_the_pole_and_keeps_the_cart_home_for_60_s(x0: tuple[float, float]) -> None:
    trace = simulate_pendulum(build_controller(CartLoopConfig(name="cart_loop")), x0, HIL)
    assert trace.summary.max_abs_x1 < CONSTRAINT_DELTA_RAD and not trace.violated
    assert trace.summary.max_abs_x_cart < 0.35 and trace.summary.end_stop_hits == 0
    assert np.max(np.abs(trace.x_cart[trace.t >= 10.0])) < 0.02
    assert abs(trace.final_state[2]) < 0.02


def test_without_the_loop_u7_runs_into_the_end_stop() -> None:
    u7 = build_controller(CartLoopConfig(name="cart_loop").inner)
    trace = simulate_pendulum(u7, (0.1, 0.0), HIL)
    assert trace.summary.end_stop_hits >= 1 and trace.summary.max_abs_x_cart == pytest.approx(0.4)


#: The paper's start (0.5, 0.8) and a track shorter than LQR's shortest from it (1.012 m with the default weights,
#: ``bench/bench_track.py search``) and longer than the cart loop's with its catch speed unclipped (0.829 m).
PAPER_START = (0.5, 0.8)
SHORT_TRACK = HIL.model_copy(update={"duration_s": 15.0, "track_half_length_m": 0.9})


def test_from_the_papers_start_the_cart_loop_catches_on_a_track_too_short_for_lqr() -> None:
    """Issue 10's goal: from (0.5, 0.8) under HIL conditions, u7 + cart loop keeps |x1| < δ and the cart off the
    stops of a ±0.9 m track; LQR (default weights) and the cart loop without its catch term hit a stop there.
    The catch's cart speed unclipped, as LQR's (both exceed a rig's 2 m/s velocity limit from this start)."""
    unclipped = CartLoopConfig(name="cart_loop", catch_cart_speed_m_s=None)
    trace = simulate_pendulum(build_controller(unclipped), PAPER_START, SHORT_TRACK)
    assert trace.summary.max_abs_x1 < CONSTRAINT_DELTA_RAD and not trace.violated
    assert trace.summary.end_stop_hits == 0 and trace.summary.max_abs_x_cart < 0.9
    assert np.max(np.abs(trace.x_cart[trace.t >= 10.0])) < 0.02  # and it is back home
    assert np.max(np.abs(trace.internals["catch_rate_rad_s"][trace.t >= 1.0])) == 0.0  # the catch is over by 1 s
    assert np.max(np.abs(trace.v_cart)) > 2.0 and np.max(np.abs(trace.v_cart)) < 10.0
    for other in (LqrConfig(name="lqr"), unclipped.model_copy(update={"catch_gain_1_rad_s": 0.0})):
        assert simulate_pendulum(build_controller(other), PAPER_START, SHORT_TRACK).summary.end_stop_hits >= 1


def test_the_catch_rate_points_at_the_target_outside_its_deadband_and_stops_the_pole_short_of_delta() -> None:
    gain, deadband, stop_acceleration, stop_angle = 240.0, 0.08, 100.0, 0.4
    rate = lambda x1, target: catch_rate(x1, target, gain, deadband, stop_acceleration, stop_angle)  # noqa: E731
    assert rate(0.05, 0.0) == 0.0 and rate(-0.1, -0.03) == 0.0  # inside the deadband: the small-signal loop only
    assert rate(0.2, 0.0) == pytest.approx(-gain * 0.12**2)  # towards the target, quadratic in the excess
    assert rate(-0.2, 0.0) == pytest.approx(gain * 0.12**2)
    # far from the target the rate is the one at which the pole still stops before ±stop_angle:
    assert rate(0.5, -0.2) == pytest.approx(-math.sqrt(2.0 * stop_acceleration * (stop_angle + 0.5)))
    assert rate(-0.3, 0.2) == pytest.approx(math.sqrt(2.0 * stop_acceleration * (stop_angle + 0.3)))
    assert rate(0.45, 0.6) == 0.0 and rate(-0.45, -0.6) == 0.0  # never outward beyond the stopping angle
    assert rate(-0.45, 0.2) == pytest.approx(math.sqrt(2.0 * stop_acceleration * (stop_angle + 0.45)))  # inward


def test_the_reference_points_the_pole_so_the_cart_comes_back_and_fades_out_at_large_angles() -> None:
    config = CartLoopConfig(name="cart_loop", reference_filter_s=1e-6)
    loop = build_controller(config)
    loop.step(np.array([0.0, 0.0, 0.1, 0.0]), 1e-3)
    # a cart at +x is brought back by a pole leaning towards -x (φ > 0): r = atan(kp x / g)
    kp_x = config.position_gain_1_s2 * 0.1
    assert loop.internal("reference_rad") == pytest.approx(math.atan(kp_x / 9.8), rel=1e-6)
    assert loop.internal("s") == pytest.approx(-loop.internal("reference_rad"))
    assert loop.internal("catch_rate_rad_s") == 0.0  # the pole within the deadband of its lean
    loop.reset()
    loop.step(np.array([0.4, 0.0, 0.1, 0.0]), 1e-3)  # |x1| beyond fade_end: the paper's law on s = x1 ...
    assert loop.internal("reference_rad") == 0.0 and loop.internal("s") == 0.4
    assert loop.internal("catch_rate_rad_s") < 0.0  # ... told to swing the pole back towards upright
    with pytest.raises(ValueError, match="fade_end_rad \\+ reference_limit_rad"):
        CartLoopConfig(name="cart_loop", reference_limit_rad=0.25)
    with pytest.raises(ValueError, match="catch_stop_angle_rad"):
        CartLoopConfig(name="cart_loop", catch_stop_angle_rad=0.51)


def bus_config(**values: object) -> RunConfig:
    """A run on its own virtual channel; the liveness watchdogs loosened (200 periods, 0.5 s): these tests are
    about the track, and the shared 2-core machine under load stalls a thread for tens of ms (seen: 62 ms, over
    the 50 periods these tests had) and now and then for over 100 ms."""
    return RunConfig.model_validate(
        {
            "bus": {"channel": f"track-{uuid.uuid4().hex[:12]}"},
            "record_plots": False,
            "emulator": {"drive_watchdog_timeout_s": 0.5},
            **values,
            "safety": {"stale_feedback_periods": 200, **values.get("safety", {})},  # type: ignore[dict-item]
        }
    )


def assert_pole_and_cart_kept_in(run_dir: Path, metrics: dict[str, Any]) -> None:
    """The default job's claim: pole inside δ, cart inside 0.35 m and back within 2 cm of the middle after 10 s."""
    trace = np.genfromtxt(run_dir / "trace.csv", delimiter=",", names=True)
    assert np.max(np.abs(trace["x1_rad"])) < CONSTRAINT_DELTA_RAD
    assert np.max(np.abs(trace["cart_x_m"])) < 0.35
    assert np.max(np.abs(trace["cart_x_m"][trace["t_s"] >= 10.0])) < 0.02
    assert metrics["emulator"]["counters"]["end_stop_hits"] == 0


def test_the_default_main_job_over_the_embedded_bus_keeps_pole_and_cart_in(tmp_path: Path) -> None:
    """The default run (cart loop around u7 from (0.2, 0) on ±0.4 m) over the virtual bus with the real emulator,
    in lockstep (plant time: the trajectory does not depend on how fast the machine is). 15 s, not 60: the catch
    and the return to the middle happen in the first 10 s (simulated above for 60 s)."""
    metrics = execute_run(bus_config(duration_s=15.0, loop={"lockstep": True}), tmp_path / "run")
    assert metrics["outcome"] == "completed", metrics["reason"]
    assert metrics["emulator"]["counters"]["lockstep_backstops"] == 0
    assert_pole_and_cart_kept_in(tmp_path / "run", metrics)


STALL_THE_RUN_MAY_FAULT_ON_S = 0.05
"""A stall of the emulated drive's loop (its worst tick lateness) beyond which a real-time run may end faulted.
Measured for this test's run: idle 5.6–7.8 ms (2 runs); under two CPU hogs 14–38 ms (10 runs, all completed); under
two hogs and the rest of the suite 7–28 ms in 4 passing runs, and once 566 ms, where the plant ran 0.57 s on a held
force and the cart velocity limit tripped."""


def test_the_default_main_job_in_real_time_keeps_the_track_whatever_the_machine_allows(tmp_path: Path) -> None:
    """The same run on the wall clock. If the host held the drive's loop no longer than the bound above, it
    completes with the lockstep run's claim; if it held it longer, the plant ran on a stale force and the run may
    end faulted, but only by the safety layer: a cart soft limit, the cart braked short of the stops, force 0."""
    metrics = execute_run(bus_config(duration_s=15.0), tmp_path / "run")
    stall_s = metrics["emulator"]["counters"]["max_tick_lateness_s"]
    if metrics["outcome"] == "completed" or stall_s <= STALL_THE_RUN_MAY_FAULT_ON_S:
        assert metrics["outcome"] == "completed", f"{metrics['reason']} (worst drive tick lateness {stall_s:.3f} s)"
        assert_pole_and_cart_kept_in(tmp_path / "run", metrics)
        return
    assert metrics["outcome"] == "faulted" and metrics["safety"]["fault"] == "SOFT_LIMIT", metrics["reason"]
    assert metrics["emulator"]["counters"]["end_stop_hits"] == 0
    trace = np.genfromtxt(tmp_path / "run" / "trace.csv", delimiter=",", names=True)
    assert np.max(np.abs(trace["cart_x_m"])) < 0.4
    latched = trace["safety_state"] == float(NodeState.FAULT)
    assert latched.any() and np.all(trace["force_applied_n"][latched] == 0.0)


@njit(KERNEL_SIGNATURE, cache=True)
def _constant_force_kernel(packed, state, y, dt_s, internals):  # type: ignore[no-untyped-def]
    internals[0] = packed[0]
    return packed[0]


def constant_force(force_n: float) -> Controller:
    """An open-loop test controller: always this force (it drives the cart into an end stop)."""
    return Controller("constant", _constant_force_kernel, np.array([force_n]), np.empty(0), np.zeros(1), ("f",), 0.51)


def test_a_cart_driven_at_the_stop_latches_the_soft_limit_before_it_and_is_braked(tmp_path: Path) -> None:
    """10 N: the soft limit (braking distance included) trips at ≤ 0.35 m; the brake (the force limit against the
    cart's velocity) stops the cart short of the 0.4 m stop, then the force goes to zero and FAULT latches."""
    cfg = bus_config(x0=(-0.3, 0.0), duration_s=3.0, controller={"name": "u7"})
    metrics = execute_run(cfg, tmp_path / "run", controller=constant_force(10.0))
    assert metrics["outcome"] == "faulted" and metrics["safety"]["fault"] == "SOFT_LIMIT", metrics["reason"]
    assert "cart soft limit: stopping point" in metrics["reason"] or "cart velocity limit" in metrics["reason"]
    trace = np.genfromtxt(tmp_path / "run" / "trace.csv", delimiter=",", names=True)
    tripped = np.flatnonzero(trace["safety_state"] >= float(NodeState.FAULT_REACTION))[0]
    assert abs(trace["cart_x_m"][tripped]) < 0.35
    braking = trace["safety_state"] == float(NodeState.FAULT_REACTION)
    assert np.all(trace["force_applied_n"][braking] == -np.sign(trace["cart_v_est_m_s"][tripped]) * 100.0)
    latched = trace["safety_state"] == float(NodeState.FAULT)
    assert latched.any() and np.all(trace["force_applied_n"][latched] == 0.0)
    assert metrics["emulator"]["counters"]["end_stop_hits"] == 0, "braked before the stop"
    assert np.max(np.abs(trace["cart_x_m"])) < 0.4


def test_a_cart_too_fast_to_brake_hits_the_stop_and_the_drive_reports_it(tmp_path: Path) -> None:
    """The soft limit and velocity limit off: the cart reaches the stop, the drive latches END_STOP and the loop
    trips on it (the hit is recorded by the emulator's counters)."""
    cfg = bus_config(
        x0=(-0.3, 0.0),
        duration_s=3.0,
        controller={"name": "u7"},
        safety={"cart_soft_limit_m": None, "cart_velocity_limit_m_s": None},
    )
    metrics = execute_run(cfg, tmp_path / "run", controller=constant_force(10.0))
    assert metrics["outcome"] == "faulted" and metrics["safety"]["fault"] == "END_STOP", metrics["reason"]
    assert metrics["emulator"]["counters"]["end_stop_hits"] == 1
