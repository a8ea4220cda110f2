"""Run a scenario: :func:`simulate` -> :class:`SimResult` (truth table, metrics, ``to_flight``).

The simulated world is exact WGS 84 about ``SimResult.origin``. :meth:`SimResult.to_flight`
produces what a real autopilot would log: its Kalman *estimate* as local position (in the
autopilot's own local frame: GPS lat/lon mapped with the ArduPilot or PX4 projection, so the
log's global positions are consistent with the world), setpoints, attitude with AHRS noise,
gyro/accelerometer samples, GPS fixes with UTC, control outputs in SI units, normalised motor
outputs and camera trigger events.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import DivergedError, InputError
from tarspot.flight import Flight, FlightMeta
from tarspot.geo.earth import Origin, geodetic_to_ned, ned_to_geodetic
from tarspot.progress import ProgressFn
from tarspot.sim import kernel as K
from tarspot.sim.control import BuiltinController, Controller, build_controller
from tarspot.sim.control.base import NAUX
from tarspot.sim.disturbance import matched_vector, wind_field
from tarspot.sim.estimator import kf_init
from tarspot.sim.metrics import tracking_metrics
from tarspot.sim.model import NSTATE, body_rates, paper_to_zyx, wrap_pi
from tarspot.sim.scenario import Scenario
from tarspot.sim.sensors import SensorErrors, draw_errors
from tarspot.sim.trajectory import PHASE_MISSION, Reference, build_reference

log = logging.getLogger("tarspot.sim")

CONTROLS_UNIT = "SI: N*m, N*m, N*m, N"
FIRMWARE = {"ardupilot": "ArduCopter V4.5.7 (tarspot-sim)", "px4": "PX4 v1.14.3 (tarspot-sim)"}
CHUNK_STEPS = 2000


@dataclass(frozen=True)
class SimResult:
    """One simulated flight.

    Attributes
    ----------
    truth : pandas.DataFrame
        One row per controller period. TRUE state in local NED about :attr:`origin`
        (``t_s, north_m, east_m, down_m, vn_m_s, ve_m_s, vd_m_s``), ZYX attitude
        ``roll_rad, pitch_rad, yaw_rad``, body FRD rates ``p_rad_s, q_rad_s, r_rad_s``, true
        ``lat_deg, lon_deg, alt_m``; the paper's angles ``phi_rad, theta_rad, psi_rad``;
        reference ``ref_*`` (and ``phase``, ``on_row``); estimate ``est_*``; commands
        ``u_s_n, tau_phi_nm, tau_theta_nm, tau_psi_nm``, per-motor commanded ``m<i>_cmd_n``
        and actual ``m<i>_n`` thrust, ``saturated``; matched perturbations ``delta_*``; wind
        ``wind_n_m_s, wind_e_m_s, wind_d_m_s``; raw sensors ``gps_*`` (NaN between fixes),
        ``baro_alt_m``, IMU ``ax_m_s2 .. gz_rad_s``; controller internals ``u_z_m_s2, p_m_s2``.
    origin : Origin
        Home / EKF origin, projection ``"wgs84"`` (the world is exact).
    utc_start_s : float
        UTC (Unix s) at simulation time 0.
    seed : int
    config : dict
        The scenario as plain data (reproduces the run through ``Scenario.from_dict``).
    controller : dict
        Description of the controller that flew.
    diverged : bool
    divergence_reason : str or None
    divergence_t_s : float or None
    """

    truth: pd.DataFrame
    origin: Origin
    utc_start_s: float
    seed: int
    config: dict[str, Any]
    controller: dict[str, Any]
    reference: Reference
    sensor_errors: SensorErrors
    diverged: bool = False
    divergence_reason: str | None = None
    divergence_t_s: float | None = None
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def scenario(self) -> Scenario:
        return Scenario.from_dict(self.config)

    @property
    def period_s(self) -> float:
        return float(self.config["timing"]["period_s"])

    @property
    def duration_s(self) -> float:
        return float(self.truth["t_s"].iloc[-1]) if len(self.truth) else 0.0

    def metrics(self) -> dict[str, Any]:
        """Tracking / effort metrics over the mission phase (see :mod:`tarspot.sim.metrics`)."""
        gps_rate = float(self.config["sensors"]["gps_rate_hz"])
        m = tracking_metrics(self.truth, self.period_s, 1.0 / gps_rate)
        m["diverged"] = self.diverged
        m["divergence_reason"] = self.divergence_reason
        m["divergence_t_s"] = self.divergence_t_s
        return m

    def summary(self) -> dict[str, Any]:
        """Run summary: config, seed, versions, controller, metrics."""
        import platform

        import numba

        import tarspot

        return {
            "tarspot_version": tarspot.__version__,
            "versions": {
                "python": platform.python_version(),
                "numpy": np.__version__,
                "pandas": pd.__version__,
                "numba": numba.__version__,
            },
            "seed": self.seed,
            "utc_start_s": self.utc_start_s,
            "origin": {
                "lat_deg": self.origin.lat_deg,
                "lon_deg": self.origin.lon_deg,
                "alt_m": self.origin.alt_m,
            },
            "duration_s": self.duration_s,
            "wall_s": round(self.wall_s, 3),
            "controller": self.controller,
            "metrics": self.metrics(),
            "config": self.config,
        }

    def raise_if_diverged(self) -> None:
        if self.diverged:
            raise DivergedError(
                f"simulated flight diverged at t = {self.divergence_t_s:.2f} s: "
                f"{self.divergence_reason} ({self.controller.get('name', '?')})"
            )

    # ------------------------------------------------------------------ autopilot view
    def to_flight(self, *, autopilot: str = "ardupilot") -> Flight:
        """What the autopilot would log (see module doc). ``autopilot``: ardupilot | px4."""
        if autopilot not in FIRMWARE:
            raise InputError(f"unknown autopilot {autopilot!r} (expected ardupilot or px4)")
        return _to_flight(self, autopilot)


# ---------------------------------------------------------------------- simulate
def simulate(
    scenario: Scenario | str | Path,
    *,
    progress: ProgressFn | None = None,
    controller: Controller | None = None,
) -> SimResult:
    """Simulate ``scenario`` (a :class:`Scenario`, preset name or TOML path).

    A run that diverges stops at the divergence and returns what was simulated with
    ``diverged=True`` (call :meth:`SimResult.raise_if_diverged` to turn it into a
    :class:`~tarspot.errors.DivergedError`). ``controller`` replaces the scenario's.
    """
    import time

    wall0 = time.perf_counter()
    sc = scenario if isinstance(scenario, Scenario) else Scenario.load(scenario)
    period = sc.timing.period_s
    oc = sc.origin
    origin = Origin(oc.lat_deg, oc.lon_deg, oc.alt_m, "wgs84")
    ss = np.random.SeedSequence(sc.seed)
    r_init, r_matched, r_wind, r_sens = (np.random.default_rng(s) for s in ss.spawn(4))
    # sensor errors first: the mission starts where the autopilot believes it was armed
    # (drawn for a horizon with margin for the transit from home; stationary, so sliced later)
    n_est = int(math.floor(_mission_length(sc, period, origin) / period + 1e-9)) + 1
    n_est += int(120.0 / period)
    errs = draw_errors(sc.sensors, n_est, period, r_sens)
    perfect = bool(sc.sensors.perfect_state)
    s = np.zeros(NSTATE)
    s[0:2] = r_init.standard_normal(2) * sc.initial.sigma_xy_m
    home_est = s[0:2] + (0.0 if perfect else errs.gps_pos[0, :2])
    ref = build_reference(
        sc.trajectory, period, duration_s=sc.duration_s, origin=origin,
        home=(float(home_est[0]), float(home_est[1])),
    )  # fmt: skip
    n = len(ref.t_s)
    if n < 2:
        raise InputError("duration_s too short: fewer than two controller periods")
    if n > n_est:
        raise InputError("mission longer than expected: transit from home too long")
    errs = errs.head(n)
    refs = ref.stacked()
    wind = np.ascontiguousarray(
        wind_field(sc.disturbance.wind, ref.vel, ref.pos[:, 2], period, r_wind)
    )
    dis = matched_vector(sc.disturbance.matched, sc.disturbance.bias, r_matched)
    veh = sc.vehicle
    unc = sc.disturbance.uncertainty
    prm = veh.params(mass_scale=1.0 + unc.mass_frac, inertia_scale=1.0 + unc.inertia_frac)
    alloc = np.ascontiguousarray(veh.allocation())
    ainv = np.ascontiguousarray(np.linalg.inv(alloc))
    ctrl: Controller = controller if controller is not None else build_controller(sc.controller, veh)
    ep = sc.estimator.params()
    lim = np.array(
        [math.radians(sc.divergence.tilt_deg), sc.divergence.rate_rad_s, sc.divergence.position_m]
    )
    s[8] = ref.yaw_rad[0] + math.radians(sc.initial.sigma_yaw_deg) * r_init.standard_normal()
    kx = np.zeros((3, 3))
    kp = np.zeros((3, 3, 3))
    fapp = np.zeros(4)
    fprev = np.zeros(4)
    est = np.zeros(12)
    ctx = np.zeros(4)
    # the navigation filter starts from the first GPS fix horizontally and a baro zeroed at
    # arming vertically (the vehicle is on the ground)
    kf_init(kx, kp, np.array([home_est[0], home_est[1], 0.0]), np.zeros(3))
    ctx[0] = 1.0
    rec = np.full((n, K.NREC), np.nan)
    phase = np.ascontiguousarray(ref.phase.astype(np.int64))
    e_gps = np.ascontiguousarray(errs.gps_pos)
    e_gvel = np.ascontiguousarray(errs.gps_vel)
    e_baro = np.ascontiguousarray(errs.baro - errs.baro[0])  # zeroed at arming
    gps_lag = int(round(sc.sensors.gps_latency_s / period))
    nsub = int(sc.timing.substeps)
    delay = int(sc.timing.delay_steps)
    total_s = (n - 1) * period
    k = 0
    code = 0
    builtin = isinstance(ctrl, BuiltinController)
    if isinstance(ctrl, BuiltinController):
        cp, cs = ctrl.kernel_params()
    else:
        ctrl.reset()
        out = np.zeros(4)
        aux = np.zeros(NAUX)
    while k < n and code == 0:
        k1 = min(n, k + CHUNK_STEPS)
        if builtin:
            k, code = K.run_chunk(
                k, k1, period, nsub, delay, s, kx, kp, fapp, fprev, est, cs, ctx, rec, refs,
                phase, wind, prm, alloc, ainv, dis, ep, cp, e_gps, e_gvel, errs.is_gps, e_baro,
                errs.is_baro, errs.accel, errs.gyro, errs.attitude, perfect, lim, gps_lag,
            )  # fmt: skip
        else:
            while k < k1:
                K.pre_control(
                    k, period, s, kx, kp, fapp, est, ctx, rec, refs, wind, prm, alloc, dis, ep,
                    e_gps, e_gvel, errs.is_gps, e_baro, errs.is_baro, errs.accel, errs.gyro,
                    errs.attitude, perfect, gps_lag,
                )  # fmt: skip
                rloc = np.zeros(refs.shape[1])
                K.ground_blend(phase[k], est, refs[k], rloc)
                u = np.asarray(ctrl.compute(k * period, est.copy(), rloc, period), float)
                if u.shape != (4,) or not np.isfinite(u).all():
                    raise InputError(f"controller {ctrl.name!r} returned {u!r}, expected 4 finite values")
                out[:] = u
                code = K.post_control(
                    k, period, nsub, delay, s, fapp, fprev, out, aux, rec, refs, phase, wind,
                    prm, alloc, ainv, dis, lim, ctx,
                )  # fmt: skip
                k += 1
                if code:
                    break
        if progress is not None:
            progress(min(k, n - 1) * period, total_s, "sim s")
    n_done = k
    rec = rec[:n_done]
    truth = _truth_frame(rec, ref, origin, errs, n_done)
    diverged = code != 0
    reason = K.DIV_REASONS.get(code) if diverged else None
    t_div = float(n_done * period) if diverged else None
    if diverged:
        log.warning("run diverged at t = %.2f s: %s", t_div, reason)
    return SimResult(
        truth=truth,
        origin=origin,
        utc_start_s=sc.origin.utc_start_s,
        seed=sc.seed,
        config=sc.to_dict(),
        controller=ctrl.describe(),
        reference=ref,
        sensor_errors=errs,
        diverged=diverged,
        divergence_reason=reason,
        divergence_t_s=t_div,
        wall_s=time.perf_counter() - wall0,
    )


def _mission_length(sc: Scenario, period: float, origin: Origin) -> float:
    """Duration of the run (s) before the home offset is known (it does not change it much)."""
    if sc.duration_s is not None:
        return float(sc.duration_s)
    ref = build_reference(sc.trajectory, 0.1, origin=origin)
    return float(ref.t_s[-1])


def _truth_frame(
    rec: np.ndarray, ref: Reference, origin: Origin, errs: SensorErrors, n: int
) -> pd.DataFrame:
    c = K.R
    col = lambda name: rec[:, c[name]]  # noqa: E731
    phi, th, psi = col("phi_rad"), col("theta_rad"), col("psi_rad")
    roll, pitch, yaw = paper_to_zyx(phi, th, psi)
    p, q, r = body_rates(phi, th, col("dphi_rad_s"), col("dtheta_rad_s"), col("dpsi_rad_s"))
    north, east, down = col("x_m"), col("y_m"), -col("z_m")
    lat, lon, alt = ned_to_geodetic(north, east, down, origin)
    eroll, epitch, eyaw = paper_to_zyx(col("est_phi_rad"), col("est_theta_rad"), col("est_psi_rad"))
    d: dict[str, Any] = {
        "t_s": col("t_s"),
        "north_m": north,
        "east_m": east,
        "down_m": down,
        "vn_m_s": col("vx_m_s"),
        "ve_m_s": col("vy_m_s"),
        "vd_m_s": -col("vz_m_s"),
        "roll_rad": roll,
        "pitch_rad": pitch,
        "yaw_rad": yaw,
        "p_rad_s": p,
        "q_rad_s": q,
        "r_rad_s": r,
        "lat_deg": lat,
        "lon_deg": lon,
        "alt_m": alt,
        "an_m_s2": col("acc_x_m_s2"),
        "ae_m_s2": col("acc_y_m_s2"),
        "ad_m_s2": -col("acc_z_m_s2"),
        "phi_rad": phi,
        "theta_rad": th,
        "psi_rad": wrap_pi(psi),
        "ref_north_m": ref.pos[:n, 0],
        "ref_east_m": ref.pos[:n, 1],
        "ref_down_m": -ref.pos[:n, 2],
        "ref_vn_m_s": ref.vel[:n, 0],
        "ref_ve_m_s": ref.vel[:n, 1],
        "ref_vd_m_s": -ref.vel[:n, 2],
        "ref_an_m_s2": ref.acc[:n, 0],
        "ref_ae_m_s2": ref.acc[:n, 1],
        "ref_ad_m_s2": -ref.acc[:n, 2],
        "ref_yaw_rad": wrap_pi(ref.yaw_rad[:n]),
        "phase": ref.phase[:n].astype(np.int64),
        "on_row": ref.on_row[:n],
        "est_north_m": col("est_x_m"),
        "est_east_m": col("est_y_m"),
        "est_down_m": -col("est_z_m"),
        "est_vn_m_s": col("est_vx_m_s"),
        "est_ve_m_s": col("est_vy_m_s"),
        "est_vd_m_s": -col("est_vz_m_s"),
        "est_roll_rad": eroll,
        "est_pitch_rad": epitch,
        "est_yaw_rad": eyaw,
        "u_s_n": col("u_s_n"),
        "tau_phi_nm": col("tau_phi_nm"),
        "tau_theta_nm": col("tau_theta_nm"),
        "tau_psi_nm": col("tau_psi_nm"),
    }
    for i in range(4):
        d[f"m{i + 1}_cmd_n"] = col(f"f{i + 1}_cmd_n")
    for i in range(4):
        d[f"m{i + 1}_n"] = col(f"f{i + 1}_n")
    d["saturated"] = col("saturated") > 0.5
    d["armed"] = col("armed") > 0.5
    d["delta_z_m_s2"] = col("delta_z_m_s2")
    d["delta_psi_rad_s2"] = col("delta_psi_rad_s2")
    d["delta_theta_rad_s2"] = col("delta_theta_rad_s2")
    d["delta_phi_rad_s2"] = col("delta_phi_rad_s2")
    d["wind_n_m_s"] = col("wind_n_m_s")
    d["wind_e_m_s"] = col("wind_e_m_s")
    d["wind_d_m_s"] = -col("wind_u_m_s")
    d["gps_north_m"] = col("gps_x_m")
    d["gps_east_m"] = col("gps_y_m")
    d["gps_down_m"] = -col("gps_z_m")
    d["gps_vn_m_s"] = col("gps_vx_m_s")
    d["gps_ve_m_s"] = col("gps_vy_m_s")
    d["gps_vd_m_s"] = -col("gps_vz_m_s")
    d["gps_satellites"] = np.where(errs.is_gps[:n], errs.satellites[:n], 0)
    d["gps_hdop"] = np.where(errs.is_gps[:n], errs.hdop[:n], np.nan)
    d["baro_alt_m"] = col("baro_z_m")
    for name in ("ax_m_s2", "ay_m_s2", "az_m_s2", "gx_rad_s", "gy_rad_s", "gz_rad_s"):
        d[name] = col(name)
    d["u_z_m_s2"] = col("u_z_m_s2")
    d["p_m_s2"] = col("p_m_s2")
    d["z3_x"] = col("z3_x")
    d["z3_y"] = col("z3_y")
    return pd.DataFrame(d)


# ---------------------------------------------------------------------- to_flight
def _decimate(n: int, period: float, rate_hz: float) -> np.ndarray:
    step = max(1, round(1.0 / (rate_hz * period)))
    return np.arange(0, n, step)


def _to_autopilot_frame(
    north: np.ndarray, east: np.ndarray, down: np.ndarray, world: Origin, ap: Origin
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lat, lon, alt = ned_to_geodetic(north, east, down, world)
    return geodetic_to_ned(lat, lon, alt, ap)


def trigger_indices(result: SimResult) -> np.ndarray:
    """Controller-sample indices of camera trigger events (see ``[camera]``)."""
    cam = result.config["camera"]
    tr = result.truth
    period = result.period_s
    active = tr["phase"].to_numpy() == PHASE_MISSION
    if cam.get("rows_only"):
        active &= tr["on_row"].to_numpy()
    idx: list[int] = []
    dist_m = float(cam.get("distance_m", 0.0))
    if dist_m > 0:
        n_ = tr["est_north_m"].to_numpy()
        e_ = tr["est_east_m"].to_numpy()
        last: tuple[float, float] | None = None
        for k in np.flatnonzero(active):
            if last is None or math.hypot(n_[k] - last[0], e_[k] - last[1]) >= dist_m:
                idx.append(int(k))
                last = (n_[k], e_[k])
        return np.asarray(idx, dtype=np.int64)
    every = max(1, round(float(cam["interval_s"]) / period))
    k_act = np.flatnonzero(active)
    if len(k_act) == 0:
        return np.zeros(0, dtype=np.int64)
    # one trigger every `every` samples counted from the start of each active stretch
    starts = np.r_[True, np.diff(k_act) > 1]
    group_start = np.maximum.accumulate(np.where(starts, k_act, 0))
    return k_act[((k_act - group_start) % every) == 0]


def _to_flight(res: SimResult, autopilot: str) -> Flight:
    tr = res.truth
    n = len(tr)
    period = res.period_s
    cfg = res.config
    o = res.origin
    ap = Origin(o.lat_deg, o.lon_deg, o.alt_m, autopilot)  # type: ignore[arg-type]
    t = tr["t_s"].to_numpy()
    ilog = _decimate(n, period, float(cfg["log"]["rate_hz"]))
    iimu = _decimate(n, period, float(cfg["log"]["imu_rate_hz"]))
    tl = t[ilog]
    # estimate, in the autopilot's own local frame
    en, ee, ed = _to_autopilot_frame(
        tr["est_north_m"].to_numpy(), tr["est_east_m"].to_numpy(), tr["est_down_m"].to_numpy(),
        o, ap,
    )  # fmt: skip
    lat, lon, alt = ned_to_geodetic(en, ee, ed, ap)
    position = pd.DataFrame({"t_s": tl, "north_m": en[ilog], "east_m": ee[ilog], "down_m": ed[ilog]})
    velocity = pd.DataFrame(
        {
            "t_s": tl,
            "vn_m_s": tr["est_vn_m_s"].to_numpy()[ilog],
            "ve_m_s": tr["est_ve_m_s"].to_numpy()[ilog],
            "vd_m_s": tr["est_vd_m_s"].to_numpy()[ilog],
        }
    )
    global_position = pd.DataFrame(
        {"t_s": tl, "lat_deg": lat[ilog], "lon_deg": lon[ilog], "alt_m": alt[ilog],
         "rel_alt_m": -ed[ilog]}
    )  # fmt: skip
    attitude = pd.DataFrame(
        {
            "t_s": tl,
            "roll_rad": tr["est_roll_rad"].to_numpy()[ilog],
            "pitch_rad": tr["est_pitch_rad"].to_numpy()[ilog],
            "yaw_rad": tr["est_yaw_rad"].to_numpy()[ilog],
        }
    )
    rates = pd.DataFrame(
        {
            "t_s": tl,
            "p_rad_s": tr["gx_rad_s"].to_numpy()[ilog],
            "q_rad_s": tr["gy_rad_s"].to_numpy()[ilog],
            "r_rad_s": tr["gz_rad_s"].to_numpy()[ilog],
        }
    )
    imu = pd.DataFrame(
        {"t_s": t[iimu], **{c: tr[c].to_numpy()[iimu] for c in
                            ("gx_rad_s", "gy_rad_s", "gz_rad_s", "ax_m_s2", "ay_m_s2", "az_m_s2")}}
    )  # fmt: skip
    # GPS fixes: the world is WGS 84; the receiver reports truth + its error
    ig = np.flatnonzero(np.isfinite(tr["gps_north_m"].to_numpy()))
    glat, glon, galt = ned_to_geodetic(
        tr["gps_north_m"].to_numpy()[ig], tr["gps_east_m"].to_numpy()[ig],
        tr["gps_down_m"].to_numpy()[ig], o,
    )  # fmt: skip
    gvn = tr["gps_vn_m_s"].to_numpy()[ig]
    gve = tr["gps_ve_m_s"].to_numpy()[ig]
    gps = pd.DataFrame(
        {
            "t_s": t[ig],
            "lat_deg": glat,
            "lon_deg": glon,
            "alt_m": galt,
            "fix_type": np.full(len(ig), 3.0),
            "satellites": tr["gps_satellites"].to_numpy()[ig].astype(np.float64),
            "hdop": tr["gps_hdop"].to_numpy()[ig],
            "speed_m_s": np.hypot(gvn, gve),
            "utc_s": res.utc_start_s + t[ig],
            "vn_m_s": gvn,
            "ve_m_s": gve,
            "vd_m_s": tr["gps_vd_m_s"].to_numpy()[ig],
            "course_rad": np.arctan2(gve, gvn),
        }
    )
    sn, se, sd = _to_autopilot_frame(
        tr["ref_north_m"].to_numpy(), tr["ref_east_m"].to_numpy(), tr["ref_down_m"].to_numpy(),
        o, ap,
    )  # fmt: skip
    setpoints = pd.DataFrame(
        {
            "t_s": tl,
            "north_m": sn[ilog],
            "east_m": se[ilog],
            "down_m": sd[ilog],
            "yaw_rad": tr["ref_yaw_rad"].to_numpy()[ilog],
            "vn_m_s": tr["ref_vn_m_s"].to_numpy()[ilog],
            "ve_m_s": tr["ref_ve_m_s"].to_numpy()[ilog],
            "vd_m_s": tr["ref_vd_m_s"].to_numpy()[ilog],
        }
    )
    controls = pd.DataFrame(
        {
            "t_s": tl,
            "roll": tr["tau_phi_nm"].to_numpy()[ilog],
            "pitch": tr["tau_theta_nm"].to_numpy()[ilog],
            "yaw": tr["tau_psi_nm"].to_numpy()[ilog],
            "thrust": tr["u_s_n"].to_numpy()[ilog],
        }
    )
    fmax = float(cfg["vehicle"]["thrust_max_n"])
    actuators = pd.DataFrame(
        {"t_s": tl, **{f"m{i}": tr[f"m{i}_cmd_n"].to_numpy()[ilog] / fmax for i in range(1, 5)}}
    )
    itr = trigger_indices(res)
    triggers = pd.DataFrame(
        {
            "t_s": t[itr],
            "seq": np.arange(1, len(itr) + 1, dtype=np.float64),
            "lat_deg": lat[itr],
            "lon_deg": lon[itr],
            "alt_m": alt[itr],
            "utc_s": res.utc_start_s + t[itr],
            "rel_alt_m": -ed[itr],
            "roll_rad": tr["est_roll_rad"].to_numpy()[itr],
            "pitch_rad": tr["est_pitch_rad"].to_numpy()[itr],
            "yaw_rad": tr["est_yaw_rad"].to_numpy()[itr],
        }
    )
    meta = FlightMeta(
        format="sim",
        autopilot=autopilot,
        vehicle="ArduCopter" if autopilot == "ardupilot" else "PX4 quadrotor",
        firmware=FIRMWARE[autopilot],
        source="",
        extra={
            "params": _params(res, autopilot),
            "simulator": {
                "seed": res.seed,
                "scenario": cfg.get("name"),
                "controller": res.controller.get("name"),
                "diverged": res.diverged,
            },
        },
    )
    return Flight.build(
        position=position,
        velocity=velocity,
        global_position=global_position,
        attitude=attitude,
        rates=rates,
        imu=imu,
        gps=gps,
        setpoints=setpoints,
        controls=controls,
        actuators=actuators,
        triggers=triggers,
        origin=ap,
        utc_offset_s=res.utc_start_s,
        controls_unit=CONTROLS_UNIT,
        meta=meta,
    )


def _params(res: SimResult, autopilot: str) -> dict[str, float]:
    cfg = res.config
    veh = cfg["vehicle"]
    rate = 1.0 / res.period_s
    wind = cfg["disturbance"]["wind"]
    wspd = math.hypot(wind["mean_north_m_s"], wind["mean_east_m_s"]) if wind["enabled"] else 0.0
    wdir = (math.degrees(math.atan2(-wind["mean_east_m_s"], -wind["mean_north_m_s"])) % 360.0
            if wspd > 0 else 0.0)  # fmt: skip  # direction the wind comes FROM
    cam = cfg["camera"]
    if autopilot == "ardupilot":
        return {
            "FRAME_CLASS": 1.0,
            "FRAME_TYPE": 0.0 if veh["frame"] == "+" else 1.0,
            "SCHED_LOOP_RATE": rate,
            "CAM_TRIGG_DIST": float(cam["distance_m"]),
            "CAM1_INTRVAL_MIN": float(cam["interval_s"]),
            "GPS_RATE_MS": 1000.0 / float(cfg["sensors"]["gps_rate_hz"]),
            "SIM_WIND_SPD": wspd,
            "SIM_WIND_DIR": wdir,
            "SIM_SEED": float(res.seed),
        }
    return {
        "SYS_AUTOSTART": 4001.0,
        "CA_AIRFRAME": 0.0,
        "IMU_GYRO_RATEMAX": rate,
        "TRIG_INTERVAL": float(cam["interval_s"]) * 1000.0,
        "TRIG_DIST": float(cam["distance_m"]),
        "SIM_SEED": float(res.seed),
    }
