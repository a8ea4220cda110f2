"""The quadrotor plant: the paper's model (11) with its typos fixed, rotors, mixer and RK4.

Conventions (see ``docs/simulator.md``)
--------------------------------------
* World frame: the paper's ``x, y, z`` are **north, east, up** (``down_m = -z``).
* Attitude: the paper's angles ``phi, theta, psi`` form the rotation
  ``R_nb = Rz(psi) @ Rx(phi) @ Ry(theta)`` (yaw, then roll, then pitch; body FRD -> NED). At
  ``psi = 0`` this gives exactly (11): ``x'' = -(u/m) sin(theta)``,
  ``y'' = (u/m) cos(theta) sin(phi)``, ``z'' = (u/m) cos(theta) cos(phi) - g``. For ``psi != 0``
  the horizontal thrust is rotated by ``Rz(psi)``. Logs use ZYX Euler angles, converted with
  :func:`paper_to_zyx`; near hover they coincide.
* Angular dynamics: (11) with errata E1-E6 fixed (rates where rates belong) and the Euler
  signs of E4: ``phi'' = theta' psi' (Iy-Iz)/Ix + tau_phi/Ix``, ``theta'' = phi' psi' (Iz-Ix)/Iy +
  tau_theta/Iy``, ``psi'' = phi' theta' (Ix-Iy)/Iz + tau_psi/Iz``. Euler-angle rates stand in
  for body rates (valid near hover, as in the paper); true body rates are derived for logging.
* Rotors: per-motor thrust ``F_i`` with first-order lag ``motor_tau_s``, 0..``thrust_max_n``;
  "+" frame motors 1 front, 2 right, 3 rear, 4 left; "X" frame 1 front-right, 2 rear-right,
  3 rear-left, 4 front-left (arm ``arm_m`` from the centre of gravity in both). Motors 1 and 3
  spin so that their drag torque is positive yaw.

Plant state vector (16): ``x, y, z, vx, vy, vz, phi, theta, psi, dphi, dtheta, dpsi, F1..F4``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from tarspot.errors import InputError

FloatArray = NDArray[np.float64]

G = 9.81
NSTATE = 16

# indices into the plant parameter vector ``prm``
P_M, P_IX, P_IY, P_IZ, P_FMAX, P_TAU, P_KDXY, P_KDZ, P_KDQ, P_INFLOW, P_OMR, P_G, P_RIGID = range(13)
NPRM = 13
# indices into the matched-disturbance vector ``dis`` (channels z, psi, theta, phi)
# amp[4], omega[4], phase[4], eps[4], bias[4]
NDIS = 20


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of the simulated quadrotor (the paper's by default).

    Attributes
    ----------
    mass_kg, ixx_kg_m2, iyy_kg_m2, izz_kg_m2 : float
        Mass and principal inertias (paper: 1.3 kg, 0.01567, 0.01567, 0.028346 kg m^2).
    arm_m : float
        Motor-to-CoG distance (paper: 0.3 m).
    frame : {"+", "X"}
        Motor geometry.
    thrust_max_n : float
        Per-motor thrust limit, N (thrust is clipped to 0..max).
    motor_tau_s : float
        First-order motor lag, s (0 = ideal motors).
    yaw_coeff_m : float
        Rotor drag torque per newton of thrust, m.
    drag_xy_n_s_m, drag_z_n_s_m : float
        Linear drag on air-relative velocity, N/(m/s).
    drag_quad_n_s2_m2 : float
        Quadratic parasitic drag coefficient, N/(m/s)^2.
    inflow : bool
        Apply the Remark-1 thrust factor ``1 + 1.5 mu^2 - 3 v_z,air/(Omega R)``.
    tip_speed_m_s : float
        Rotor tip speed ``Omega R`` used by the inflow factor.
    plant : {"paper", "rigid6dof"}
        ``paper``: model (11) (Euler rates as body rates). ``rigid6dof``: Euler's equations on
        the true body rates with the exact ZXY kinematics (gyroscopic terms included); reduces
        to (11) near hover.
    """

    mass_kg: float = 1.3
    ixx_kg_m2: float = 0.01567
    iyy_kg_m2: float = 0.01567
    izz_kg_m2: float = 0.028346
    arm_m: float = 0.3
    frame: str = "+"
    thrust_max_n: float = 8.0
    motor_tau_s: float = 0.03
    yaw_coeff_m: float = 0.016
    drag_xy_n_s_m: float = 0.0
    drag_z_n_s_m: float = 0.0
    drag_quad_n_s2_m2: float = 0.0
    inflow: bool = False
    tip_speed_m_s: float = 66.0
    plant: str = "paper"

    def __post_init__(self) -> None:
        if self.plant not in ("paper", "rigid6dof"):
            raise InputError(f"vehicle.plant must be 'paper' or 'rigid6dof', not {self.plant!r}")
        if self.frame not in ("+", "X", "x"):
            raise InputError(f"vehicle.frame must be '+' or 'X', not {self.frame!r}")
        for name in ("mass_kg", "ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2", "arm_m", "thrust_max_n"):
            if not getattr(self, name) > 0:
                raise InputError(f"vehicle.{name} must be > 0")
        if self.motor_tau_s < 0:
            raise InputError("vehicle.motor_tau_s must be >= 0")
        if 4 * self.thrust_max_n <= self.mass_kg * G:
            raise InputError("vehicle.thrust_max_n too small to hover")

    @property
    def hover_thrust_n(self) -> float:
        """Per-motor thrust at hover, N."""
        return self.mass_kg * G / 4.0

    def motor_positions(self) -> FloatArray:
        """(4, 2) motor positions (forward, right) in metres, body FRD."""
        a = self.arm_m
        if self.frame == "+":
            return np.array([[a, 0.0], [0.0, a], [-a, 0.0], [0.0, -a]])
        s = a / math.sqrt(2.0)
        return np.array([[s, s], [-s, s], [-s, -s], [s, -s]])

    def motor_spin(self) -> FloatArray:
        """Yaw-torque sign of each motor (+1: drag torque along +yaw)."""
        if self.frame == "+":
            return np.array([1.0, -1.0, 1.0, -1.0])
        return np.array([1.0, -1.0, 1.0, -1.0])

    def allocation(self) -> FloatArray:
        """(4, 4) matrix A with ``[u_s, tau_phi, tau_theta, tau_psi] = A @ F``."""
        pos = self.motor_positions()
        a = np.empty((4, 4))
        a[0] = 1.0
        a[1] = -pos[:, 1]  # torque about x of force -F e_z at (x, y): -y F
        a[2] = pos[:, 0]  # about y: x F
        a[3] = self.yaw_coeff_m * self.motor_spin()
        return a

    def params(self, *, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> FloatArray:
        """The numba plant parameter vector (true plant; scales model parameter errors)."""
        p = np.zeros(NPRM)
        p[P_M] = self.mass_kg * mass_scale
        p[P_IX] = self.ixx_kg_m2 * inertia_scale
        p[P_IY] = self.iyy_kg_m2 * inertia_scale
        p[P_IZ] = self.izz_kg_m2 * inertia_scale
        p[P_FMAX] = self.thrust_max_n
        p[P_TAU] = self.motor_tau_s
        p[P_KDXY] = self.drag_xy_n_s_m
        p[P_KDZ] = self.drag_z_n_s_m
        p[P_KDQ] = self.drag_quad_n_s2_m2
        p[P_INFLOW] = 1.0 if self.inflow else 0.0
        p[P_OMR] = self.tip_speed_m_s
        p[P_G] = G
        p[P_RIGID] = 1.0 if self.plant == "rigid6dof" else 0.0
        return p


# ---------------------------------------------------------------------- numba plant
@numba.njit(cache=True)
def sgn_fn(z: float, mode: int, eps: float) -> float:
    """Sign term of the robust laws: 0 sgn, 1 sat(z/eps), 2 tanh(z/eps)."""
    if mode == 0:
        if z > 0.0:
            return 1.0
        if z < 0.0:
            return -1.0
        return 0.0
    if mode == 1:
        r = z / eps
        return 1.0 if r > 1.0 else (-1.0 if r < -1.0 else r)
    return math.tanh(z / eps)


@numba.njit(cache=True)
def matched_delta(s, t, dis, ref_z, ref_vz, ref_psi, out):  # type: ignore[no-untyped-def]
    """Matched disturbances (z'', psi'', theta'', phi''), vanishing at each channel's origin.

    ``delta_i = amp_i * tanh(r_i / eps_i) * sin(omega_i t + phase_i) + bias_i`` with
    ``r_z = |z - z_ref| + |z' - z'_ref|``, ``r_psi = |psi - psi_ref| + |psi'|``,
    ``r_theta = |theta| + |theta'|``, ``r_phi = |phi| + |phi'|``.
    """
    epsi = s[8] - ref_psi
    epsi = (epsi + math.pi) % (2.0 * math.pi) - math.pi
    r0 = abs(s[2] - ref_z) + abs(s[5] - ref_vz)
    r1 = abs(epsi) + abs(s[11])
    r2 = abs(s[7]) + abs(s[10])
    r3 = abs(s[6]) + abs(s[9])
    rr = (r0, r1, r2, r3)
    for i in range(4):
        amp = dis[i]
        v = 0.0
        if amp != 0.0:
            v = amp * math.tanh(rr[i] / dis[12 + i]) * math.sin(dis[4 + i] * t + dis[8 + i])
        out[i] = v + dis[16 + i]


@numba.njit(cache=True)
def deriv(s, fcmd, alloc, wind, prm, dis, t, ref_z, ref_vz, ref_psi, ds, dl):  # type: ignore[no-untyped-def]
    """Time derivative ``ds`` of the 16-state plant; ``dl`` receives the 4 matched deltas."""
    m = prm[P_M]
    g = prm[P_G]
    tau = prm[P_TAU]
    fmax = prm[P_FMAX]
    # actual rotor thrusts (state) and their lag
    f = np.empty(4)
    for i in range(4):
        fi = s[12 + i]
        fi = 0.0 if fi < 0.0 else (fmax if fi > fmax else fi)
        f[i] = fi
        if tau > 0.0:
            ds[12 + i] = (fcmd[i] - s[12 + i]) / tau
        else:
            ds[12 + i] = 0.0
    if tau <= 0.0:
        for i in range(4):
            fi = fcmd[i]
            f[i] = 0.0 if fi < 0.0 else (fmax if fi > fmax else fi)
    u = 0.0
    tphi = 0.0
    ttheta = 0.0
    tpsi = 0.0
    for i in range(4):
        u += alloc[0, i] * f[i]
        tphi += alloc[1, i] * f[i]
        ttheta += alloc[2, i] * f[i]
        tpsi += alloc[3, i] * f[i]
    # air-relative velocity (world, z up)
    vax = s[3] - wind[0]
    vay = s[4] - wind[1]
    vaz = s[5] - wind[2]
    if prm[P_INFLOW] > 0.0:
        omr = prm[P_OMR]
        mu2 = (vax * vax + vay * vay) / (omr * omr)
        u *= 1.0 + 1.5 * mu2 - 3.0 * vaz / omr
    phi = s[6]
    th = s[7]
    psi = s[8]
    cph = math.cos(phi)
    sph = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    # heading-frame thrust accelerations (paper (11)), rotated by yaw into north/east
    ah = -(u / m) * sth
    al = (u / m) * cth * sph
    cps = math.cos(psi)
    sps = math.sin(psi)
    vair = math.sqrt(vax * vax + vay * vay + vaz * vaz)
    kq = prm[P_KDQ] * vair
    matched_delta(s, t, dis, ref_z, ref_vz, ref_psi, dl)
    ds[0] = s[3]
    ds[1] = s[4]
    ds[2] = s[5]
    ds[3] = cps * ah - sps * al - (prm[P_KDXY] + kq) * vax / m
    ds[4] = sps * ah + cps * al - (prm[P_KDXY] + kq) * vay / m
    ds[5] = (u / m) * cth * cph - g - (prm[P_KDZ] + kq) * vaz / m + dl[0]
    ix = prm[P_IX]
    iy = prm[P_IY]
    iz = prm[P_IZ]
    ds[6] = s[9]
    ds[7] = s[10]
    ds[8] = s[11]
    if prm[P_RIGID] > 0.0:
        _rigid_angular(s, tphi, ttheta, tpsi, ix, iy, iz, ds)
        ds[9] += dl[3]
        ds[10] += dl[2]
        ds[11] += dl[1]
        return
    ds[9] = s[10] * s[11] * (iy - iz) / ix + tphi / ix + dl[3]
    ds[10] = s[9] * s[11] * (iz - ix) / iy + ttheta / iy + dl[2]
    ds[11] = s[9] * s[10] * (ix - iy) / iz + tpsi / iz + dl[1]


@numba.njit(cache=True)
def _rigid_angular(s, tphi, ttheta, tpsi, ix, iy, iz, ds):  # type: ignore[no-untyped-def]
    """Rigid-body rotation in the paper's angles: Euler's equations on the body rates
    ``w = E(phi, theta) eta'`` (ZXY kinematics), mapped back: ``eta'' = E^-1 (w' - E' eta')``.
    Near hover ``E = I`` and this reduces to (11)."""
    phi = s[6]
    th = s[7]
    dphi = s[9]
    dth = s[10]
    dpsi = s[11]
    cf = math.cos(phi)
    sf = math.sin(phi)
    ct = math.cos(th)
    st = math.sin(th)
    # body rates (see body_rates)
    p = ct * dphi - st * cf * dpsi
    q = dth + sf * dpsi
    r = st * dphi + ct * cf * dpsi
    # Euler's equations
    wp = (tphi - (iz - iy) * q * r) / ix
    wq = (ttheta - (ix - iz) * r * p) / iy
    wr = (tpsi - (iy - ix) * p * q) / iz
    # E' eta' (time derivative of the kinematic matrix applied to the Euler rates)
    ep = -st * dth * dphi - (ct * dth * cf - st * sf * dphi) * dpsi
    eq = cf * dphi * dpsi
    er = ct * dth * dphi + (-st * dth * cf - ct * sf * dphi) * dpsi
    bp = wp - ep
    bq = wq - eq
    br = wr - er
    # solve E [a, b, c] = [bp, bq, br] with E = [[ct, 0, -st cf], [0, 1, sf], [st, 0, ct cf]]
    # rows 1 and 3: ct a - st cf c = bp ; st a + ct cf c = br  ->  a = ct bp + st br,
    # cf c = -st bp + ct br
    a = ct * bp + st * br
    c = (-st * bp + ct * br) / cf
    ds[9] = a
    ds[11] = c
    ds[10] = bq - sf * c


@numba.njit(cache=True)
def rk4_step(s, fcmd, alloc, wind, prm, dis, t, h, nsub, ref_z, ref_vz, ref_psi, dl):  # type: ignore[no-untyped-def]
    """Advance ``s`` in place by ``h`` seconds with ``nsub`` RK4 substeps (inputs held: ZOH)."""
    n = s.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    dd = np.empty(4)
    dt = h / nsub
    tt = t
    for _ in range(nsub):
        deriv(s, fcmd, alloc, wind, prm, dis, tt, ref_z, ref_vz, ref_psi, k1, dl)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * dt * k1[i]
        deriv(tmp, fcmd, alloc, wind, prm, dis, tt + 0.5 * dt, ref_z, ref_vz, ref_psi, k2, dd)
        for i in range(n):
            tmp[i] = s[i] + 0.5 * dt * k2[i]
        deriv(tmp, fcmd, alloc, wind, prm, dis, tt + 0.5 * dt, ref_z, ref_vz, ref_psi, k3, dd)
        for i in range(n):
            tmp[i] = s[i] + dt * k3[i]
        deriv(tmp, fcmd, alloc, wind, prm, dis, tt + dt, ref_z, ref_vz, ref_psi, k4, dd)
        for i in range(n):
            s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        tt += dt
    if prm[P_TAU] <= 0.0:
        fmax = prm[P_FMAX]
        for i in range(4):
            fi = fcmd[i]
            s[12 + i] = 0.0 if fi < 0.0 else (fmax if fi > fmax else fi)


# ---------------------------------------------------------------------- attitude helpers
def rotation_paper(phi: FloatArray, theta: FloatArray, psi: FloatArray) -> FloatArray:
    """``R_nb = Rz(psi) Rx(phi) Ry(theta)`` (body FRD -> NED), shape (..., 3, 3)."""
    phi, theta, psi = np.broadcast_arrays(
        np.asarray(phi, float), np.asarray(theta, float), np.asarray(psi, float)
    )
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    r = np.empty((*phi.shape, 3, 3))
    # Rx(phi) @ Ry(theta)
    m00, m01, m02 = ct, np.zeros_like(ct), st
    m10, m11, m12 = sf * st, cf, -sf * ct
    m20, m21, m22 = -cf * st, sf, cf * ct
    r[..., 0, 0] = cp * m00 - sp * m10
    r[..., 0, 1] = cp * m01 - sp * m11
    r[..., 0, 2] = cp * m02 - sp * m12
    r[..., 1, 0] = sp * m00 + cp * m10
    r[..., 1, 1] = sp * m01 + cp * m11
    r[..., 1, 2] = sp * m02 + cp * m12
    r[..., 2, 0] = m20
    r[..., 2, 1] = m21
    r[..., 2, 2] = m22
    return r


def paper_to_zyx(
    phi: FloatArray, theta: FloatArray, psi: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Convert the paper's (ZXY) angles to ZYX Euler ``(roll, pitch, yaw)``, yaw in (-pi, pi]."""
    r = rotation_paper(phi, theta, psi)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return roll, pitch, yaw


def body_rates(
    phi: FloatArray,
    theta: FloatArray,
    dphi: FloatArray,
    dtheta: FloatArray,
    dpsi: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """True body FRD rates ``(p, q, r)`` from the paper's Euler angles and their rates."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    # w_b = Ry^T Rx^T e3 dpsi + Ry^T e1 dphi + e2 dtheta
    # Rx^T e3 = (0, sf, cf); Ry^T (a, b, c) = (ct a - st c, b, st a + ct c)
    p = -st * cf * dpsi + ct * dphi
    q = sf * dpsi + dtheta
    r = ct * cf * dpsi + st * dphi
    return p, q, r


def wrap_pi(a: FloatArray) -> FloatArray:
    """Wrap angles to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
