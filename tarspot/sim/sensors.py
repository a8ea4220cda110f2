"""Sensor error models: GPS (Gauss-Markov bias + white), barometer, IMU, attitude (AHRS).

All error sequences are drawn up front from the seed (one independent stream per sensor, so
switching one sensor off leaves the others' realisations unchanged) at the controller rate;
measurements are truth + error inside the loop. Defaults give the paper's "1.4-1.6 m"
GPS deviations: bias sigma 1.4 m (tau 60 s) + 0.5 m white = 1.49 m per horizontal axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from tarspot.errors import InputError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SensorConfig:
    """The ``[sensors]`` table. Standard deviations per axis; rates in Hz."""

    perfect_state: bool = False
    gps_rate_hz: float = 10.0
    gps_latency_s: float = 0.0
    gps_bias_sigma_m: float = 1.4
    gps_bias_tau_s: float = 60.0
    gps_white_m: float = 0.5
    gps_alt_bias_sigma_m: float = 2.0
    gps_alt_white_m: float = 0.8
    gps_vel_sigma_m_s: float = 0.1
    gps_vz_sigma_m_s: float = 0.15
    gps_satellites: int = 14
    gps_hdop: float = 0.8
    baro_rate_hz: float = 50.0
    baro_bias_sigma_m: float = 0.15
    baro_bias_tau_s: float = 30.0
    baro_white_m: float = 0.1
    accel_sigma_m_s2: float = 0.1
    accel_bias_sigma_m_s2: float = 0.02
    gyro_sigma_rad_s: float = 0.01
    gyro_bias_sigma_rad_s: float = 0.002
    imu_bias_tau_s: float = 300.0
    attitude_sigma_deg: float = 0.2
    attitude_bias_sigma_deg: float = 0.1
    attitude_bias_tau_s: float = 20.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.gps_rate_hz <= 20.0:
            raise InputError("sensors.gps_rate_hz must be within 1..20 (receivers give 5-10 Hz)")
        if not 0.0 <= self.gps_latency_s <= 1.0:
            raise InputError("sensors.gps_latency_s must be within 0..1")
        if not 1.0 <= self.baro_rate_hz <= 200.0:
            raise InputError("sensors.baro_rate_hz must be within 1..200")
        for k, v in self.__dict__.items():
            if isinstance(v, float) and (not math.isfinite(v) or v < 0):
                raise InputError(f"sensors.{k} must be a finite number >= 0")
        for k in ("gps_bias_tau_s", "baro_bias_tau_s", "imu_bias_tau_s", "attitude_bias_tau_s"):
            if not getattr(self, k) > 0:
                raise InputError(f"sensors.{k} must be > 0")

    @property
    def gps_horizontal_sigma_m(self) -> float:
        return math.hypot(self.gps_bias_sigma_m, self.gps_white_m)


def gauss_markov(
    n: int, dt: float, sigma: float, tau_s: float, rng: np.random.Generator, dims: int = 1
) -> FloatArray:
    """(n, dims) first-order Gauss-Markov process, stationary from the first sample."""
    if sigma == 0 or n == 0:
        return np.zeros((n, dims))
    a = math.exp(-dt / tau_s)
    b = sigma * math.sqrt(1.0 - a * a)
    x0 = rng.standard_normal(dims) * sigma
    w = rng.standard_normal((n, dims))
    out = np.empty((n, dims))
    for j in range(dims):
        out[:, j] = lfilter([b], [1.0, -a], w[:, j], zi=[a * x0[j]])[0]
    return out


@dataclass(frozen=True)
class SensorErrors:
    """Pre-drawn error sequences at the controller rate (N samples).

    ``gps_pos`` / ``gps_vel`` (N, 3) and ``baro`` (N,) are used only where ``is_gps`` /
    ``is_baro``; ``accel``, ``gyro`` (body FRD) and ``attitude`` (paper angles) every sample.
    ``satellites`` and ``hdop`` describe each GPS fix.
    """

    gps_pos: FloatArray
    gps_vel: FloatArray
    is_gps: NDArray[np.bool_]
    baro: FloatArray
    is_baro: NDArray[np.bool_]
    accel: FloatArray
    gyro: FloatArray
    attitude: FloatArray
    satellites: NDArray[np.int64]
    hdop: FloatArray

    def head(self, n: int) -> SensorErrors:
        """The first ``n`` samples (contiguous copies)."""
        return SensorErrors(
            **{k: np.ascontiguousarray(getattr(self, k)[:n]) for k in self.__dataclass_fields__}
        )


def draw_errors(cfg: SensorConfig, n: int, dt: float, rng: np.random.Generator) -> SensorErrors:
    """Draw every sensor error sequence for ``n`` steps of ``dt`` seconds."""
    r_gps, r_baro, r_imu, r_att, r_q, r_phase = rng.spawn(6)
    gps = np.zeros((n, 3))
    gps[:, :2] = gauss_markov(n, dt, cfg.gps_bias_sigma_m, cfg.gps_bias_tau_s, r_gps, 2)
    gps[:, 2] = gauss_markov(n, dt, cfg.gps_alt_bias_sigma_m, cfg.gps_bias_tau_s, r_gps, 1)[:, 0]
    gps[:, :2] += r_gps.standard_normal((n, 2)) * cfg.gps_white_m
    gps[:, 2] += r_gps.standard_normal(n) * cfg.gps_alt_white_m
    vel = r_gps.standard_normal((n, 3)) * np.array(
        [cfg.gps_vel_sigma_m_s, cfg.gps_vel_sigma_m_s, cfg.gps_vz_sigma_m_s]
    )
    every = max(1, round(1.0 / (cfg.gps_rate_hz * dt)))
    k = np.arange(n)
    is_gps = (k % every) == int(r_phase.integers(0, every))
    baro = gauss_markov(n, dt, cfg.baro_bias_sigma_m, cfg.baro_bias_tau_s, r_baro)[:, 0]
    baro += r_baro.standard_normal(n) * cfg.baro_white_m
    every_b = max(1, round(1.0 / (cfg.baro_rate_hz * dt)))
    is_baro = (k % every_b) == 0
    accel = gauss_markov(n, dt, cfg.accel_bias_sigma_m_s2, cfg.imu_bias_tau_s, r_imu, 3)
    accel += r_imu.standard_normal((n, 3)) * cfg.accel_sigma_m_s2
    gyro = gauss_markov(n, dt, cfg.gyro_bias_sigma_rad_s, cfg.imu_bias_tau_s, r_imu, 3)
    gyro += r_imu.standard_normal((n, 3)) * cfg.gyro_sigma_rad_s
    att = gauss_markov(
        n, dt, math.radians(cfg.attitude_bias_sigma_deg), cfg.attitude_bias_tau_s, r_att, 3
    )
    att += r_att.standard_normal((n, 3)) * math.radians(cfg.attitude_sigma_deg)
    # receiver quality: satellites drift by +-1 now and then, HDOP follows
    u = r_q.random(n)
    steps = np.where(u < 0.01, -1, np.where(u > 0.99, 1, 0)) * is_gps
    walk = np.clip(np.cumsum(steps), -3, 3)
    sats = np.clip(cfg.gps_satellites + walk, 4, 30).astype(np.int64)
    hdop = np.round(cfg.gps_hdop * math.sqrt(cfg.gps_satellites) / np.sqrt(sats), 2)
    return SensorErrors(
        gps_pos=gps,
        gps_vel=vel,
        is_gps=is_gps,
        baro=baro,
        is_baro=is_baro,
        accel=np.ascontiguousarray(accel),
        gyro=np.ascontiguousarray(gyro),
        attitude=np.ascontiguousarray(att),
        satellites=sats,
        hdop=hdop,
    )
