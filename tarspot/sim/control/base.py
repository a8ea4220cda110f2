"""The ``Controller`` protocol and the numeric layout shared by the compiled controllers.

A controller maps the *estimated* state and the reference to the four paper inputs
``(u_s [N], tau_phi, tau_theta, tau_psi [N m])`` once per controller period.

State vector ``est`` (12, paper frame: x north, y east, z up):
``x, y, z, vx, vy, vz, phi, theta, psi, dphi, dtheta, dpsi``.
Reference vector ``ref`` (11): ``x, y, z, vx, vy, vz, ax, ay, az, psi, dpsi``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# --- controller parameter vector ``cp``
C_KIND = 0  # 0 backstepping printed, 1 backstepping consistent, 2 PD
C_SIGN = 1  # 0 sgn, 1 sat, 2 tanh
C_EPS = 2
C_PSRC = 3  # 0 nominal, 1 commanded, 2 lowpass
C_PTAU = 4
C_PMIN = 5
C_AMAX = 6  # angle clamp used inside the laws, rad
C_FF = 7  # 0 none, 1 velocity, 2 acceleration
C_M = 8
C_IX = 9
C_IY = 10
C_IZ = 11
C_G = 12
# backstepping gains
C_KPSI, C_A7, C_DPSI, C_KZ, C_A6, C_DZ = 13, 14, 15, 16, 17, 18
C_K5, C_K6, C_K7, C_D3, C_A5, C_B1, C_B2 = 19, 20, 21, 22, 23, 24, 25
C_K1, C_K2, C_K3, C_D4, C_A1, C_B3, C_B4 = 26, 27, 28, 29, 30, 31, 32
# PD gains
C_KPXY, C_KDXY, C_KIXY, C_KPZ, C_KDZ, C_KIZ = 33, 34, 35, 36, 37, 38
C_KPATT, C_KDATT, C_KPYAW, C_KDYAW, C_TILT, C_IMAX = 39, 40, 41, 42, 43, 44
NCP = 48

# --- controller state vector ``cs``: low-passed p, integrators (x, y, z)
S_PF, S_IX, S_IY, S_IZ = 0, 1, 2, 3
NCS = 8

# --- auxiliary outputs ``aux``: u_z, p used by x/y laws, z3 (x chain), z3 (y chain)
A_UZ, A_P, A_Z3X, A_Z3Y = 0, 1, 2, 3
NAUX = 4

KIND_NAMES = {0: "backstepping-printed", 1: "backstepping-consistent", 2: "pd"}


@runtime_checkable
class Controller(Protocol):
    """A flight controller for :func:`tarspot.sim.run.simulate`.

    Implementations must be deterministic given their inputs (seeds are the scenario's).
    The built-in controllers also implement ``kernel_params() -> (cp, cs)`` so the compiled
    loop runs them; any other controller is stepped from Python (slower, same results).
    """

    name: str

    def reset(self) -> None:
        """Forget internal state (filters, integrators) before a new flight."""

    def compute(self, t_s: float, est: FloatArray, ref: FloatArray, period_s: float) -> FloatArray:
        """Return ``[u_s, tau_phi, tau_theta, tau_psi]`` for estimated state ``est`` (12,)
        and reference ``ref`` (11,), both in the paper frame (x north, y east, z up)."""
        ...

    def describe(self) -> dict[str, object]:
        """Plain-data description (name, variant, gains...) for run summaries."""
        ...
