"""The navigation filter the controller sees: a Kalman filter per world axis.

State per axis (north, east, up): position, velocity, accelerometer bias. Prediction at the
controller rate from the accelerometer rotated by the estimated attitude (strapdown, gravity
removed); corrections from GPS position and velocity (5-10 Hz) and from the barometer (up
axis). The filter treats GPS errors as white although the simulated ones are Gauss-Markov,
exactly as an autopilot EKF does, so the estimate follows the slowly-varying GPS bias: the
*logged* tracking error is small while the *true* one is of the GPS bias' size.
Attitude and rates are the (noisy) AHRS outputs, not filtered here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from tarspot.errors import InputError

FloatArray = NDArray[np.float64]

E_QACC, E_QBIAS, E_RGPS_H, E_RGPS_V, E_RVEL_H, E_RVEL_V, E_RBARO, E_USE_GPS_ALT = range(8)
NEP = 8


@dataclass(frozen=True)
class EstimatorConfig:
    """The ``[estimator]`` table: filter noise assumptions (standard deviations)."""

    accel_sigma_m_s2: float = 0.35
    bias_rw_m_s2_sqrt_s: float = 0.005
    gps_pos_sigma_m: float = 1.5
    gps_alt_sigma_m: float = 3.0
    gps_vel_sigma_m_s: float = 0.15
    gps_vz_sigma_m_s: float = 0.25
    baro_sigma_m: float = 0.25
    use_gps_alt: bool = True

    def __post_init__(self) -> None:
        for k in (
            "accel_sigma_m_s2", "bias_rw_m_s2_sqrt_s", "gps_pos_sigma_m", "gps_alt_sigma_m",
            "gps_vel_sigma_m_s", "gps_vz_sigma_m_s", "baro_sigma_m",
        ):  # fmt: skip
            if not getattr(self, k) > 0:
                raise InputError(f"estimator.{k} must be > 0")

    def params(self) -> FloatArray:
        e = np.zeros(NEP)
        e[E_QACC] = self.accel_sigma_m_s2**2
        e[E_QBIAS] = self.bias_rw_m_s2_sqrt_s**2
        e[E_RGPS_H] = self.gps_pos_sigma_m**2
        e[E_RGPS_V] = self.gps_alt_sigma_m**2
        e[E_RVEL_H] = self.gps_vel_sigma_m_s**2
        e[E_RVEL_V] = self.gps_vz_sigma_m_s**2
        e[E_RBARO] = self.baro_sigma_m**2
        e[E_USE_GPS_ALT] = 1.0 if self.use_gps_alt else 0.0
        return e


@numba.njit(cache=True)
def kf_init(kx, kp, pos, vel):  # type: ignore[no-untyped-def]
    """Start converged on the true state with modest uncertainty."""
    for i in range(3):
        kx[i, 0] = pos[i]
        kx[i, 1] = vel[i]
        kx[i, 2] = 0.0
        for a in range(3):
            for b in range(3):
                kp[i, a, b] = 0.0
        kp[i, 0, 0] = 1.0
        kp[i, 1, 1] = 0.04
        kp[i, 2, 2] = 0.01


@numba.njit(cache=True)
def kf_predict(kx, kp, acc, dt, ep):  # type: ignore[no-untyped-def]
    """Propagate each axis with measured world acceleration ``acc`` (3,) over ``dt``."""
    h2 = 0.5 * dt * dt
    qa = ep[E_QACC]
    qb = ep[E_QBIAS] * dt
    f = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for i in range(3):
        a = acc[i] - kx[i, 2]
        kx[i, 0] += kx[i, 1] * dt + h2 * a
        kx[i, 1] += dt * a
        f[0, 0] = 1.0
        f[0, 1] = dt
        f[0, 2] = -h2
        f[1, 0] = 0.0
        f[1, 1] = 1.0
        f[1, 2] = -dt
        f[2, 0] = 0.0
        f[2, 1] = 0.0
        f[2, 2] = 1.0
        for r in range(3):
            for c in range(3):
                acc_ = 0.0
                for k in range(3):
                    acc_ += f[r, k] * kp[i, k, c]
                tmp[r, c] = acc_
        for r in range(3):
            for c in range(3):
                acc_ = 0.0
                for k in range(3):
                    acc_ += tmp[r, k] * f[c, k]
                kp[i, r, c] = acc_
        g0 = h2
        g1 = dt
        kp[i, 0, 0] += qa * g0 * g0
        kp[i, 0, 1] += qa * g0 * g1
        kp[i, 1, 0] += qa * g0 * g1
        kp[i, 1, 1] += qa * g1 * g1
        kp[i, 2, 2] += qb


@numba.njit(cache=True)
def kf_update(kx, kp, axis, row, z, r):  # type: ignore[no-untyped-def]
    """Scalar update of ``axis`` with measurement of state ``row`` (0 pos, 1 vel)."""
    kf_update_delayed(kx, kp, axis, row, z, r, kx[axis, row])


@numba.njit(cache=True)
def kf_update_delayed(kx, kp, axis, row, z, r, hx):  # type: ignore[no-untyped-def]
    """Scalar update with predicted measurement ``hx``: for a delayed measurement, the state
    estimate at the measurement's time (the innovation is applied to the current state)."""
    s = kp[axis, row, row] + r
    innov = z - hx
    k0 = kp[axis, 0, row] / s
    k1 = kp[axis, 1, row] / s
    k2 = kp[axis, 2, row] / s
    kx[axis, 0] += k0 * innov
    kx[axis, 1] += k1 * innov
    kx[axis, 2] += k2 * innov
    p_r0 = kp[axis, row, 0]
    p_r1 = kp[axis, row, 1]
    p_r2 = kp[axis, row, 2]
    kk = (k0, k1, k2)
    for a in range(3):
        kp[axis, a, 0] -= kk[a] * p_r0
        kp[axis, a, 1] -= kk[a] * p_r1
        kp[axis, a, 2] -= kk[a] * p_r2
