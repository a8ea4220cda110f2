"""The paper's robust backstepping laws (13), (16), (26), (34): ``printed`` and ``consistent``.

``printed``: the laws as printed with the typo fixes of the notes (E1-E9, E11-E13): step 2 is
(25)/(33), step 3 with the corrected partials. ``consistent``: the Lyapunov-consistent laws
(virtual input ``tan(angle)``, weights carried through, outer gain frozen within the subsystem)
whose ``V4' = -alpha x^2 - beta k w^2 - beta' k' z2^2 - k'' z3^2 + z3 (delta - Delta sgn z3)``.

Both track in error coordinates: ``x5 = x - x_ref``, ``x6 = x' - x'_ref`` (velocity
feed-forward), rotated into the heading frame when ``psi != 0``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numba
import numpy as np

from tarspot.errors import InputError
from tarspot.sim.control.base import (
    A_P,
    A_UZ,
    A_Z3X,
    A_Z3Y,
    C_A1,
    C_A5,
    C_A6,
    C_A7,
    C_AMAX,
    C_B1,
    C_B2,
    C_B3,
    C_B4,
    C_D3,
    C_D4,
    C_DPSI,
    C_DZ,
    C_EPS,
    C_FF,
    C_G,
    C_IX,
    C_IY,
    C_IZ,
    C_K1,
    C_K2,
    C_K3,
    C_K5,
    C_K6,
    C_K7,
    C_KIND,
    C_KPSI,
    C_KZ,
    C_M,
    C_PMIN,
    C_PSRC,
    C_PTAU,
    C_SIGN,
    S_PF,
)
from tarspot.sim.model import sgn_fn

GAIN_PRESETS = ("table1", "table1-beta3fix", "retuned")


@dataclass(frozen=True)
class BacksteppingGains:
    """Gains of the four subsystems (names as in the paper's Table 1).

    ``delta_z`` / ``delta_psi`` are the altitude / yaw disturbance bounds (the text's
    Delta1 / Delta2; Table 1 prints them in swapped columns, erratum E10).
    """

    name: str = "custom"
    k_psi: float = 24.2
    alpha7: float = 5.7
    delta_psi: float = 2.5
    k_z: float = 7.39
    alpha6: float = 12.3
    delta_z: float = 3.2
    k5: float = 1.0
    k6: float = 1.0
    k7: float = 7.3
    delta3: float = 5.0
    alpha5: float = 12.0
    beta1: float = 0.1
    beta2: float = 0.25
    k1: float = 1.0
    k2: float = 1.0
    k3: float = 7.3
    delta4: float = 2.0
    alpha1: float = 12.0
    beta3: float = 0.1
    beta4: float = 0.25

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "name":
                continue
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"gains: {f.name} must be a finite number")
            if f.name.startswith("delta"):
                if v < 0:
                    raise InputError(f"gains: {f.name} must be >= 0")
            elif v <= 0:
                raise InputError(f"gains: {f.name} must be > 0")

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "gains") -> BacksteppingGains:
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known:
                raise InputError(f"{source}: unknown key {k!r} (known: {', '.join(sorted(known))})")
        kwargs: dict[str, Any] = {k: (v if k == "name" else float(v)) for k, v in d.items()}
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as e:
            raise InputError(f"{source}: {e}") from None

    @classmethod
    def load(cls, spec: str | Path) -> BacksteppingGains:
        """A preset name (``table1``, ``table1-beta3fix``, ``retuned``) or a TOML file."""
        s = str(spec)
        if s in GAIN_PRESETS:
            text = resources.files("tarspot.sim").joinpath(f"presets/gains-{s}.toml").read_text()
            return cls.from_dict(tomllib.loads(text), source=f"gains preset {s}")
        p = Path(s)
        if not p.is_file():
            raise InputError(
                f"unknown gains {s!r}: not a preset ({', '.join(GAIN_PRESETS)}) nor a TOML file"
            )
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"{p}: malformed TOML: {e}") from None
        data.setdefault("name", p.stem)
        return cls.from_dict(data, source=str(p))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---------------------------------------------------------------------- compiled laws
@numba.njit(cache=True)
def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


@numba.njit(cache=True)
def x_printed(x5, x6, x7, x8, p, cph, k5, k6, k7, a5, b1, b2, d3, smode, eps):  # type: ignore[no-untyped-def]
    """Printed x-theta law (25)/(26) with E13 fixed. Returns (u3x, z3)."""
    d1 = 1.0 + a5 * k5
    d2 = a5 + k5
    kk = cph * (d1 * x5 + d2 * x6) / p
    c7 = math.cos(x7)
    s7 = math.sin(x7)
    t7 = s7 / c7
    a = k6 * d1 * cph / p + b1 * a5 * p / (c7 * c7 * cph)
    b = (d1 + k6 * d2) * cph / p + b1 * p / (c7 * c7 * cph)
    mu2 = a * x5 + b * x6 - (d2 + k6) * t7
    dmu7 = (
        2.0 * b1 * a5 * p * s7 / (c7**3 * cph) * x5
        + 2.0 * b1 * p * s7 / (c7**3 * cph) * x6
        - (d2 + k6) / (c7 * c7)
    )
    dv7 = b2 * s7 * c7 * (1.0 - kk * kk) - b2 * kk * (2.0 * c7 * c7 - 1.0)
    z3 = x8 - mu2
    u = a * x6 - b * p * t7 / cph + dmu7 * x8 - dv7 - k7 * z3 - d3 * sgn_fn(z3, smode, eps)
    return u, z3


@numba.njit(cache=True)
def y_printed(x9, x10, x11, x12, p, k1, k2, k3, a1, b3, b4, d4, smode, eps):  # type: ignore[no-untyped-def]
    """Printed y-phi law (33)/(34) with E11, E12 fixed. Returns (u_y3, z3)."""
    bb1 = k1 * a1 + 1.0
    bb2 = k1 + a1
    kk = (bb1 * x9 + bb2 * x10) / p
    c = math.cos(x11)
    s = math.sin(x11)
    t = s / c
    a = -(k2 * bb1 / p + b3 * a1 * p / (c * c))
    b = -((bb1 + k2 * bb2) / p + b3 * p / (c * c))
    mu2 = a * x9 + b * x10 - (bb2 + k2) * t
    dmu11 = -((k2 + bb2) / (c * c) + 2.0 * b3 * p * (a1 * x9 + x10) * s / c**3)
    dv11 = b4 * kk * (2.0 * c * c - 1.0) + b4 * (1.0 - kk * kk) * s * c
    z3 = x12 - mu2
    u = a * x10 + b * p * t + dmu11 * x12 - dv11 - k3 * z3 - d4 * sgn_fn(z3, smode, eps)
    return u, z3


@numba.njit(cache=True)
def x_consistent(x5, x6, x7, x8, ax, k5, k6, k7, a5, b1, b2, d3, smode, eps):  # type: ignore[no-untyped-def]
    """Lyapunov-consistent x-theta law (notes 3.3), ``ax = p / cos(phi)``. Returns (u3x, z3)."""
    d1 = 1.0 / b1 + a5 * k5
    d2 = a5 + k5
    c7 = math.cos(x7)
    s7 = math.sin(x7)
    t7 = s7 / c7
    mu1 = (d1 * x5 + d2 * x6) / ax
    z2 = t7 - mu1
    a0 = k6 * d1 / ax + ax * b1 * a5 / b2
    b0 = (d1 + k6 * d2) / ax + ax * b1 / b2
    c0 = d2 + k6
    ss = a0 * x5 + b0 * x6 - c0 * t7
    mu2 = c7 * c7 * ss
    z3 = x8 - mu2
    dmu7 = -2.0 * s7 * c7 * ss - c0
    u = (
        c7 * c7 * a0 * x6
        + c7 * c7 * b0 * (-ax * t7)
        + dmu7 * x8
        - b2 * z2 / (c7 * c7)
        - k7 * z3
        - d3 * sgn_fn(z3, smode, eps)
    )
    return u, z3


@numba.njit(cache=True)
def y_consistent(x9, x10, x11, x12, ay, k1, k2, k3, a1, b3, b4, d4, smode, eps):  # type: ignore[no-untyped-def]
    """Lyapunov-consistent y-phi law (mirror of x), ``ay = p``. Returns (u_y3, z3)."""
    bb1 = 1.0 / b3 + a1 * k1
    bb2 = a1 + k1
    c = math.cos(x11)
    s = math.sin(x11)
    t = s / c
    mu1 = -(bb1 * x9 + bb2 * x10) / ay
    z2 = t - mu1
    a0 = k2 * bb1 / ay + ay * b3 * a1 / b4
    b0 = (bb1 + k2 * bb2) / ay + ay * b3 / b4
    c0 = bb2 + k2
    ss = a0 * x9 + b0 * x10 + c0 * t
    mu2 = -c * c * ss
    z3 = x12 - mu2
    dmu11 = 2.0 * s * c * ss - c0
    u = (
        -c * c * a0 * x10
        - c * c * b0 * (ay * t)
        + dmu11 * x12
        - b4 * z2 / (c * c)
        - k3 * z3
        - d4 * sgn_fn(z3, smode, eps)
    )
    return u, z3


@numba.njit(cache=True)
def bs_law(cp, cs, est, ref, period, out, aux):  # type: ignore[no-untyped-def]
    """Full backstepping controller: altitude (13), yaw (16), x-theta (26), y-phi (34)."""
    m = cp[C_M]
    g = cp[C_G]
    ix = cp[C_IX]
    iy = cp[C_IY]
    iz = cp[C_IZ]
    ff = int(cp[C_FF])
    smode = int(cp[C_SIGN])
    eps = cp[C_EPS]
    amax = cp[C_AMAX]
    vf = 1.0 if ff >= 1 else 0.0
    af = 1.0 if ff >= 2 else 0.0
    # altitude
    x1 = est[2] - ref[2]
    x2 = est[5] - vf * ref[5]
    kz = cp[C_KZ]
    a6 = cp[C_A6]
    uz = -(1.0 + kz * a6) * x1 - (a6 + kz) * x2 - cp[C_DZ] * sgn_fn(x2 + a6 * x1, smode, eps)
    uz += af * ref[8]
    phi = _clamp(est[6], amax)
    th = _clamp(est[7], amax)
    cph = math.cos(phi)
    cth = math.cos(th)
    us = m * (g + uz) / (cth * cph)
    if us < 0.0:
        us = 0.0
    # yaw
    x3 = est[8] - ref[9]
    x3 = (x3 + math.pi) % (2.0 * math.pi) - math.pi
    x4 = est[11] - vf * ref[10]
    kpsi = cp[C_KPSI]
    a7 = cp[C_A7]
    upsi = (
        -(1.0 + kpsi * a7) * x3 - (a7 + kpsi) * x4 - cp[C_DPSI] * sgn_fn(x4 + a7 * x3, smode, eps)
    )
    tpsi = iz * (upsi - (ix - iy) / iz * est[9] * est[10])
    # p used by the x/y laws (E19: the commanded p chatters with sgn; nominal by default)
    pc = g + uz
    if pc < cp[C_PMIN]:
        pc = cp[C_PMIN]
    psrc = int(cp[C_PSRC])
    if psrc == 0:
        p = g
    elif psrc == 1:
        p = pc
    else:
        cs[S_PF] += period / cp[C_PTAU] * (pc - cs[S_PF])
        p = cs[S_PF]
        if p < cp[C_PMIN]:
            p = cp[C_PMIN]
    # heading-frame tracking errors
    cps = math.cos(est[8])
    sps = math.sin(est[8])
    ex = est[0] - ref[0]
    ey = est[1] - ref[1]
    evx = est[3] - vf * ref[3]
    evy = est[4] - vf * ref[4]
    x5 = cps * ex + sps * ey
    x9 = -sps * ex + cps * ey
    x6 = cps * evx + sps * evy
    x10 = -sps * evx + cps * evy
    x7 = th
    x11 = phi
    if ff >= 2:
        axr = cps * ref[6] + sps * ref[7]
        ayr = -sps * ref[6] + cps * ref[7]
        x7 = _clamp(math.atan(math.tan(x7) + axr * cph / p), amax)
        x11 = _clamp(math.atan(math.tan(x11) - ayr / p), amax)
    x8 = est[10]
    x12 = est[9]
    if int(cp[C_KIND]) == 0:
        u3x, z3x = x_printed(
            x5, x6, x7, x8, p, cph, cp[C_K5], cp[C_K6], cp[C_K7], cp[C_A5], cp[C_B1], cp[C_B2],
            cp[C_D3], smode, eps,
        )  # fmt: skip
        uy3, z3y = y_printed(
            x9, x10, x11, x12, p, cp[C_K1], cp[C_K2], cp[C_K3], cp[C_A1], cp[C_B3], cp[C_B4],
            cp[C_D4], smode, eps,
        )  # fmt: skip
    else:
        u3x, z3x = x_consistent(
            x5, x6, x7, x8, p / cph, cp[C_K5], cp[C_K6], cp[C_K7], cp[C_A5], cp[C_B1],
            cp[C_B2], cp[C_D3], smode, eps,
        )  # fmt: skip
        uy3, z3y = y_consistent(
            x9, x10, x11, x12, p, cp[C_K1], cp[C_K2], cp[C_K3], cp[C_A1], cp[C_B3], cp[C_B4],
            cp[C_D4], smode, eps,
        )  # fmt: skip
    ttheta = iy * (u3x - (iz - ix) / iy * est[9] * est[11])
    tphi = ix * (uy3 - (iy - iz) / ix * est[10] * est[11])
    out[0] = us
    out[1] = tphi
    out[2] = ttheta
    out[3] = tpsi
    aux[A_UZ] = uz
    aux[A_P] = p
    aux[A_Z3X] = z3x
    aux[A_Z3Y] = z3y


def fill_params(cp: np.ndarray, gains: BacksteppingGains, *, delta_mapping: str) -> None:
    """Write the gains into the controller parameter vector."""
    dz, dpsi = gains.delta_z, gains.delta_psi
    if delta_mapping == "table":  # Table 1's column placement (E10): swapped bounds
        dz, dpsi = dpsi, dz
    cp[C_KPSI] = gains.k_psi
    cp[C_A7] = gains.alpha7
    cp[C_DPSI] = dpsi
    cp[C_KZ] = gains.k_z
    cp[C_A6] = gains.alpha6
    cp[C_DZ] = dz
    cp[C_K5] = gains.k5
    cp[C_K6] = gains.k6
    cp[C_K7] = gains.k7
    cp[C_D3] = gains.delta3
    cp[C_A5] = gains.alpha5
    cp[C_B1] = gains.beta1
    cp[C_B2] = gains.beta2
    cp[C_K1] = gains.k1
    cp[C_K2] = gains.k2
    cp[C_K3] = gains.k3
    cp[C_D4] = gains.delta4
    cp[C_A1] = gains.alpha1
    cp[C_B3] = gains.beta3
    cp[C_B4] = gains.beta4


__all__ = [
    "GAIN_PRESETS",
    "BacksteppingGains",
    "bs_law",
    "fill_params",
    "x_consistent",
    "x_printed",
    "y_consistent",
    "y_printed",
    "C_AMAX",
    "C_PMIN",
    "C_PSRC",
    "C_PTAU",
    "C_SIGN",
    "C_EPS",
    "C_FF",
    "C_KIND",
]
