"""Local NED <-> WGS 84 conversions, each autopilot with its own projection.

Three projections, chosen by ``Origin.projection``:

``"ardupilot"``
    ArduPilot's flat-earth offset (``Location::offset`` / ``get_distance_NE``): a constant
    ``LATLON_TO_M = 0.011131884502145034`` metres per 1e-7 degree of latitude and a longitude scale
    of ``cos(mid-latitude)``. This is what the autopilot itself uses to turn ``XKF1.PN/PE`` into
    ``POS.Lat/Lng``, so it reproduces the log's own global positions to millimetres.
``"px4"``
    PX4's ``MapProjection``: azimuthal-equidistant projection on a sphere of radius 6 371 000 m.
``"wgs84"``
    Exact local tangent plane (ENU/NED) on the WGS 84 ellipsoid (what pymap3d's ``ned2geodetic``
    computes); used for our own frames and for the simulator's truth.

All functions are vectorised over numpy arrays; angles in degrees for lat/lon, metres otherwise.
Altitude: ``alt_m = origin.alt_m - down_m`` for the two autopilot projections (they treat the vertical
as flat too); exact for ``wgs84``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Projection = Literal["ardupilot", "px4", "wgs84"]

LATLON_TO_M = 0.011131884502145034  # ArduPilot LOCATION_SCALING_FACTOR, metres per 1e-7 degree
PX4_EARTH_RADIUS_M = 6_371_000.0
WGS84_A = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Origin:
    """The local frame's origin (the autopilot's EKF origin) and the projection tied to it.

    Attributes
    ----------
    lat_deg, lon_deg : float
        WGS 84 latitude / longitude of the origin, degrees.
    alt_m : float
        Altitude of the origin, metres above mean sea level (AMSL).
    projection : {"ardupilot", "px4", "wgs84"}
        How local north/east offsets become latitude/longitude.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float
    projection: Projection = "wgs84"


def _longitude_scale(lat_deg: FloatArray) -> FloatArray:
    scale = np.cos(np.radians(lat_deg))
    return np.maximum(scale, 0.01)


def ned_to_geodetic(
    north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike, origin: Origin
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Convert local NED offsets (m) about ``origin`` to (lat_deg, lon_deg, alt_m AMSL)."""
    n = np.asarray(north_m, dtype=np.float64)
    e = np.asarray(east_m, dtype=np.float64)
    d = np.asarray(down_m, dtype=np.float64)
    n, e, d = np.broadcast_arrays(n, e, d)
    if origin.projection == "ardupilot":
        dlat = n / LATLON_TO_M * 1e-7
        lat = origin.lat_deg + dlat
        lon = origin.lon_deg + e / LATLON_TO_M * 1e-7 / _longitude_scale(
            np.asarray(origin.lat_deg + dlat / 2.0)
        )
        return lat, _wrap_lon(lon), origin.alt_m - d
    if origin.projection == "px4":
        lat0 = np.radians(origin.lat_deg)
        lon0 = np.radians(origin.lon_deg)
        x = n / PX4_EARTH_RADIUS_M
        y = e / PX4_EARTH_RADIUS_M
        c = np.hypot(x, y)
        sin_c = np.sin(c)
        cos_c = np.cos(c)
        with np.errstate(invalid="ignore", divide="ignore"):
            lat = np.where(
                c > 0,
                np.arcsin(np.clip(cos_c * np.sin(lat0) + x * sin_c * np.cos(lat0) / c, -1, 1)),
                lat0,
            )
            lon = np.where(
                c > 0,
                lon0
                + np.arctan2(y * sin_c, c * np.cos(lat0) * cos_c - x * np.sin(lat0) * sin_c),
                lon0,
            )
        return np.degrees(lat), _wrap_lon(np.degrees(lon)), origin.alt_m - d
    if origin.projection == "wgs84":
        return _ned_to_geodetic_wgs84(n, e, d, origin)
    raise ValueError(f"unknown projection {origin.projection!r}")


def geodetic_to_ned(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, origin: Origin
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Convert (lat_deg, lon_deg, alt_m AMSL) to local NED metres about ``origin``."""
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    alt = np.asarray(alt_m, dtype=np.float64)
    lat, lon, alt = np.broadcast_arrays(lat, lon, alt)
    dlon = _wrap_lon(lon - origin.lon_deg)
    if origin.projection == "ardupilot":
        n = (lat - origin.lat_deg) * 1e7 * LATLON_TO_M
        e = dlon * 1e7 * LATLON_TO_M * _longitude_scale((lat + origin.lat_deg) / 2.0)
        return n, e, origin.alt_m - alt
    if origin.projection == "px4":
        lat0 = np.radians(origin.lat_deg)
        la = np.radians(lat)
        dl = np.radians(dlon)
        cos_dl = np.cos(dl)
        arg = np.clip(np.sin(lat0) * np.sin(la) + np.cos(lat0) * np.cos(la) * cos_dl, -1.0, 1.0)
        c = np.arccos(arg)
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(np.abs(c) > 1e-12, c / np.sin(c), 1.0)
        n = k * (np.cos(lat0) * np.sin(la) - np.sin(lat0) * np.cos(la) * cos_dl) * PX4_EARTH_RADIUS_M
        e = k * np.cos(la) * np.sin(dl) * PX4_EARTH_RADIUS_M
        return n, e, origin.alt_m - alt
    if origin.projection == "wgs84":
        return _geodetic_to_ned_wgs84(lat, lon, alt, origin)
    raise ValueError(f"unknown projection {origin.projection!r}")


def _wrap_lon(lon: FloatArray) -> FloatArray:
    return (np.asarray(lon) + 180.0) % 360.0 - 180.0


def geodetic_to_ecef(
    lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """WGS 84 geodetic (h = ellipsoidal height; we use AMSL as an approximation) to ECEF metres."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(h_m, dtype=np.float64)
    sin_lat = np.sin(lat)
    nrad = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    x = (nrad + h) * np.cos(lat) * np.cos(lon)
    y = (nrad + h) * np.cos(lat) * np.sin(lon)
    z = (nrad * (1.0 - WGS84_E2) + h) * sin_lat
    return x, y, z


def ecef_to_geodetic(
    x: ArrayLike, y: ArrayLike, z: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ECEF metres to WGS 84 geodetic (degrees, metres), iterative (sub-millimetre in 5 steps)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    h = np.zeros_like(p)
    for _ in range(6):
        sin_lat = np.sin(lat)
        nrad = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
        h = p / np.cos(lat) - nrad
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * nrad / (nrad + h)))
    return np.degrees(lat), np.degrees(lon), h


def _rot_ecef_to_ned(lat0: float, lon0: float) -> FloatArray:
    sl, cl = np.sin(lat0), np.cos(lat0)
    so, co = np.sin(lon0), np.cos(lon0)
    return np.array(
        [
            [-sl * co, -sl * so, cl],
            [-so, co, 0.0],
            [-cl * co, -cl * so, -sl],
        ]
    )


def _ned_to_geodetic_wgs84(
    n: FloatArray, e: FloatArray, d: FloatArray, origin: Origin
) -> tuple[FloatArray, FloatArray, FloatArray]:
    x0, y0, z0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    r = _rot_ecef_to_ned(np.radians(origin.lat_deg), np.radians(origin.lon_deg))
    ned = np.stack([n, e, d], axis=-1)
    ecef = ned @ r  # r.T applied to column vectors
    lat, lon, h = ecef_to_geodetic(ecef[..., 0] + x0, ecef[..., 1] + y0, ecef[..., 2] + z0)
    return lat, lon, h


def _geodetic_to_ned_wgs84(
    lat: FloatArray, lon: FloatArray, alt: FloatArray, origin: Origin
) -> tuple[FloatArray, FloatArray, FloatArray]:
    x0, y0, z0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    x, y, z = geodetic_to_ecef(lat, lon, alt)
    r = _rot_ecef_to_ned(np.radians(origin.lat_deg), np.radians(origin.lon_deg))
    d = np.stack([x - x0, y - y0, z - z0], axis=-1)
    ned = d @ r.T
    return ned[..., 0], ned[..., 1], ned[..., 2]


def metres_per_degree(lat_deg: float) -> tuple[float, float]:
    """Approximate (m per degree latitude, m per degree longitude) on WGS 84 at ``lat_deg``."""
    lat = np.radians(lat_deg)
    s2 = np.sin(lat) ** 2
    m_lat = np.pi / 180.0 * WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    m_lon = np.pi / 180.0 * WGS84_A * np.cos(lat) / np.sqrt(1 - WGS84_E2 * s2)
    return float(m_lat), float(m_lon)
