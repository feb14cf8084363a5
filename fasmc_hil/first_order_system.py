"""The first-order benchmark system of the paper's §2.1 / §3.1 (spec §2.1): ẋ = f(t, x) + b(t, x) u.

Pure numba kernels. The simulator integrates this system, and the model-based comparison law u2 uses the exact
drift F = f − ẋ_d (spec A20), so both take it from here.
"""

from __future__ import annotations

import math

from numba import njit

B_READING_LITERAL = 0  # b = g (as printed; violates b ≥ B)
B_READING_NOMINAL_PLUS_G = 1  # b = B + g (so Δb = g > 0)
B_READING_CODES = {"literal": B_READING_LITERAL, "B+g": B_READING_NOMINAL_PLUS_G}


@njit(cache=True)
def reference(t_s: float) -> tuple[float, float]:
    """(x_d, ẋ_d) with x_d(t) = 0.5 sin 4t."""
    return 0.5 * math.sin(4.0 * t_s), 2.0 * math.cos(4.0 * t_s)


@njit(cache=True)
def drift(t_s: float, x: float) -> float:
    """f(t, x) = 0.2 x − sin t + eˣ."""
    return 0.2 * x - math.sin(t_s) + math.exp(x)


@njit(cache=True)
def input_gain(x: float, b_nominal: float, b_reading: int) -> float:
    """b(x): g(x) = 1.3|x|cos²x + 0.1 (literal reading) or B + g(x)."""
    g = 1.3 * abs(x) * math.cos(x) ** 2 + 0.1
    if b_reading == B_READING_NOMINAL_PLUS_G:
        return b_nominal + g
    return g


@njit(cache=True)
def tracking_drift(t_s: float, x: float) -> float:
    """F(t, x) = f(t, x) − ẋ_d(t): the drift of the sliding variable s = x − x_d."""
    return drift(t_s, x) - reference(t_s)[1]
