"""CSV flight logs: one wide table, a column per stream quantity (schema in docs/logs.md).

Columns are ``t_s`` (log clock, seconds) and ``<stream>.<column>`` (e.g. ``position.north_m``,
``gps.utc_s``, ``actuators.m3``) with the units of :data:`tarspot.flight.SCHEMAS`. Each stream's
samples are the rows where at least one of its columns is filled. Common unprefixed names
(``north_m``, ``lat_deg``, ``roll_deg``...) are accepted as aliases, and ``time_us``/``time_ms``
instead of ``t_s``. Lines starting with ``#`` carry optional JSON metadata (``# origin: {...}``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import FormatError, InputError
from tarspot.flight import SCHEMAS, STREAMS, Flight, FlightMeta
from tarspot.geo.earth import Origin
from tarspot.logs.base import finish_flight, log
from tarspot.progress import ProgressFn

MARKER = "tarspot-flight-csv"

#: time column -> factor to seconds
TIME_COLUMNS = {
    "t_s": 1.0,
    "time_s": 1.0,
    "timestamp_s": 1.0,
    "time_ms": 1e-3,
    "timestamp_ms": 1e-3,
    "time_us": 1e-6,
    "timestamp_us": 1e-6,
    "timestamp": 1e-6,
}

#: unprefixed alias -> (stream, column, factor)
ALIASES: dict[str, tuple[str, str, float]] = {
    "north_m": ("position", "north_m", 1.0),
    "east_m": ("position", "east_m", 1.0),
    "down_m": ("position", "down_m", 1.0),
    "x_m": ("position", "north_m", 1.0),
    "y_m": ("position", "east_m", 1.0),
    "z_m": ("position", "down_m", 1.0),
    "vn_m_s": ("velocity", "vn_m_s", 1.0),
    "ve_m_s": ("velocity", "ve_m_s", 1.0),
    "vd_m_s": ("velocity", "vd_m_s", 1.0),
    "lat_deg": ("global_position", "lat_deg", 1.0),
    "lon_deg": ("global_position", "lon_deg", 1.0),
    "alt_m": ("global_position", "alt_m", 1.0),
    "rel_alt_m": ("global_position", "rel_alt_m", 1.0),
    "roll_rad": ("attitude", "roll_rad", 1.0),
    "pitch_rad": ("attitude", "pitch_rad", 1.0),
    "yaw_rad": ("attitude", "yaw_rad", 1.0),
    "roll_deg": ("attitude", "roll_rad", np.pi / 180),
    "pitch_deg": ("attitude", "pitch_rad", np.pi / 180),
    "yaw_deg": ("attitude", "yaw_rad", np.pi / 180),
    "p_rad_s": ("rates", "p_rad_s", 1.0),
    "q_rad_s": ("rates", "q_rad_s", 1.0),
    "r_rad_s": ("rates", "r_rad_s", 1.0),
    "gx_rad_s": ("imu", "gx_rad_s", 1.0),
    "gy_rad_s": ("imu", "gy_rad_s", 1.0),
    "gz_rad_s": ("imu", "gz_rad_s", 1.0),
    "ax_m_s2": ("imu", "ax_m_s2", 1.0),
    "ay_m_s2": ("imu", "ay_m_s2", 1.0),
    "az_m_s2": ("imu", "az_m_s2", 1.0),
    "fix_type": ("gps", "fix_type", 1.0),
    "satellites": ("gps", "satellites", 1.0),
    "hdop": ("gps", "hdop", 1.0),
    "utc_s": ("gps", "utc_s", 1.0),
}


def looks_like_csv(head: str) -> bool:
    """True when the first non-comment line is a CSV header naming a time column."""
    for line in head.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cols = [c.strip().strip('"').lower() for c in s.split(",")]
        return len(cols) >= 2 and any(c in TIME_COLUMNS for c in cols)
    return False


def _read_comments(path: Path) -> dict[str, Any]:
    meta: dict[str, Any] = {}
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            m = re.match(r"#\s*([A-Za-z_]+)\s*:\s*(.*)$", line.rstrip("\r\n"))
            if m:
                try:
                    meta[m.group(1)] = json.loads(m.group(2))
                except ValueError:
                    meta[m.group(1)] = m.group(2).strip()
    return meta


def read_csv(path: Path, *, progress: ProgressFn | None = None) -> Flight:
    """Read a CSV flight log (see the module docstring for the columns)."""
    meta_in = _read_comments(path)
    warnings: list[str] = []
    size = path.stat().st_size
    try:
        df = pd.read_csv(
            path, comment="#", skipinitialspace=True, on_bad_lines="warn", low_memory=False
        )
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as e:
        raise FormatError(f"{path}: unreadable CSV ({type(e).__name__}: {e})") from e
    df.columns = [str(c).strip() for c in df.columns]
    lower = {c.lower(): c for c in df.columns}
    tcol = next((lower[c] for c in TIME_COLUMNS if c in lower), None)
    if tcol is None:
        raise FormatError(
            f"{path}: CSV has no time column (one of {', '.join(TIME_COLUMNS)}); columns: {', '.join(df.columns[:12])}"
        )
    t = pd.to_numeric(df[tcol], errors="coerce").to_numpy(np.float64) * TIME_COLUMNS[tcol.lower()]
    # a file cut mid-line leaves a short last row: drop it and say so
    truncated = False
    bytes_read = size
    with open(path, "rb") as fh:
        fh.seek(max(0, size - 1))
        if size and fh.read(1) not in (b"\n", b"\r"):
            truncated = len(df) > 0
            fh.seek(max(0, size - 65536))
            tail = fh.read()
            bytes_read = size - len(tail) + tail.rfind(b"\n") + 1 if b"\n" in tail else 0
    n_rows = len(df)
    if truncated:
        df = df.iloc[:-1]
        t = t[:-1]
        warnings.append(
            f"file ends mid-line (cut log?): read {bytes_read} of {size} bytes; "
            f"dropped the incomplete last of {n_rows} rows"
        )
    columns: dict[str, dict[str, np.ndarray]] = {}
    unknown: list[str] = []
    for c in df.columns:
        if c == tcol:
            continue
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(np.float64)
        if "." in c:
            stream, name = c.split(".", 1)
            if stream in SCHEMAS:
                columns.setdefault(stream, {})[name] = v
                continue
        key = c.lower()
        if key in ALIASES:
            stream, name, factor = ALIASES[key]
            columns.setdefault(stream, {})[name] = v * factor
        elif re.fullmatch(r"m\d+", key):
            columns.setdefault("actuators", {})[key] = v
        else:
            unknown.append(c)
    if unknown:
        warnings.append(f"ignored {len(unknown)} unknown column(s): {', '.join(unknown[:8])}")
    streams: dict[str, pd.DataFrame] = {}
    for stream, cols in columns.items():
        block = pd.DataFrame(cols)
        rows = block.notna().any(axis=1).to_numpy()
        s = block[rows].reset_index(drop=True)
        s.insert(0, "t_s", t[rows])
        streams[stream] = s
    origin = None
    o = meta_in.get("origin")
    if isinstance(o, dict):
        try:
            origin = Origin(
                float(o["lat_deg"]),
                float(o["lon_deg"]),
                float(o.get("alt_m", 0.0)),
                o.get("projection", "wgs84"),
            )
        except (KeyError, TypeError, ValueError):
            warnings.append("unreadable '# origin:' line ignored")
    m_any = meta_in.get("meta")
    m: dict[str, Any] = m_any if isinstance(m_any, dict) else {}
    utc = m.get("utc_offset_s")
    if "utc_offset_s" in meta_in:
        utc = meta_in["utc_offset_s"]
    if utc is not None:
        try:
            utc = float(utc)
        except (TypeError, ValueError):
            utc = None
    meta = FlightMeta(
        format="csv",
        autopilot=str(m.get("autopilot", "unknown")),
        vehicle=str(m.get("vehicle", "")),
        firmware=str(m.get("firmware", "")),
        source=str(path),
        warnings=tuple(warnings),
        n_messages=int(len(df)),
        truncated=truncated,
        bytes_read=bytes_read,
        bytes_total=size,
        extra={
            "params": dict(m.get("params", {})) if isinstance(m.get("params"), dict) else {},
            "columns": list(df.columns),
        },
    )
    cu = str(m.get("controls_unit", "normalised" if "controls" in streams else ""))
    flight = finish_flight(
        streams, origin=origin, meta=meta, controls_unit=cu, path=path, utc_offset_s=utc
    )
    for w in flight.meta.warnings:
        log.warning("%s: %s", path.name, w)
    return flight


def encode_csv(flight: Flight) -> str:
    """The CSV text for ``flight``: rows at the union of all stream timestamps."""
    ts = [flight.stream(s)["t_s"].to_numpy() for s in STREAMS if flight.has(s)]
    if not ts:
        raise InputError("flight has no samples to write")
    t = np.unique(np.concatenate(ts))
    data: dict[str, np.ndarray] = {"t_s": t}
    for s in STREAMS:
        df = flight.stream(s)
        if len(df) == 0:
            continue
        idx = np.searchsorted(t, df["t_s"].to_numpy())
        for c in df.columns:
            if c == "t_s" or not pd.api.types.is_numeric_dtype(df[c]):
                continue
            v = np.full(len(t), np.nan)
            v[idx] = df[c].to_numpy(np.float64)
            data[f"{s}.{c}"] = v
    out = pd.DataFrame(data)
    m = flight.meta
    o = flight.origin
    meta = {
        "autopilot": m.autopilot,
        "vehicle": m.vehicle,
        "firmware": m.firmware,
        "controls_unit": flight.controls_unit,
        "utc_offset_s": flight.utc_offset_s,
        "params": {
            str(k): v
            for k, v in dict(m.extra.get("params", {})).items()
            if isinstance(v, (int, float))
        }
        if isinstance(m.extra, dict)
        else {},
    }
    head = [f"# {MARKER} 1 (columns: t_s and <stream>.<column>; see tarspot docs/logs.md)"]
    if o is not None:
        head.append(
            "# origin: "
            + json.dumps(
                {
                    "lat_deg": o.lat_deg,
                    "lon_deg": o.lon_deg,
                    "alt_m": o.alt_m,
                    "projection": o.projection,
                }
            )
        )
    head.append("# meta: " + json.dumps(meta))
    # repr() is the shortest exact float text; empty cells are NaN (2x faster than DataFrame.to_csv)
    cols = [
        [repr(x) if x == x else "" for x in out[c].to_numpy(np.float64).tolist()]
        for c in out.columns
    ]
    lines = [",".join(out.columns), *(",".join(r) for r in zip(*cols))]
    body = "\n".join(lines) + "\n"
    return "\n".join(head) + "\n" + body


def write_csv(flight: Flight, path: Path, *, overwrite: bool = True) -> Path:
    """Write ``flight`` as a tarspot CSV (atomically)."""
    from tarspot.atomic import write_text

    return write_text(path, encode_csv(flight), overwrite=overwrite)
