"""Linearised stability of the backstepping x-theta / y-phi chains (the notes' section 5).

Each translational chain ``[pos, vel, angle, rate]`` is linearised at hover (``p = g``): plant
``pos'' = -g angle`` (x) or ``+g angle`` (y), ``angle'' = u``, with ``u = K x`` obtained by
central differences of the compiled law itself. :func:`spectral_radius` discretises with a
zero-order hold at period ``T`` (optionally a first-order actuator lag on the angular
acceleration and a one-sample computation delay); ``> 1`` means the sampled loop is unstable.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from tarspot.errors import InputError
from tarspot.sim.control.backstepping import (
    BacksteppingGains,
    x_consistent,
    x_printed,
    y_consistent,
    y_printed,
)
from tarspot.sim.model import G

FloatArray = NDArray[np.float64]


def chain_gain(gains: BacksteppingGains, *, variant: str, axis: str, h: float = 1e-6) -> FloatArray:
    """Linear feedback ``K`` (4,) of the chain's angular-acceleration command at hover."""
    g = G
    if axis == "x":
        if variant == "printed":
            def f(a, b, c, d):  # type: ignore[no-untyped-def]
                return x_printed(a, b, c, d, g, 1.0, gains.k5, gains.k6, gains.k7, gains.alpha5,
                                 gains.beta1, gains.beta2, 0.0, 0, 0.05)[0]  # fmt: skip
        else:
            def f(a, b, c, d):  # type: ignore[no-untyped-def]
                return x_consistent(a, b, c, d, g, gains.k5, gains.k6, gains.k7, gains.alpha5,
                                    gains.beta1, gains.beta2, 0.0, 0, 0.05)[0]  # fmt: skip
    elif axis == "y":
        if variant == "printed":
            def f(a, b, c, d):  # type: ignore[no-untyped-def]
                return y_printed(a, b, c, d, g, gains.k1, gains.k2, gains.k3, gains.alpha1,
                                 gains.beta3, gains.beta4, 0.0, 0, 0.05)[0]  # fmt: skip
        else:
            def f(a, b, c, d):  # type: ignore[no-untyped-def]
                return y_consistent(a, b, c, d, g, gains.k1, gains.k2, gains.k3, gains.alpha1,
                                    gains.beta3, gains.beta4, 0.0, 0, 0.05)[0]  # fmt: skip
    else:
        raise InputError(f"axis must be 'x' or 'y', not {axis!r}")
    k = np.zeros(4)
    for i in range(4):
        e = np.zeros(4)
        e[i] = h
        k[i] = (f(*e) - f(*(-e))) / (2 * h)
    return k


def _plant(axis: str, motor_tau_s: float) -> tuple[FloatArray, FloatArray]:
    s = -G if axis == "x" else G
    if motor_tau_s > 0:
        a = np.zeros((5, 5))
        a[0, 1] = 1.0
        a[1, 2] = s
        a[2, 3] = 1.0
        a[3, 4] = 1.0
        a[4, 4] = -1.0 / motor_tau_s
        b = np.zeros((5, 1))
        b[4, 0] = 1.0 / motor_tau_s
        return a, b
    a = np.array([[0, 1, 0, 0], [0, 0, s, 0], [0, 0, 0, 1], [0, 0, 0, 0.0]])
    return a, np.array([[0.0], [0.0], [0.0], [1.0]])


def continuous_poles(gains: BacksteppingGains, *, variant: str, axis: str) -> np.ndarray:
    """Closed-loop poles of the continuous-time linearised chain (no lag, no delay)."""
    a, b = _plant(axis, 0.0)
    k = chain_gain(gains, variant=variant, axis=axis)
    return np.linalg.eigvals(a + b @ k[None, :])


def spectral_radius(
    gains: BacksteppingGains,
    *,
    variant: str,
    axis: str,
    period_s: float = 0.01,
    motor_tau_s: float = 0.0,
    delay_steps: int = 0,
) -> float:
    """Spectral radius of the sampled (ZOH) closed loop; ``> 1`` = unstable."""
    a, b = _plant(axis, motor_tau_s)
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a
    m[:n, n:] = b
    e = expm(m * period_s)
    phi, gam = e[:n, :n], e[:n, n:]
    k = np.zeros((1, n))
    k[0, :4] = chain_gain(gains, variant=variant, axis=axis)
    if delay_steps == 0:
        cl = phi + gam @ k
    else:
        cl = np.zeros((n + 1, n + 1))
        cl[:n, :n] = phi
        cl[:n, n:] = gam
        cl[n:, :n] = k
    return float(np.max(np.abs(np.linalg.eigvals(cl))))
