"""The ``Flight`` model: every log format, real or simulated, becomes one of these.

A :class:`Flight` holds typed streams at their native rates (never silently resampled). Each stream
is a :class:`pandas.DataFrame` with a float64 ``t_s`` column (seconds on the log's own clock,
strictly increasing after reading) and the columns listed in :data:`SCHEMAS`. Column names end in
their unit. Angles are radians; lat/lon degrees WGS 84; altitudes metres AMSL unless named ``rel``.

Streams (any may be empty; a reader fills what its log has):

=================  ==========================================================================
``position``       local NED about the EKF origin: ``north_m, east_m, down_m``
``velocity``       NED velocity: ``vn_m_s, ve_m_s, vd_m_s``
``global_position`` fused global estimate: ``lat_deg, lon_deg, alt_m`` (AMSL), ``rel_alt_m``
                   (above home / take-off, NaN when unknown)
``attitude``       ``roll_rad, pitch_rad, yaw_rad`` (ZYX Euler, body FRD -> NED; yaw clockwise
                   from north)
``rates``          body angular rates ``p_rad_s, q_rad_s, r_rad_s`` (roll, pitch, yaw; FRD)
``imu``            raw gyro ``gx_rad_s, gy_rad_s, gz_rad_s`` and accelerometer
                   ``ax_m_s2, ay_m_s2, az_m_s2`` (NaN when not logged), body FRD
``gps``            fixes: ``lat_deg, lon_deg, alt_m, fix_type`` (0 none, 2 2D, 3 3D, >3 DGPS/RTK),
                   ``satellites, hdop, speed_m_s, utc_s`` (Unix seconds UTC of the fix, NaN
                   without a time lock)
``setpoints``      position setpoint, local NED: ``north_m, east_m, down_m, yaw_rad``
                   (NaN = that axis not controlled)
``controls``       control outputs: ``roll, pitch, yaw, thrust`` in :attr:`Flight.controls_unit`
``actuators``      per-motor outputs ``m1 .. mN`` normalised 0..1 (N varies)
``triggers``       camera trigger / capture events: ``seq, lat_deg, lon_deg, alt_m, utc_s``
=================  ==========================================================================
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from tarspot.geo.earth import Origin, geodetic_to_ned, ned_to_geodetic

SCHEMAS: dict[str, tuple[str, ...]] = {
    "position": ("north_m", "east_m", "down_m"),
    "velocity": ("vn_m_s", "ve_m_s", "vd_m_s"),
    "global_position": ("lat_deg", "lon_deg", "alt_m", "rel_alt_m"),
    "attitude": ("roll_rad", "pitch_rad", "yaw_rad"),
    "rates": ("p_rad_s", "q_rad_s", "r_rad_s"),
    "imu": ("gx_rad_s", "gy_rad_s", "gz_rad_s", "ax_m_s2", "ay_m_s2", "az_m_s2"),
    "gps": (
        "lat_deg",
        "lon_deg",
        "alt_m",
        "fix_type",
        "satellites",
        "hdop",
        "speed_m_s",
        "utc_s",
    ),
    "setpoints": ("north_m", "east_m", "down_m", "yaw_rad"),
    "controls": ("roll", "pitch", "yaw", "thrust"),
    "actuators": (),  # m1..mN, variable
    "triggers": ("seq", "lat_deg", "lon_deg", "alt_m", "utc_s"),
}
"""Required columns per stream (besides ``t_s``). Extra columns are allowed and kept."""

STREAMS: tuple[str, ...] = tuple(SCHEMAS)

#: Columns interpolated on the circle (wrapped angles).
CIRCULAR_COLUMNS = frozenset({"yaw_rad"})

#: Integer-like columns: ``at`` returns the nearest-previous sample, not an interpolation.
STEP_COLUMNS = frozenset({"fix_type", "satellites", "seq"})


def empty_stream(name: str, extra: Sequence[str] = ()) -> pd.DataFrame:
    """An empty DataFrame with the stream's columns (all float64)."""
    cols = ("t_s", *SCHEMAS[name], *extra)
    return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in cols})


@dataclass(frozen=True)
class FlightMeta:
    """Where a flight came from and what the reader noticed.

    Attributes
    ----------
    format : str
        ``"ulog"``, ``"dataflash-bin"``, ``"dataflash-text"``, ``"mcap"``, ``"csv"``.
    autopilot : str
        ``"px4"``, ``"ardupilot"`` or ``"unknown"``.
    vehicle, firmware : str
        Free text as logged (e.g. ``"ArduCopter V4.5.7"``), ``""`` when absent.
    source : str
        Path of the file read (``""`` for flights built in memory).
    warnings : tuple of str
        Human-readable notes (truncation, dropped samples, renamed fields...).
    n_messages : int
        Messages decoded.
    truncated : bool
        True when the file ended mid-message (a valid prefix was read).
    bytes_read, bytes_total : int
        How much of the file was usable.
    dropped : dict
        Per-stream count of samples dropped (NaN, duplicate or non-monotonic timestamps).
    extra : dict
        Format-specific details (parameters, message counts...). Plain JSON-able values only.
    """

    format: str = "unknown"
    autopilot: str = "unknown"
    vehicle: str = ""
    firmware: str = ""
    source: str = ""
    warnings: tuple[str, ...] = ()
    n_messages: int = 0
    truncated: bool = False
    bytes_read: int = 0
    bytes_total: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Flight:
    """One flight log, normalised. Build with :meth:`Flight.build` (which validates and cleans)."""

    position: pd.DataFrame
    velocity: pd.DataFrame
    global_position: pd.DataFrame
    attitude: pd.DataFrame
    rates: pd.DataFrame
    imu: pd.DataFrame
    gps: pd.DataFrame
    setpoints: pd.DataFrame
    controls: pd.DataFrame
    actuators: pd.DataFrame
    triggers: pd.DataFrame
    origin: Origin | None = None
    utc_offset_s: float | None = None
    controls_unit: str = ""
    meta: FlightMeta = field(default_factory=FlightMeta)

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(
        cls,
        *,
        origin: Origin | None = None,
        utc_offset_s: float | None = None,
        controls_unit: str = "",
        meta: FlightMeta | None = None,
        derive_utc: bool = True,
        **streams: pd.DataFrame | None,
    ) -> Flight:
        """Validate and clean streams, derive ``utc_offset_s`` from GPS if not given.

        Cleaning (counted in ``meta.dropped``): rows with non-finite ``t_s`` are dropped, rows are
        sorted by time, and duplicated timestamps keep their first sample.
        """
        unknown = set(streams) - set(STREAMS)
        if unknown:
            raise ValueError(f"unknown streams: {sorted(unknown)}")
        meta = meta or FlightMeta()
        dropped = dict(meta.dropped)
        clean: dict[str, pd.DataFrame] = {}
        for name in STREAMS:
            df = streams.get(name)
            if df is None or len(df) == 0:
                clean[name] = empty_stream(name) if df is None else _with_columns(df, name)
                continue
            df, n_drop = _clean_stream(_with_columns(df, name))
            if n_drop:
                dropped[name] = dropped.get(name, 0) + n_drop
            clean[name] = df
        if utc_offset_s is None and derive_utc:
            utc_offset_s = estimate_utc_offset(clean["gps"])
        meta = dataclasses.replace(meta, dropped=dropped)
        return cls(
            origin=origin,
            utc_offset_s=utc_offset_s,
            controls_unit=controls_unit,
            meta=meta,
            **clean,
        )

    def replace(self, **changes: Any) -> Flight:
        """A copy with fields replaced (streams are not copied)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ queries
    def stream(self, name: str) -> pd.DataFrame:
        """The stream called ``name`` (see :data:`STREAMS`)."""
        if name not in SCHEMAS:
            raise KeyError(f"unknown stream {name!r}; streams: {', '.join(STREAMS)}")
        df: pd.DataFrame = getattr(self, name)
        return df

    def streams(self) -> dict[str, pd.DataFrame]:
        """All streams by name."""
        return {name: self.stream(name) for name in STREAMS}

    def has(self, name: str) -> bool:
        """True when stream ``name`` has at least one sample."""
        return len(self.stream(name)) > 0

    @property
    def time_span_s(self) -> tuple[float, float]:
        """(first, last) log time over all non-empty streams; (nan, nan) if none."""
        lo, hi = np.inf, -np.inf
        for df in self.streams().values():
            if len(df):
                lo = min(lo, float(df["t_s"].iloc[0]))
                hi = max(hi, float(df["t_s"].iloc[-1]))
        return (lo, hi) if lo <= hi else (float("nan"), float("nan"))

    @property
    def duration_s(self) -> float:
        lo, hi = self.time_span_s
        return hi - lo if lo == lo else 0.0

    def at(
        self, name: str, t_s: ArrayLike, *, columns: Sequence[str] | None = None
    ) -> pd.DataFrame:
        """Interpolate stream ``name`` at times ``t_s`` (log clock, s).

        Linear interpolation per column; ``yaw_rad`` (and any column in
        :data:`CIRCULAR_COLUMNS`) is interpolated on the circle and wrapped to (-pi, pi];
        integer-like columns take the previous sample. Times outside the stream's span give NaN.
        Returns a DataFrame with ``t_s`` and the interpolated columns, one row per requested time.
        """
        df = self.stream(name)
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        cols = list(columns) if columns is not None else [c for c in df.columns if c != "t_s"]
        out: dict[str, np.ndarray] = {"t_s": t}
        if len(df) == 0:
            for c in cols:
                out[c] = np.full(t.shape, np.nan)
            return pd.DataFrame(out)
        ts = df["t_s"].to_numpy(np.float64)
        inside = (t >= ts[0]) & (t <= ts[-1])
        for c in cols:
            v = pd.to_numeric(df[c], errors="coerce").to_numpy(np.float64)
            out[c] = _interp(t, ts, v, c) if len(ts) > 1 else np.where(t == ts[0], v[0], np.nan)
            out[c] = np.where(inside, out[c], np.nan)
        return pd.DataFrame(out)

    def nearest_dt(self, name: str, t_s: ArrayLike) -> np.ndarray:
        """Absolute time (s) from each ``t_s`` to the nearest sample of stream ``name``."""
        ts = self.stream(name)["t_s"].to_numpy(np.float64)
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        if len(ts) == 0:
            return np.full(t.shape, np.inf)
        i = np.clip(np.searchsorted(ts, t), 1, max(len(ts) - 1, 1))
        lo = np.abs(t - ts[i - 1])
        hi = np.abs(ts[np.minimum(i, len(ts) - 1)] - t)
        return np.minimum(lo, hi)

    # ------------------------------------------------------------------ geodesy
    def local_to_global(
        self, north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local NED (m) -> (lat_deg, lon_deg, alt_m AMSL) with the autopilot's own projection."""
        if self.origin is None:
            from tarspot.errors import MissingDataError

            raise MissingDataError("log has no EKF origin: cannot convert local NED to lat/lon")
        return ned_to_geodetic(north_m, east_m, down_m, self.origin)

    def global_to_local(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg, alt_m AMSL) -> local NED (m) with the autopilot's own projection."""
        if self.origin is None:
            from tarspot.errors import MissingDataError

            raise MissingDataError("log has no EKF origin: cannot convert lat/lon to local NED")
        return geodetic_to_ned(lat_deg, lon_deg, alt_m, self.origin)

    def utc_span(self) -> tuple[float, float] | None:
        """(first, last) UTC of the log (Unix s), or None without GPS time."""
        if self.utc_offset_s is None:
            return None
        lo, hi = self.time_span_s
        return lo + self.utc_offset_s, hi + self.utc_offset_s

    def summary(self) -> dict[str, Any]:
        """Plain-data description (what ``tarspot info`` prints)."""
        streams: dict[str, Any] = {}
        for name, df in self.streams().items():
            n = len(df)
            if n == 0:
                continue
            t = df["t_s"].to_numpy()
            span = float(t[-1] - t[0]) if n > 1 else 0.0
            streams[name] = {
                "count": n,
                "rate_hz": round((n - 1) / span, 3) if span > 0 else None,
                "start_s": round(float(t[0]), 6),
                "end_s": round(float(t[-1]), 6),
            }
        gps = self.gps
        gps_q: dict[str, Any] = {}
        if len(gps):
            fix = gps["fix_type"].to_numpy(np.float64)
            good = fix >= 3
            utc = pd.to_numeric(gps["utc_s"], errors="coerce").to_numpy(np.float64)
            gps_q = {
                "fixes": int(len(gps)),
                "fix3d_fraction": round(float(np.mean(good)), 4),
                "time_locked_fraction": round(float(np.mean(np.isfinite(utc))), 4),
                "hdop_median": _nanround(_nanmedian(gps["hdop"].to_numpy(np.float64))),
                "satellites_median": _nanround(_nanmedian(gps["satellites"].to_numpy(np.float64))),
            }
        extent = None
        if len(self.position):
            p = self.position
            extent = {
                "north_m": round(float(p["north_m"].max() - p["north_m"].min()), 3),
                "east_m": round(float(p["east_m"].max() - p["east_m"].min()), 3),
                "down_m": round(float(p["down_m"].max() - p["down_m"].min()), 3),
            }
        lo, hi = self.time_span_s
        return {
            "format": self.meta.format,
            "autopilot": self.meta.autopilot,
            "vehicle": self.meta.vehicle,
            "firmware": self.meta.firmware,
            "source": self.meta.source,
            "start_s": None if lo != lo else round(lo, 6),
            "duration_s": round(self.duration_s, 3),
            "utc_offset_s": self.utc_offset_s,
            # "is not None": an offset of 0 is a log whose clock already is UTC (e.g. MCAP)
            "start_utc": (
                _iso_utc(lo + self.utc_offset_s)
                if self.utc_offset_s is not None and lo == lo
                else None
            ),
            "end_utc": (
                _iso_utc(hi + self.utc_offset_s)
                if self.utc_offset_s is not None and hi == hi
                else None
            ),
            "origin": dataclasses.asdict(self.origin) if self.origin else None,
            "streams": streams,
            "gps_quality": gps_q,
            "extent_m": extent,
            "has_setpoints": self.has("setpoints"),
            "has_triggers": self.has("triggers"),
            "controls_unit": self.controls_unit,
            "n_messages": self.meta.n_messages,
            "truncated": self.meta.truncated,
            "dropped": dict(self.meta.dropped),
            "warnings": list(self.meta.warnings),
            # which log messages / topics each stream came from (readers fill it)
            "sources": dict(self.meta.extra.get("sources", {}))
            if isinstance(self.meta.extra, dict)
            else {},
        }


# ---------------------------------------------------------------------- helpers
def estimate_utc_offset(gps: pd.DataFrame, *, min_fix: int = 3) -> float | None:
    """Robust ``UTC - log time`` (s) from GPS fixes: the median over fixes with a time lock.

    Fixes whose ``utc_s`` is missing, non-finite or implausible (before 2000), or whose fix type is
    below ``min_fix``, are ignored. Returns None when no fix qualifies.
    """
    if len(gps) == 0 or "utc_s" not in gps:
        return None
    utc = pd.to_numeric(gps["utc_s"], errors="coerce").to_numpy(np.float64)
    fix = pd.to_numeric(gps.get("fix_type", pd.Series(np.full(len(gps), 3.0))), errors="coerce")
    ok = np.isfinite(utc) & (utc > 946_684_800.0) & (fix.to_numpy(np.float64) >= min_fix)
    if not ok.any():
        return None
    return float(np.median(utc[ok] - gps["t_s"].to_numpy(np.float64)[ok]))


def _with_columns(df: pd.DataFrame, name: str) -> pd.DataFrame:
    missing = [c for c in ("t_s", *SCHEMAS[name]) if c not in df.columns]
    if missing:
        df = df.copy()
        for c in missing:
            if c == "t_s":
                raise ValueError(f"stream {name!r} has no t_s column")
            df[c] = np.nan
    return df


def _clean_stream(df: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    n0 = len(df)
    t = pd.to_numeric(df["t_s"], errors="coerce").astype(np.float64)
    df = df.assign(t_s=t)
    df = df[np.isfinite(t.to_numpy())]
    if not df["t_s"].is_monotonic_increasing:
        df = df.sort_values("t_s", kind="stable")
    df = df[~df["t_s"].duplicated(keep="first")]
    df = df.reset_index(drop=True)
    return df, n0 - len(df)


def _interp(t: np.ndarray, ts: np.ndarray, v: np.ndarray, col: str) -> np.ndarray:
    if col in STEP_COLUMNS:
        i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
        return v[i]
    finite = np.isfinite(v)
    if not finite.all():
        # NaN marks "not controlled"/"not logged": interpolate between finite samples but give
        # NaN where the nearest-previous sample is NaN.
        i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
        res = np.full(t.shape, np.nan)
        if finite.sum() >= 2:
            res = _interp(t, ts[finite], v[finite], col)
        elif finite.sum() == 1:
            res = np.full(t.shape, v[finite][0])
        return np.where(finite[i], res, np.nan)
    if col in CIRCULAR_COLUMNS:
        u = np.unwrap(v)
        r = np.interp(t, ts, u)
        return (r + np.pi) % (2 * np.pi) - np.pi
    return np.interp(t, ts, v)


def _nanmedian(a: np.ndarray) -> float:
    """Median of the finite values; NaN (and no RuntimeWarning) when there are none."""
    a = a[np.isfinite(a)]
    return float(np.median(a)) if len(a) else float("nan")


def _nanround(x: float, nd: int = 3) -> float | None:
    return None if not np.isfinite(x) else round(float(x), nd)


def _iso_utc(unix_s: float) -> str:
    # whole microseconds: float seconds near 1.7e9 carry ~1e-7 s of noise
    ts = pd.Timestamp(int(round(unix_s * 1e6)), unit="us", tz="UTC")
    return ts.isoformat().replace("+00:00", "Z")
