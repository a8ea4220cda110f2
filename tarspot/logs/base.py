"""Shared pieces of the log readers and writers: errors, time scales, rotations, quiet I/O, packing."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import os
import sys
import tempfile
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import FormatError, MissingDataError
from tarspot.flight import Flight, FlightMeta
from tarspot.geo.earth import Origin, geodetic_to_ned

log = logging.getLogger("tarspot.logs")

GPS_EPOCH_UNIX_S = 315_964_800.0  # 1980-01-06T00:00:00Z
SECONDS_PER_WEEK = 604_800.0

#: (first UTC Unix second, GPS - UTC in s) - the leap seconds since the GPS epoch.
_LEAP_TABLE = (
    (362_793_600, 1),  # 1981-07-01
    (394_329_600, 2),
    (425_865_600, 3),
    (489_024_000, 4),
    (567_993_600, 5),
    (631_152_000, 6),
    (662_688_000, 7),
    (709_948_800, 8),
    (741_484_800, 9),
    (773_020_800, 10),
    (820_454_400, 11),
    (867_715_200, 12),
    (915_148_800, 13),
    (1_136_073_600, 14),  # 2006-01-01
    (1_230_768_000, 15),  # 2009-01-01
    (1_341_100_800, 16),  # 2012-07-01
    (1_435_708_800, 17),  # 2015-07-01
    (1_483_228_800, 18),  # 2017-01-01 (still current)
)


class NoPositionError(FormatError, MissingDataError):
    """The file is a readable log but holds no position of any kind (local, global or GPS)."""


def gps_leap_seconds(gps_unix_s: np.ndarray) -> np.ndarray:
    """GPS - UTC (s) for times given on the GPS scale but counted from the Unix epoch."""
    t = np.asarray(gps_unix_s, dtype=np.float64)
    out = np.zeros(t.shape)
    for start, leap in _LEAP_TABLE:
        out = np.where(t >= start + leap, float(leap), out)
    return out


def gps_to_utc(week: Any, ms_of_week: Any) -> np.ndarray:
    """GPS week + milliseconds of week -> UTC Unix seconds (leap seconds removed).

    Week 0 (no time lock) gives NaN.
    """
    wk = np.asarray(week, dtype=np.float64)
    ms = np.asarray(ms_of_week, dtype=np.float64)
    gps = GPS_EPOCH_UNIX_S + wk * SECONDS_PER_WEEK + ms * 1e-3
    utc = gps - gps_leap_seconds(gps)
    return np.where((wk > 0) & np.isfinite(ms), utc, np.nan)


def utc_to_gps(utc_s: Any) -> tuple[np.ndarray, np.ndarray]:
    """UTC Unix seconds -> (GPS week, milliseconds of week), both float64 (NaN in -> 0, 0)."""
    utc = np.asarray(utc_s, dtype=np.float64)
    ok = np.isfinite(utc)
    u = np.where(ok, utc, GPS_EPOCH_UNIX_S)
    # the leap count at the GPS instant equals the count at the UTC instant except within the
    # leap second itself; evaluate on UTC + the current count.
    leap = gps_leap_seconds(u + 18.0)
    gps = u + leap - GPS_EPOCH_UNIX_S
    week = np.floor(gps / SECONDS_PER_WEEK)
    ms = np.round((gps - week * SECONDS_PER_WEEK) * 1e3)
    carry = ms >= SECONDS_PER_WEEK * 1e3
    week = np.where(carry, week + 1, week)
    ms = np.where(carry, ms - SECONDS_PER_WEEK * 1e3, ms)
    return np.where(ok, week, 0.0), np.where(ok, ms, 0.0)


# ---------------------------------------------------------------------- rotations
def quat_to_euler(
    w: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hamilton quaternion (w, x, y, z; body -> world) to ZYX Euler (roll, pitch, yaw) radians."""
    w, x, y, z = (np.asarray(a, dtype=np.float64) for a in (w, x, y, z))
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_to_quat(
    roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler (radians) to a Hamilton quaternion (w, x, y, z), body -> world."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return w, x, y, z


def wrap_pi(a: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def interp_to(
    t: np.ndarray, ts: np.ndarray, v: np.ndarray, *, circular: bool = False
) -> np.ndarray:
    """Values of the series (ts, v) at times t: exact samples where t hits one, else linear
    between the two neighbours (on the circle if ``circular``); NaN outside the series and where
    a neighbour is NaN (NaN means "not controlled / not logged", never filled in)."""
    t = np.asarray(t, dtype=np.float64)
    ts = np.asarray(ts, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    out = np.full(len(t), np.nan)
    if len(ts) == 0 or len(t) == 0:
        return out
    if len(ts) == len(t) and np.array_equal(ts, t):
        return v.copy()
    keep = np.isfinite(ts)
    ts, v = ts[keep], v[keep]
    if len(ts) == 0:
        return out
    if not np.all(ts[1:] >= ts[:-1]):
        order = np.argsort(ts, kind="stable")
        ts, v = ts[order], v[order]
    i = np.searchsorted(ts, t, side="left")
    ic = np.clip(i, 0, len(ts) - 1)
    inside = (t >= ts[0]) & (t <= ts[-1])
    exact = inside & (ts[ic] == t)
    out[exact] = v[ic[exact]]
    between = inside & ~exact
    if between.any():
        hi = i[between]
        lo = hi - 1
        frac = (t[between] - ts[lo]) / (ts[hi] - ts[lo])
        if circular:
            out[between] = wrap_pi(v[lo] + frac * wrap_pi(v[hi] - v[lo]))
        else:
            out[between] = v[lo] + frac * (v[hi] - v[lo])
    return out


# ---------------------------------------------------------------------- quiet third parties
_QUIET_LOCK = threading.Lock()


@contextlib.contextmanager
def quiet_stdio() -> Iterator[io.StringIO]:
    """Capture what third-party readers print (pymavlink, its C indexer, pyulog).

    ``--json`` output must stay clean, so both the Python streams and the process file
    descriptors 1 and 2 are redirected for the duration (pymavlink's ``dfindexer`` extension
    writes "bad header" lines straight to fd 2). The captured text is yielded and logged at
    DEBUG level. Held under a lock: descriptors are process-wide. Do not report progress from
    inside the block (it would be captured too).
    """
    buf = io.StringIO()
    with _QUIET_LOCK:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (AttributeError, OSError, ValueError):
                pass
        saved: list[tuple[int, int]] = []
        tmp = tempfile.TemporaryFile()
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(tmp.fileno(), fd)
                except OSError:
                    pass
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
                yield buf
        finally:
            for fd, dup in saved:
                os.dup2(dup, fd)
                os.close(dup)
            tmp.seek(0)
            raw = tmp.read().decode("utf-8", "replace")
            tmp.close()
            if raw:
                buf.write(raw)
            text = buf.getvalue().strip()
            if text:
                log.debug("third-party reader said: %s", text[:2000])


# ---------------------------------------------------------------------- building frames
def frame(t_s: np.ndarray, **cols: Any) -> pd.DataFrame:
    """A stream DataFrame: ``t_s`` plus float64 columns (scalars broadcast)."""
    t = np.asarray(t_s, dtype=np.float64)
    data: dict[str, np.ndarray] = {"t_s": t}
    for k, v in cols.items():
        a = np.asarray(v, dtype=np.float64)
        data[k] = np.broadcast_to(a, t.shape).copy() if a.shape != t.shape else a
    return pd.DataFrame(data)


def col(df: pd.DataFrame, name: str, default: float = np.nan) -> np.ndarray:
    """Column ``name`` of ``df`` as float64 (``default`` when absent)."""
    if name in df.columns:
        return pd.to_numeric(df[name], errors="coerce").to_numpy(np.float64)
    return np.full(len(df), default)


def actuator_columns(df: pd.DataFrame) -> list[str]:
    """The ``m1 .. mN`` columns of an actuator stream, in motor order."""
    ms = [c for c in df.columns if c.startswith("m") and c[1:].isdigit()]
    return sorted(ms, key=lambda c: int(c[1:]))


def interleave(blocks: Sequence[tuple[np.ndarray, np.ndarray]], *, prefix: bytes = b"") -> bytes:
    """Merge fixed-size binary records of several message types into one time-ordered buffer.

    Parameters
    ----------
    blocks : sequence of (records, times)
        ``records`` is an (N, L) uint8 array of complete messages (header included), ``times``
        an (N,) array used for ordering (stable: ties keep block order, then record order).
    prefix : bytes
        Written first (definitions, headers).
    """
    blocks = [(r, t) for r, t in blocks if len(r)]
    if not blocks:
        return prefix
    times = np.concatenate([np.asarray(t, dtype=np.float64) for _, t in blocks])
    sizes = np.concatenate([np.full(len(r), r.shape[1], dtype=np.int64) for r, _ in blocks])
    which = np.concatenate([np.full(len(r), i, dtype=np.int64) for i, (r, _) in enumerate(blocks)])
    order = np.lexsort((np.arange(len(times)), which, times))
    # position (in the merged output) of every record
    out_off = np.empty(len(times), dtype=np.int64)
    sorted_sizes = sizes[order]
    starts = np.concatenate([[0], np.cumsum(sorted_sizes)[:-1]]) + len(prefix)
    out_off[order] = starts
    total = len(prefix) + int(sizes.sum())
    out = np.empty(total, dtype=np.uint8)
    out[: len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
    first = 0
    chunk = 1 << 16
    for recs, _ in blocks:
        n, width = recs.shape
        offs = out_off[first : first + n]
        ar = np.arange(width, dtype=np.int64)
        for s in range(0, n, chunk):
            idx = offs[s : s + chunk, None] + ar
            out[idx] = recs[s : s + chunk]
        first += n
    return out.tobytes()


def records_from_struct(header: bytes, arr: np.ndarray) -> np.ndarray:
    """(N, len(header) + itemsize) uint8 records: a constant header then each packed row."""
    n = len(arr)
    h = np.frombuffer(header, dtype=np.uint8)
    out = np.empty((n, len(h) + arr.dtype.itemsize), dtype=np.uint8)
    out[:, : len(h)] = h
    out[:, len(h) :] = np.ascontiguousarray(arr).view(np.uint8).reshape(n, arr.dtype.itemsize)
    return out


def to_int(values: np.ndarray, dtype: Any, *, scale: float = 1.0) -> np.ndarray:
    """Scale, round and clip floats into an integer dtype; NaN becomes 0."""
    info = np.iinfo(dtype)
    v = np.asarray(values, dtype=np.float64) * scale
    v = np.where(np.isfinite(v), np.round(v), 0.0)
    return np.clip(v, info.min, info.max).astype(dtype)


def gather_struct(buf: np.ndarray, offsets: np.ndarray, start: int, dtype: np.dtype) -> np.ndarray:
    """Records of ``dtype`` read at ``buf[offsets + start]`` (one numpy gather, no Python loop).

    The buffer is viewed as an array of ``dtype`` items starting at *every* byte (stride 1), so
    fancy indexing with the message offsets copies each record in one go.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    dtype = np.dtype(dtype)
    n = len(buf) - start - dtype.itemsize + 1
    if len(offsets) == 0 or n <= 0:
        return np.zeros(0, dtype=dtype)
    if offsets.min() < 0 or offsets.max() >= n:
        raise IndexError("record beyond the end of the buffer")
    view = np.ndarray(shape=(n,), dtype=dtype, buffer=buf, offset=start, strides=(1,))
    return view[offsets]


def gather_rows(buf: np.ndarray, offsets: np.ndarray, start: int, width: int) -> np.ndarray:
    """(N, width) uint8 rows ``buf[offsets + start : offsets + start + width]``."""
    recs = gather_struct(buf, offsets, start, np.dtype((np.void, width)))
    return recs.view(np.uint8).reshape(len(recs), width)


def finish_flight(
    streams: dict[str, pd.DataFrame],
    *,
    origin: Origin | None,
    meta: FlightMeta,
    controls_unit: str,
    path: Path,
    utc_offset_s: float | None = None,
) -> Flight:
    """Build the Flight, deriving local position from GPS/global when the log has none.

    A stream whose every value column is NaN (e.g. RATE outputs of a log without controls) holds
    no data: it is left empty rather than reported with a rate and a count.
    """
    for name in list(streams):
        df = streams[name]
        cols = [c for c in df.columns if c != "t_s"]
        if len(df) and cols and not np.isfinite(df[cols].to_numpy(np.float64)).any():
            del streams[name]
    pos = streams.get("position")
    if pos is None or len(pos) == 0 or not np.isfinite(pos[["north_m", "east_m"]].to_numpy()).any():
        source = None
        for name in ("global_position", "gps"):
            g = streams.get(name)
            if g is not None and len(g) and np.isfinite(g["lat_deg"].to_numpy(np.float64)).any():
                source = name
                break
        if source is None:
            found = sorted(k for k, v in streams.items() if v is not None and len(v))
            what = ", ".join(found) if found else "no usable streams"
            raise NoPositionError(
                f"{path}: log has no position (no local position, global position or GPS fix); found: {what}"
            )
        g = streams[source]
        ok = np.isfinite(g["lat_deg"].to_numpy(np.float64)) & np.isfinite(
            g["lon_deg"].to_numpy(np.float64)
        )
        if origin is None:
            i = int(np.flatnonzero(ok)[0])
            alt0 = float(g["alt_m"].iloc[i]) if np.isfinite(g["alt_m"].iloc[i]) else 0.0
            origin = Origin(float(g["lat_deg"].iloc[i]), float(g["lon_deg"].iloc[i]), alt0, "wgs84")
        gg = g[ok]
        n, e, d = geodetic_to_ned(
            gg["lat_deg"], gg["lon_deg"], gg["alt_m"].fillna(origin.alt_m), origin
        )
        streams["position"] = frame(gg["t_s"].to_numpy(), north_m=n, east_m=e, down_m=d)
        meta = dataclasses.replace(
            meta,
            warnings=(
                *meta.warnings,
                f"no local position: derived from {source} about {origin.projection} origin",
            ),
        )
    try:
        return Flight.build(
            origin=origin,
            meta=meta,
            controls_unit=controls_unit,
            utc_offset_s=utc_offset_s,
            **streams,  # type: ignore[arg-type]
        )
    except ValueError as e:  # pragma: no cover - schema problems are bugs, but name the file
        raise FormatError(f"{path}: {e}") from e
