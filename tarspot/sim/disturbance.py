"""Disturbances: matched vanishing/non-vanishing perturbations, wind (mean + Dryden + gusts).

Matched perturbations enter the channels the robust laws act on (z'', psi'', theta'', phi'')
and are evaluated inside the plant (they vanish with the channel's tracking error, as
Theorem 1 assumes). Wind enters through drag on the air-relative velocity, so it is
*unmatched* for the x-theta and y-phi chains: Theorem 1 says nothing about it.

Dryden turbulence: MIL-F-8785C / MIL-HDBK-1797 low-altitude model (h in ft, clamped to
10..1000 ft): ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``, ``sigma_w = 0.1 W20``,
``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``, ``W20`` = 15 / 30 / 45 kt for
light / moderate / severe. Shaping filters ``H_u = sigma_u sqrt(2 L_u / (pi V)) / (1 + L_u s / V)``,
``H_v,w = sigma sqrt(L / (pi V)) (1 + sqrt(3) L s / V) / (1 + L s / V)^2`` driven by unit white
noise; frozen-turbulence speed ``V = max(|airspeed|, |mean wind|, v_min)`` (the filters assume
turbulence small relative to ``V``: not true in hover, hence the floor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from tarspot.errors import InputError

FloatArray = NDArray[np.float64]

KT = 0.514444
FT = 0.3048
W20_KT = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}


@dataclass(frozen=True)
class MatchedConfig:
    """Matched vanishing perturbations ``delta_i = rho Delta_i tanh(r_i/eps) sin(w_i t + phi_i)``.

    ``bound_*`` are the Delta_i of Theorem 1 in the channel's units (m/s^2 for z, rad/s^2 for
    the angles); they belong to the scenario, not to a controller, so BS and PD face the same
    perturbation. Defaults: Table 1's bounds (text mapping). Phases are drawn per seed.
    """

    enabled: bool = False
    rho: float = 0.8
    bound_z: float = 3.2
    bound_psi: float = 2.5
    bound_theta: float = 5.0
    bound_phi: float = 2.0
    omega_z: float = math.pi
    omega_psi: float = 0.7 * math.pi
    omega_theta: float = 1.3 * math.pi
    omega_phi: float = 1.1 * math.pi
    eps: float = 0.05

    def __post_init__(self) -> None:
        if not 0 <= self.rho <= 10:
            raise InputError("disturbance.matched.rho must be within 0..10")
        if not self.eps > 0:
            raise InputError("disturbance.matched.eps must be > 0")


@dataclass(frozen=True)
class BiasConfig:
    """Matched non-vanishing constant perturbations (same units as the matched channels)."""

    z: float = 0.0
    psi: float = 0.0
    theta: float = 0.0
    phi: float = 0.0


@dataclass(frozen=True)
class WindConfig:
    """Mean wind (blowing *towards* north/east, m/s), Dryden turbulence, 1-cos gusts.

    Gusts: ``gust_rate_per_min`` random gusts (Poisson) of peak ``gust_amplitude_m_s`` in a
    random horizontal direction, shape ``A/2 (1 - cos(2 pi t / gust_duration_s))``.
    """

    enabled: bool = False
    mean_north_m_s: float = 0.0
    mean_east_m_s: float = 0.0
    turbulence: str = "none"
    v_min_m_s: float = 2.0
    gust_rate_per_min: float = 0.0
    gust_amplitude_m_s: float = 2.0
    gust_duration_s: float = 3.0

    def __post_init__(self) -> None:
        if self.turbulence not in W20_KT:
            raise InputError(
                f"disturbance.wind.turbulence: unknown value {self.turbulence!r} "
                f"(expected one of: {', '.join(W20_KT)})"
            )
        if not self.v_min_m_s > 0 or not self.gust_duration_s > 0:
            raise InputError("disturbance.wind.v_min_m_s and gust_duration_s must be > 0")
        if self.gust_rate_per_min < 0:
            raise InputError("disturbance.wind.gust_rate_per_min must be >= 0")


@dataclass(frozen=True)
class UncertaintyConfig:
    """Relative errors of the true plant against the controller's nominal model."""

    mass_frac: float = 0.0
    inertia_frac: float = 0.0

    def __post_init__(self) -> None:
        if not -0.5 < self.mass_frac < 1.0 or not -0.5 < self.inertia_frac < 1.0:
            raise InputError("disturbance.uncertainty fractions must be within -0.5..1")


def dryden_params(altitude_m: float, turbulence: str) -> tuple[float, float, float, float]:
    """(sigma_uv, sigma_w [m/s], L_uv, L_w [m]) of the low-altitude Dryden model."""
    h = min(max(altitude_m / FT, 10.0), 1000.0)
    w20 = W20_KT[turbulence] * KT
    sigma_w = 0.1 * w20
    base = 0.177 + 0.000823 * h
    sigma_u = sigma_w / base**0.4
    l_w = h * FT
    l_u = h / base**1.2 * FT
    return sigma_u, sigma_w, l_u, l_w


@numba.njit(cache=True)
def _dryden_kernel(speed, dt, sig_u, sig_w, l_u, l_w, noise, out):  # type: ignore[no-untyped-def]
    """Time-varying-V Dryden filters; ``noise`` (N, 3) unit normals; ``out`` (N, 3) u, v, w."""
    n = speed.shape[0]
    u = 0.0
    v1 = 0.0
    v2 = 0.0
    w1 = 0.0
    w2 = 0.0
    s3 = math.sqrt(3.0)
    for k in range(n):
        vv = speed[k]
        # longitudinal: first order, exact discretisation keeps variance sigma_u^2
        tau = l_u / vv
        a = math.exp(-dt / tau)
        u = a * u + sig_u * math.sqrt(1.0 - a * a) * noise[k, 0]
        # lateral / vertical: (1 + sqrt3 tau s)/(1 + tau s)^2 = sqrt3 y1 + (1 - sqrt3) y2
        tau = l_u / vv
        a = math.exp(-dt / tau)
        y1 = a * v1 + sig_u * math.sqrt(1.0 - a * a) * noise[k, 1]
        v2 = a * v2 + (1.0 - a) * v1
        v1 = y1
        tau = l_w / vv
        a = math.exp(-dt / tau)
        z1 = a * w1 + sig_w * math.sqrt(1.0 - a * a) * noise[k, 2]
        w2 = a * w2 + (1.0 - a) * w1
        w1 = z1
        out[k, 0] = u
        out[k, 1] = (s3 * v1 + (1.0 - s3) * v2) / math.sqrt(2.0)
        out[k, 2] = (s3 * w1 + (1.0 - s3) * w2) / math.sqrt(2.0)


def dryden(
    speed_m_s: FloatArray, dt: float, altitude_m: float, turbulence: str, rng: np.random.Generator
) -> FloatArray:
    """(N, 3) Dryden turbulence in turbulence axes (u along the mean wind, v lateral, w up).

    The second-order lateral/vertical filters are realised as ``sqrt3 y1 + (1 - sqrt3) y2`` of
    two cascaded first-order lags with unit-variance input, scaled so that the output variance
    equals sigma^2 (the shaping filter's integral: ``int |H|^2 = 2 pi / tau`` for the
    numerator ``1 + sqrt3 tau s``, i.e. twice the first-order variance).
    """
    n = len(speed_m_s)
    out = np.zeros((n, 3))
    if turbulence == "none" or n == 0:
        return out
    su, sw, lu, lw = dryden_params(altitude_m, turbulence)
    noise = rng.standard_normal((n, 3))
    _dryden_kernel(np.ascontiguousarray(speed_m_s, float), dt, su, sw, lu, lw, noise, out)
    return out


def wind_field(
    cfg: WindConfig,
    ref_vel: FloatArray,
    ref_alt_m: FloatArray,
    dt: float,
    rng: np.random.Generator,
) -> FloatArray:
    """(N, 3) wind velocity in the paper frame (north, east, up), m/s, at controller rate."""
    n = len(ref_vel)
    w = np.zeros((n, 3))
    if not cfg.enabled:
        return w
    mean = np.array([cfg.mean_north_m_s, cfg.mean_east_m_s])
    w[:, 0] = mean[0]
    w[:, 1] = mean[1]
    rng_t, rng_g = rng.spawn(2)
    if cfg.turbulence != "none":
        air = ref_vel[:, :2] - mean
        speed = np.maximum(np.maximum(np.hypot(air[:, 0], air[:, 1]), np.hypot(*mean)), cfg.v_min_m_s)
        alt = float(np.median(ref_alt_m[ref_alt_m > 0.5])) if (ref_alt_m > 0.5).any() else 2.0
        turb = dryden(speed, dt, alt, cfg.turbulence, rng_t)
        mnorm = float(np.hypot(*mean))
        ux, uy = (mean / mnorm) if mnorm > 1e-6 else (1.0, 0.0)
        w[:, 0] += turb[:, 0] * ux - turb[:, 1] * uy
        w[:, 1] += turb[:, 0] * uy + turb[:, 1] * ux
        w[:, 2] += turb[:, 2]
    if cfg.gust_rate_per_min > 0:
        t_end = n * dt
        n_g = rng_g.poisson(cfg.gust_rate_per_min * t_end / 60.0)
        t0 = rng_g.uniform(0, t_end, n_g)
        ang = rng_g.uniform(0, 2 * np.pi, n_g)
        t = np.arange(n) * dt
        for ti, ai in zip(t0, ang):
            tau = t - ti
            on = (tau >= 0) & (tau <= cfg.gust_duration_s)
            g = cfg.gust_amplitude_m_s / 2.0 * (1.0 - np.cos(2 * np.pi * tau[on] / cfg.gust_duration_s))
            w[on, 0] += g * math.cos(ai)
            w[on, 1] += g * math.sin(ai)
    return w


def matched_vector(
    m: MatchedConfig, b: BiasConfig, rng: np.random.Generator
) -> FloatArray:
    """The plant's 20-element disturbance vector: amp, omega, phase, eps, bias per channel."""
    d = np.zeros(20)
    if m.enabled:
        d[0:4] = m.rho * np.array([m.bound_z, m.bound_psi, m.bound_theta, m.bound_phi])
    d[4:8] = [m.omega_z, m.omega_psi, m.omega_theta, m.omega_phi]
    d[8:12] = rng.uniform(0, 2 * np.pi, 4)
    d[12:16] = m.eps
    d[16:20] = [b.z, b.psi, b.theta, b.phi]
    return d
