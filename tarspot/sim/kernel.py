"""The compiled closed loop: sensors -> estimator -> controller -> mixer -> delay -> RK4 plant.

Runs in chunks (so the Python side can report progress and stop on divergence) over
context arrays that carry the loop state between chunks. :func:`pre_control` and
:func:`post_control` are the two halves of one step, used by the Python path for
user-supplied controllers; :func:`run_chunk` fuses them with the built-in laws.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from tarspot.sim._jitcache import ensure_fresh

ensure_fresh()  # before any compiled function is first called (that is when caches load)

from tarspot.sim.control import control_law  # noqa: E402
from tarspot.sim.estimator import (  # noqa: E402
    E_RBARO,
    E_RGPS_H,
    E_RGPS_V,
    E_RVEL_H,
    E_RVEL_V,
    E_USE_GPS_ALT,
    kf_init,
    kf_predict,
    kf_update,
    kf_update_delayed,
)
from tarspot.sim.model import P_FMAX, P_G, deriv, rk4_step  # noqa: E402

# record columns (paper frame: x north, y east, z up)
REC_COLUMNS = (
    "t_s",
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s",
    "phi_rad", "theta_rad", "psi_rad", "dphi_rad_s", "dtheta_rad_s", "dpsi_rad_s",
    "f1_n", "f2_n", "f3_n", "f4_n",
    "est_x_m", "est_y_m", "est_z_m", "est_vx_m_s", "est_vy_m_s", "est_vz_m_s",
    "est_phi_rad", "est_theta_rad", "est_psi_rad",
    "est_dphi_rad_s", "est_dtheta_rad_s", "est_dpsi_rad_s",
    "u_s_n", "tau_phi_nm", "tau_theta_nm", "tau_psi_nm",
    "f1_cmd_n", "f2_cmd_n", "f3_cmd_n", "f4_cmd_n", "saturated",
    "delta_z_m_s2", "delta_psi_rad_s2", "delta_theta_rad_s2", "delta_phi_rad_s2",
    "wind_n_m_s", "wind_e_m_s", "wind_u_m_s",
    "ax_m_s2", "ay_m_s2", "az_m_s2", "gx_rad_s", "gy_rad_s", "gz_rad_s",
    "gps_x_m", "gps_y_m", "gps_z_m", "gps_vx_m_s", "gps_vy_m_s", "gps_vz_m_s",
    "baro_z_m",
    "u_z_m_s2", "p_m_s2", "z3_x", "z3_y",
    "acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2", "armed",
)  # fmt: skip
NREC = len(REC_COLUMNS)
R = {name: i for i, name in enumerate(REC_COLUMNS)}

# divergence codes
DIV_NONE, DIV_NONFINITE, DIV_TILT, DIV_RATE, DIV_POSITION = 0, 1, 2, 3, 4
DIV_REASONS = {
    1: "non-finite state",
    2: "tilt beyond limit",
    3: "body rate beyond limit",
    4: "position error beyond limit",
}


@numba.njit(cache=True)
def rot_paper(phi, th, psi, r):  # type: ignore[no-untyped-def]
    """``R = Rz(psi) Rx(phi) Ry(theta)`` (body FRD -> NED) into ``r`` (3, 3)."""
    cf = math.cos(phi)
    sf = math.sin(phi)
    ct = math.cos(th)
    st = math.sin(th)
    cp = math.cos(psi)
    sp = math.sin(psi)
    m10 = sf * st
    m12 = -sf * ct
    r[0, 0] = cp * ct - sp * m10
    r[0, 1] = -sp * cf
    r[0, 2] = cp * st - sp * m12
    r[1, 0] = sp * ct + cp * m10
    r[1, 1] = cp * cf
    r[1, 2] = sp * st + cp * m12
    r[2, 0] = -cf * st
    r[2, 1] = sf
    r[2, 2] = cf * ct


@numba.njit(cache=True)
def mix(u, tphi, tth, tpsi, ainv, fmax, f):  # type: ignore[no-untyped-def]
    """Torque-priority mixer (roll/pitch > yaw > collective). Returns 1.0 if it limited."""
    sat = 0.0
    frp = np.empty(4)
    fy = np.empty(4)
    for i in range(4):
        frp[i] = ainv[i, 1] * tphi + ainv[i, 2] * tth
        fy[i] = ainv[i, 3] * tpsi
    spread = frp.max() - frp.min()
    cy = 1.0
    if spread > fmax:
        sc = fmax / spread
        for i in range(4):
            frp[i] *= sc
        cy = 0.0
        sat = 1.0
    else:
        d = frp + fy
        if d.max() - d.min() > fmax:
            lo = 0.0
            hi = 1.0
            for _ in range(20):
                mid = 0.5 * (lo + hi)
                d = frp + mid * fy
                if d.max() - d.min() > fmax:
                    hi = mid
                else:
                    lo = mid
            cy = lo
            sat = 1.0
    d = frp + cy * fy
    lo_c = -d.min()
    hi_c = fmax - d.max()
    coll = u * ainv[0, 0]
    if coll < lo_c:
        coll = lo_c
        sat = 1.0
    elif coll > hi_c:
        coll = hi_c
        sat = 1.0
    for i in range(4):
        v = coll + d[i]
        f[i] = 0.0 if v < 0.0 else (fmax if v > fmax else v)
    return sat


#: below this estimated height, take-off and landing blend the horizontal reference into
#: the estimate (no tilt demanded while the gear is on the ground, full control from here up)
GROUND_BLEND_M = 1.0


@numba.njit(cache=True)
def ground_blend(ph, est, ref, out):  # type: ignore[no-untyped-def]
    """The reference the controller gets: ``ref``, except near the ground in take-off and
    landing, where the horizontal position/velocity errors are scaled by ``height / 1 m``.

    Autopilots do the same (ArduPilot keeps the attitude level and the position controller
    relaxed until the vehicle is airborne): otherwise GPS-grade estimate errors on the ground
    become a step demand for tilt, the gear holds the vehicle level, the torques wind up and
    it flips at lift-off.
    """
    for i in range(out.shape[0]):
        out[i] = ref[i]
    if ph == 1 or ph == 3:
        h = est[2]
        if h < GROUND_BLEND_M:
            a = h / GROUND_BLEND_M
            if a < 0.0:
                a = 0.0
            for i in (0, 1):
                out[i] = est[i] + a * (ref[i] - est[i])
                out[3 + i] = est[3 + i] + a * (ref[3 + i] - est[3 + i])
                out[6 + i] = a * ref[6 + i]


@numba.njit(cache=True)
def pre_control(  # type: ignore[no-untyped-def]
    k, period, s, kx, kp, fapp, est, ctx, rec, refs, wind, prm, alloc, dis, ep,
    e_gps, e_gvel, is_gps, e_baro, is_baro, e_acc, e_gyro, e_att, perfect, gps_lag,
):  # fmt: skip
    """Sense and estimate at step ``k``; fills ``est`` (12) and the truth/sensor record.

    A GPS fix at step ``k`` measures the truth of step ``k - gps_lag`` (receiver latency); the
    filter fuses it against its own estimate of that time, as an autopilot EKF with a
    configured GPS delay does.
    """
    t = k * period
    ref = refs[k]
    g = prm[P_G]
    ds = np.empty(s.shape[0])
    dl = np.empty(4)
    deriv(s, fapp, alloc, wind[k], prm, dis, t, ref[2], ref[5], ref[9], ds, dl)
    if s[2] <= 0.0 and ds[5] <= 0.0:
        # resting on the ground: the reaction force cancels the acceleration (the IMU feels it)
        for i in range(3, 6):
            ds[i] = 0.0
    row = rec[k]
    row[0] = t
    for i in range(12):
        row[1 + i] = s[i]
    for i in range(4):
        row[13 + i] = s[12 + i]
    # IMU: specific force and body rates
    rr = np.empty((3, 3))
    rot_paper(s[6], s[7], s[8], rr)
    an = ds[3]
    ae = ds[4]
    ad = -ds[5] - g
    fb = np.empty(3)
    for i in range(3):
        fb[i] = rr[0, i] * an + rr[1, i] * ae + rr[2, i] * ad + e_acc[k, i]
    cf = math.cos(s[6])
    sf = math.sin(s[6])
    ct = math.cos(s[7])
    st = math.sin(s[7])
    pb = -st * cf * s[11] + ct * s[9]
    qb = sf * s[11] + s[10]
    rb = ct * cf * s[11] + st * s[9]
    row[45] = fb[0]
    row[46] = fb[1]
    row[47] = fb[2]
    row[48] = pb + e_gyro[k, 0]
    row[49] = qb + e_gyro[k, 1]
    row[50] = rb + e_gyro[k, 2]
    row[62] = ds[3]
    row[63] = ds[4]
    row[64] = ds[5]
    for i in range(4):
        row[38 + i] = dl[i]
    row[42] = wind[k, 0]
    row[43] = wind[k, 1]
    row[44] = wind[k, 2]
    # AHRS attitude (paper angles) and rates
    phm = s[6] + e_att[k, 0]
    thm = s[7] + e_att[k, 1]
    psm = s[8] + e_att[k, 2]
    # navigation filter
    if ctx[0] == 0.0:
        kf_init(kx, kp, s[0:3], s[3:6])
        ctx[0] = 1.0
    else:
        rot_paper(phm, thm, psm, rr)
        aw = np.empty(3)
        for i in range(3):
            aw[i] = rr[i, 0] * fb[0] + rr[i, 1] * fb[1] + rr[i, 2] * fb[2]
        aw[2] += g  # NED down, gravity removed
        aw[2] = -aw[2]  # to up
        kf_predict(kx, kp, aw, period, ep)
    for i in range(6):
        row[51 + i] = np.nan
    row[57] = np.nan
    if is_gps[k]:
        kl = k - gps_lag
        for i in range(3):
            if gps_lag > 0 and kl >= 0:
                # delayed fusion: compare with the estimate of the fix's time
                zp = rec[kl, 1 + i] + e_gps[k, i]
                zv = rec[kl, 4 + i] + e_gvel[k, i]
                hp = rec[kl, 17 + i]
                hv = rec[kl, 20 + i]
            else:
                zp = s[i] + e_gps[k, i]
                zv = s[3 + i] + e_gvel[k, i]
                hp = kx[i, 0]
                hv = kx[i, 1]
            row[51 + i] = zp
            row[54 + i] = zv
            if i < 2:
                kf_update_delayed(kx, kp, i, 0, zp, ep[E_RGPS_H], hp)
                kf_update_delayed(kx, kp, i, 1, zv, ep[E_RVEL_H], hv)
            else:
                if ep[E_USE_GPS_ALT] > 0.0:
                    kf_update_delayed(kx, kp, i, 0, zp, ep[E_RGPS_V], hp)
                kf_update_delayed(kx, kp, i, 1, zv, ep[E_RVEL_V], hv)
    if is_baro[k]:
        zb = s[2] + e_baro[k]
        row[57] = zb
        kf_update(kx, kp, 2, 0, zb, ep[E_RBARO])
    if perfect:
        for i in range(12):
            est[i] = s[i]
    else:
        for i in range(3):
            est[i] = kx[i, 0]
            est[3 + i] = kx[i, 1]
        est[6] = phm
        est[7] = thm
        est[8] = psm
        # Euler-rate estimate from the gyro errors (near hover, body ~ Euler rates)
        est[9] = s[9] + e_gyro[k, 0]
        est[10] = s[10] + e_gyro[k, 1]
        est[11] = s[11] + e_gyro[k, 2]
    for i in range(12):
        row[17 + i] = est[i]


@numba.njit(cache=True)
def post_control(  # type: ignore[no-untyped-def]
    k, period, nsub, delay, s, fapp, fprev, out, aux, rec, refs, phase, wind, prm, alloc,
    ainv, dis, lim, ctx,
):  # fmt: skip
    """Mix, delay, integrate one period; ground contact; divergence code (0 = fine)."""
    row = rec[k]
    fnew = np.empty(4)
    sat = 0.0
    # land detector: on the ground for 0.5 s while landing -> disarm for good
    if phase[k] == 3 and s[2] <= 0.0:
        ctx[1] += period
        if ctx[1] >= 0.5:
            ctx[2] = 1.0
    if phase[k] == 4 or ctx[2] > 0.0:  # disarmed: motors off, nothing commanded
        for i in range(4):
            fnew[i] = 0.0
            out[i] = 0.0
    else:
        sat = mix(out[0], out[1], out[2], out[3], ainv, prm[P_FMAX], fnew)
    for i in range(4):
        row[29 + i] = out[i]
        row[33 + i] = fnew[i]
        row[58 + i] = aux[i]
    row[37] = sat
    row[65] = 0.0 if (phase[k] == 4 or ctx[2] > 0.0) else 1.0
    if delay > 0:
        for i in range(4):
            fapp[i] = fprev[i]
            fprev[i] = fnew[i]
    else:
        for i in range(4):
            fapp[i] = fnew[i]
    ref = refs[k]
    dl = np.empty(4)
    rk4_step(s, fapp, alloc, wind[k], prm, dis, k * period, period, nsub, ref[2], ref[5],
             ref[9], dl)  # fmt: skip
    # ground: the landing gear holds the vehicle level and still
    if s[2] <= 0.0:
        s[2] = 0.0
        if s[5] < 0.0:
            s[5] = 0.0
        s[3] = 0.0
        s[4] = 0.0
        s[6] = 0.0
        s[7] = 0.0
        s[9] = 0.0
        s[10] = 0.0
        s[11] = 0.0
    for i in range(s.shape[0]):
        if not math.isfinite(s[i]):
            return 1
    tilt = math.acos(max(-1.0, min(1.0, math.cos(s[6]) * math.cos(s[7]))))
    if tilt > lim[0]:
        return 2
    if math.sqrt(s[9] * s[9] + s[10] * s[10] + s[11] * s[11]) > lim[1]:
        return 3
    ex = s[0] - ref[0]
    ey = s[1] - ref[1]
    ez = s[2] - ref[2]
    if math.sqrt(ex * ex + ey * ey + ez * ez) > lim[2]:
        return 4
    return 0


@numba.njit(cache=True)
def run_chunk(  # type: ignore[no-untyped-def]
    k0, k1, period, nsub, delay, s, kx, kp, fapp, fprev, est, cs, ctx, rec, refs, phase,
    wind, prm, alloc, ainv, dis, ep, cp, e_gps, e_gvel, is_gps, e_baro, is_baro, e_acc,
    e_gyro, e_att, perfect, lim, gps_lag,
):  # fmt: skip
    """Steps ``k0 .. k1-1`` with the built-in controller. Returns (next k, divergence code)."""
    out = np.zeros(4)
    aux = np.zeros(4)
    rloc = np.zeros(refs.shape[1])
    for k in range(k0, k1):
        pre_control(k, period, s, kx, kp, fapp, est, ctx, rec, refs, wind, prm, alloc, dis,
                    ep, e_gps, e_gvel, is_gps, e_baro, is_baro, e_acc, e_gyro, e_att,
                    perfect, gps_lag)  # fmt: skip
        ground_blend(phase[k], est, refs[k], rloc)
        control_law(cp, cs, est, rloc, period, out, aux)
        code = post_control(k, period, nsub, delay, s, fapp, fprev, out, aux, rec, refs,
                            phase, wind, prm, alloc, ainv, dis, lim, ctx)  # fmt: skip
        if code != 0:
            return k + 1, code
    return k1, 0
