"""A deterministic synthetic survey flight with every stream filled (for tests, benches, examples).

This is not the simulator (``tarspot.sim``): it is a kinematic lawnmower pattern whose streams are
mutually consistent (velocity is the derivative of position, global position is the projected local
position, GPS carries UTC), so log writers and readers can be checked value by value.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from tarspot.flight import Flight, FlightMeta
from tarspot.geo.earth import Origin, ned_to_geodetic
from tarspot.logs.base import frame


def demo_flight(
    duration_s: float = 60.0,
    *,
    rate_hz: float = 50.0,
    imu_rate_hz: float | None = None,
    gps_rate_hz: float = 5.0,
    autopilot: Literal["ardupilot", "px4"] = "ardupilot",
    utc_start_s: float = 1_752_000_000.0,
    lat_deg: float = 40.0640,
    lon_deg: float = -88.1960,
    alt_m: float = 220.0,
    n_motors: int = 4,
    trigger_every_s: float = 2.0,
    seed: int = 0,
) -> Flight:
    """A lawnmower survey at 12 m AGL: legs of 60 m, 10 m apart, 4 m/s.

    Parameters
    ----------
    duration_s, rate_hz : float
        Length of the flight and rate of the estimator streams (position, attitude, rates...).
    imu_rate_hz : float, optional
        Raw IMU rate (default ``2 * rate_hz``).
    autopilot : {"ardupilot", "px4"}
        Sets the origin projection, vehicle/firmware strings and ``controls_unit``.
    seed : int
        Seeds the small measurement noise added to GPS and IMU.
    """
    rng = np.random.default_rng(seed)
    origin = Origin(lat_deg, lon_deg, alt_m, "ardupilot" if autopilot == "ardupilot" else "px4")
    n = max(int(round(duration_s * rate_hz)) + 1, 2)
    t = np.arange(n) / rate_hz + 1.0  # boot clock: logging starts 1 s after boot

    def path(tt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        speed, leg, gap = 4.0, 60.0, 10.0
        period = 2 * (leg + gap) / speed
        ph = (tt % period) * speed
        k = np.floor(tt / period)
        north = np.where(
            ph < leg,
            ph,
            np.where(ph < leg + gap, leg, np.where(ph < 2 * leg + gap, 2 * leg + gap - ph, 0.0)),
        )
        east = k * 2 * gap + np.where(
            ph < leg,
            0.0,
            np.where(
                ph < leg + gap,
                ph - leg,
                np.where(ph < 2 * leg + gap, gap, gap + (ph - 2 * leg - gap)),
            ),
        )
        # smooth the corners so derivatives exist
        down = -12.0 - 0.3 * np.sin(2 * np.pi * tt / 23.0)
        yaw = 0.3 * np.sin(2 * np.pi * tt / 37.0) + np.where(
            ph < leg,
            0.0,
            np.where(ph < leg + gap, np.pi / 2, np.where(ph < 2 * leg + gap, np.pi, np.pi / 2)),
        )
        return north, east, down, yaw

    north, east, down, yaw_raw = path(t)
    k = 7
    kern = np.ones(k) / k
    north = np.convolve(np.pad(north, k // 2, mode="edge"), kern, "valid")
    east = np.convolve(np.pad(east, k // 2, mode="edge"), kern, "valid")
    vn, ve, vd = (np.gradient(a, t) for a in (north, east, down))
    an, ae = np.gradient(vn, t), np.gradient(ve, t)
    yaw = np.arctan2(np.sin(yaw_raw), np.cos(yaw_raw))
    cy, sy = np.cos(yaw), np.sin(yaw)
    pitch = np.clip(-(an * cy + ae * sy) / 9.81, -0.5, 0.5)
    roll = np.clip((-an * sy + ae * cy) / 9.81, -0.5, 0.5)
    p = np.gradient(roll, t)
    q = np.gradient(pitch, t)
    r = np.gradient(np.unwrap(yaw), t)
    lat, lon, alt = ned_to_geodetic(north, east, down, origin)

    position = frame(t, north_m=north, east_m=east, down_m=down)
    velocity = frame(t, vn_m_s=vn, ve_m_s=ve, vd_m_s=vd)
    glob = frame(t, lat_deg=lat, lon_deg=lon, alt_m=alt, rel_alt_m=-down)
    attitude = frame(t, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw)
    rates = frame(t, p_rad_s=p, q_rad_s=q, r_rad_s=r)

    irate = imu_rate_hz or 2 * rate_hz
    ti = np.arange(t[0], t[-1], 1.0 / irate)
    imu = frame(
        ti,
        gx_rad_s=np.interp(ti, t, p) + rng.normal(0, 0.002, len(ti)),
        gy_rad_s=np.interp(ti, t, q) + rng.normal(0, 0.002, len(ti)),
        gz_rad_s=np.interp(ti, t, r) + rng.normal(0, 0.002, len(ti)),
        ax_m_s2=rng.normal(0, 0.05, len(ti)),
        ay_m_s2=rng.normal(0, 0.05, len(ti)),
        az_m_s2=-9.81 + rng.normal(0, 0.05, len(ti)),
    )

    tg = np.arange(t[0], t[-1], 1.0 / gps_rate_hz)
    gn, ge, gd = (np.interp(tg, t, a) + rng.normal(0, 0.3, len(tg)) for a in (north, east, down))
    glat, glon, galt = ned_to_geodetic(gn, ge, gd, origin)
    fix = np.full(len(tg), 3.0)
    fix[:3] = 0.0  # no fix at power-up
    utc = np.where(fix >= 3, utc_start_s + tg, np.nan)
    gps = frame(
        tg,
        lat_deg=np.where(fix >= 3, glat, np.nan),
        lon_deg=np.where(fix >= 3, glon, np.nan),
        alt_m=np.where(fix >= 3, galt, np.nan),
        fix_type=fix,
        satellites=np.where(fix >= 3, 14.0, 0.0),
        hdop=np.where(fix >= 3, 0.8, 99.99),
        speed_m_s=np.hypot(np.interp(tg, t, vn), np.interp(tg, t, ve)),
        utc_s=utc,
    )

    sp_n, sp_e, sp_d, sp_yaw = path(t + 0.2)
    sp_yaw = np.arctan2(np.sin(sp_yaw), np.cos(sp_yaw))
    setpoints = frame(t, north_m=sp_n, east_m=sp_e, down_m=sp_d, yaw_rad=sp_yaw)
    if autopilot == "ardupilot":
        controls = frame(
            t,
            roll=0.1 * np.tanh(p),
            pitch=0.1 * np.tanh(q),
            yaw=0.05 * np.tanh(r),
            thrust=0.45 + 0.02 * np.sin(t),
        )
        unit = "normalised"
    else:
        controls = frame(
            t,
            roll=0.02 * np.tanh(p),
            pitch=0.02 * np.tanh(q),
            yaw=0.01 * np.tanh(r),
            thrust=0.5 + 0.02 * np.sin(t),
        )
        unit = "normalised"
    base = controls["thrust"].to_numpy()
    mot = {f"m{i + 1}": np.clip(base + 0.05 * np.sin(t + i), 0, 1) for i in range(n_motors)}
    actuators = frame(t, **mot)

    tt = np.arange(t[0] + 3.0, t[-1], trigger_every_s)
    tl, to, ta = ned_to_geodetic(
        np.interp(tt, t, north), np.interp(tt, t, east), np.interp(tt, t, down), origin
    )
    triggers = frame(
        tt,
        seq=np.arange(len(tt), dtype=float),
        lat_deg=tl,
        lon_deg=to,
        alt_m=ta,
        utc_s=utc_start_s + tt,
    )

    if autopilot == "ardupilot":
        meta = FlightMeta(
            format="synthetic",
            autopilot="ardupilot",
            vehicle="ArduCopter",
            firmware="ArduCopter V4.5.7 (tarspot)",
            extra={"params": {"MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0, "PSC_POSXY_P": 1.0}},
        )
    else:
        meta = FlightMeta(
            format="synthetic",
            autopilot="px4",
            vehicle="PX4",
            firmware="v1.15.0",
            extra={"params": {"MPC_XY_P": 0.95, "SYS_AUTOSTART": 4001}},
        )
    return Flight.build(
        position=position,
        velocity=velocity,
        global_position=glob,
        attitude=attitude,
        rates=rates,
        imu=imu,
        gps=gps,
        setpoints=setpoints,
        controls=controls,
        actuators=actuators,
        triggers=triggers,
        origin=origin,
        controls_unit=unit,
        meta=meta,
    )
