"""The PD baseline: cascaded, linearised about hover, tuned from overshoot and settling time.

Each outer loop (x, y, z, yaw) is a second-order loop with damping ``zeta`` from the overshoot
``Mp`` (``zeta = -ln Mp / sqrt(pi^2 + ln^2 Mp)``) and natural frequency
``omega_n = 4 / (zeta * t_s)`` (2 % settling), so ``kp = omega_n^2``, ``kd = 2 zeta omega_n``.
The attitude loops use the same overshoot with ``t_s / attitude_speedup``. Optional integral
term ``ki`` (per s^2... applied to the position error) with clamping anti-windup.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from tarspot.errors import InputError
from tarspot.sim.control.base import (
    C_AMAX,
    C_FF,
    C_G,
    C_IMAX,
    C_IX,
    C_IY,
    C_IZ,
    C_KDATT,
    C_KDXY,
    C_KDYAW,
    C_KDZ,
    C_KIXY,
    C_KIZ,
    C_KPATT,
    C_KPXY,
    C_KPYAW,
    C_KPZ,
    C_M,
    C_TILT,
    S_IX,
    S_IY,
    S_IZ,
)


def second_order_gains(overshoot: float, settling_s: float) -> tuple[float, float]:
    """(kp, kd) of ``e'' + kd e' + kp e = 0`` for overshoot ``Mp`` (0..1) and 2 % settling."""
    if not 0.0 < overshoot < 1.0:
        raise InputError("pd overshoot must be in (0, 1)")
    if not settling_s > 0:
        raise InputError("pd settling_s must be > 0")
    ln = math.log(overshoot)
    zeta = -ln / math.sqrt(math.pi**2 + ln**2)
    wn = 4.0 / (zeta * settling_s)
    return wn * wn, 2.0 * zeta * wn


@dataclass(frozen=True)
class PDGains:
    """Resolved PD gains (per unit mass / inertia: they produce accelerations)."""

    kp_xy: float
    kd_xy: float
    ki_xy: float
    kp_z: float
    kd_z: float
    ki_z: float
    kp_att: float
    kd_att: float
    kp_yaw: float
    kd_yaw: float
    tilt_max_rad: float
    i_max: float

    @classmethod
    def from_specs(
        cls,
        *,
        overshoot: float = 0.10,
        settling_s: float = 4.0,
        attitude_speedup: float = 8.0,
        ki: float = 0.0,
        tilt_max_deg: float = 30.0,
        i_max: float = 2.0,
    ) -> PDGains:
        if attitude_speedup < 1:
            raise InputError("pd attitude_speedup must be >= 1")
        if ki < 0:
            raise InputError("pd ki must be >= 0")
        kp, kd = second_order_gains(overshoot, settling_s)
        kpa, kda = second_order_gains(overshoot, settling_s / attitude_speedup)
        return cls(
            kp_xy=kp,
            kd_xy=kd,
            ki_xy=ki,
            kp_z=kp,
            kd_z=kd,
            ki_z=ki,
            kp_att=kpa,
            kd_att=kda,
            kp_yaw=kp,
            kd_yaw=kd,
            tilt_max_rad=math.radians(tilt_max_deg),
            i_max=i_max,
        )


def fill_params(cp: np.ndarray, g: PDGains) -> None:
    cp[C_KPXY] = g.kp_xy
    cp[C_KDXY] = g.kd_xy
    cp[C_KIXY] = g.ki_xy
    cp[C_KPZ] = g.kp_z
    cp[C_KDZ] = g.kd_z
    cp[C_KIZ] = g.ki_z
    cp[C_KPATT] = g.kp_att
    cp[C_KDATT] = g.kd_att
    cp[C_KPYAW] = g.kp_yaw
    cp[C_KDYAW] = g.kd_yaw
    cp[C_TILT] = g.tilt_max_rad
    cp[C_IMAX] = g.i_max


@numba.njit(cache=True)
def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


@numba.njit(cache=True)
def pd_law(cp, cs, est, ref, period, out, aux):  # type: ignore[no-untyped-def]
    """Cascaded PD: position -> desired tilt -> attitude torques; altitude -> thrust."""
    m = cp[C_M]
    g = cp[C_G]
    ff = int(cp[C_FF])
    vf = 1.0 if ff >= 1 else 0.0
    af = 1.0 if ff >= 2 else 0.0
    imax = cp[C_IMAX]
    cps = math.cos(est[8])
    sps = math.sin(est[8])
    ex = ref[0] - est[0]
    ey = ref[1] - est[1]
    evx = vf * ref[3] - est[3]
    evy = vf * ref[4] - est[4]
    exh = cps * ex + sps * ey
    eyh = -sps * ex + cps * ey
    evxh = cps * evx + sps * evy
    evyh = -sps * evx + cps * evy
    axr = af * (cps * ref[6] + sps * ref[7])
    ayr = af * (-sps * ref[6] + cps * ref[7])
    ki = cp[C_KIXY]
    if ki > 0.0:
        cs[S_IX] = _clip(cs[S_IX] + exh * period, imax)
        cs[S_IY] = _clip(cs[S_IY] + eyh * period, imax)
    ax = cp[C_KPXY] * exh + cp[C_KDXY] * evxh + ki * cs[S_IX] + axr
    ay = cp[C_KPXY] * eyh + cp[C_KDXY] * evyh + ki * cs[S_IY] + ayr
    tilt = cp[C_TILT]
    th_d = _clip(math.atan(-ax / g), tilt)
    ph_d = _clip(math.atan(ay / g), tilt)
    ez = ref[2] - est[2]
    evz = vf * ref[5] - est[5]
    kiz = cp[C_KIZ]
    if kiz > 0.0:
        cs[S_IZ] = _clip(cs[S_IZ] + ez * period, imax)
    az = cp[C_KPZ] * ez + cp[C_KDZ] * evz + kiz * cs[S_IZ] + af * ref[8]
    amax = cp[C_AMAX]
    cph = math.cos(_clip(est[6], amax))
    cth = math.cos(_clip(est[7], amax))
    us = m * (g + az) / (cph * cth)
    if us < 0.0:
        us = 0.0
    kpa = cp[C_KPATT]
    kda = cp[C_KDATT]
    out[0] = us
    out[1] = cp[C_IX] * (kpa * (ph_d - est[6]) - kda * est[9])
    out[2] = cp[C_IY] * (kpa * (th_d - est[7]) - kda * est[10])
    epsi = ref[9] - est[8]
    epsi = (epsi + math.pi) % (2.0 * math.pi) - math.pi
    out[3] = cp[C_IZ] * (cp[C_KPYAW] * epsi + cp[C_KDYAW] * (vf * ref[10] - est[11]))
    aux[0] = az
    aux[1] = g
    aux[2] = th_d
    aux[3] = ph_d
