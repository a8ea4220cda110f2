"""MCAP: reader (foxglove JSON schemas, ROS 2 px4_msgs / sensor_msgs / geometry_msgs) and writer.

The writer emits foxglove well-known JSON schemas (``foxglove.LocationFix``, ``foxglove.PoseInFrame``,
``foxglove.FrameTransform``) that Foxglove's Map and 3D panels understand, plus one ``tarspot.<Stream>``
JSON channel per stream so that tarspot reads back exactly what was written. Files are read with
the streaming reader, so a file cut mid-chunk still yields every complete record before the cut.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import FormatError, InputError
from tarspot.flight import SCHEMAS, STREAMS, Flight, FlightMeta
from tarspot.geo.earth import Origin
from tarspot.logs.base import (
    euler_to_quat,
    finish_flight,
    frame,
    log,
    quat_to_euler,
)
from tarspot.progress import ProgressFn

MAGIC = b"\x89MCAP0\r\n"

# ---------------------------------------------------------------------- schemas
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
_VEC3 = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
}
_QUAT = {
    "type": "object",
    "properties": {
        "x": {"type": "number"},
        "y": {"type": "number"},
        "z": {"type": "number"},
        "w": {"type": "number"},
    },
}
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LocationFix": {
        "title": "foxglove.LocationFix",
        "description": "A navigation satellite fix for any Global Navigation Satellite System",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "latitude": {"type": "number"},
            "longitude": {"type": "number"},
            "altitude": {"type": "number"},
            "position_covariance": {
                "type": "array",
                "items": {"type": "number"},
                "minItems": 9,
                "maxItems": 9,
            },
            "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
        },
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
        },
    },
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform",
        "description": "A transform between two reference frames in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VEC3,
            "rotation": _QUAT,
        },
    },
}

LOCAL_FRAME = "local_enu"
BODY_FRAME = "base_link"

# ENU <-> NED swaps x/y and flips z; FLU <-> FRD flips y and z.
_P = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_D = np.diag([1.0, -1.0, -1.0])


def _quat_to_mat(w: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    n = np.sqrt(w * w + x * x + y * y + z * z)
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = w / n, x / n, y / n, z / n
    m = np.empty((len(w), 3, 3))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - w * z)
    m[:, 0, 2] = 2 * (x * z + w * y)
    m[:, 1, 0] = 2 * (x * y + w * z)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - w * x)
    m[:, 2, 0] = 2 * (x * z - w * y)
    m[:, 2, 1] = 2 * (y * z + w * x)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def _mat_to_euler(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    roll = np.arctan2(m[:, 2, 1], m[:, 2, 2])
    pitch = np.arcsin(np.clip(-m[:, 2, 0], -1, 1))
    yaw = np.arctan2(m[:, 1, 0], m[:, 0, 0])
    return roll, pitch, yaw


def _mat_to_quat(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    w = np.sqrt(np.maximum(0, 1 + tr)) / 2
    x = np.sqrt(np.maximum(0, 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2])) / 2
    y = np.sqrt(np.maximum(0, 1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2])) / 2
    z = np.sqrt(np.maximum(0, 1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2])) / 2
    x = np.copysign(x, m[:, 2, 1] - m[:, 1, 2])
    y = np.copysign(y, m[:, 0, 2] - m[:, 2, 0])
    z = np.copysign(z, m[:, 1, 0] - m[:, 0, 1])
    return w, x, y, z


def enu_flu_to_ned_frd(
    qw: np.ndarray, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ROS/foxglove orientation (FLU body in ENU world) -> (roll, pitch, yaw) of FRD body in NED."""
    r = _quat_to_mat(*(np.asarray(a, dtype=np.float64) for a in (qw, qx, qy, qz)))
    return _mat_to_euler(_P @ r @ _D)


def ned_frd_to_enu_flu(
    roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) of FRD body in NED -> quaternion (w, x, y, z) of FLU body in ENU."""
    r = _quat_to_mat(*euler_to_quat(roll, pitch, yaw))
    return _mat_to_quat(_P @ r @ _D)


# ====================================================================== writing
def _nums(a: np.ndarray) -> list[str]:
    """JSON number text for every value (shortest exact repr); NaN and infinities as null."""
    arr = np.asarray(a, dtype=np.float64)
    out = [repr(v) for v in arr.tolist()]
    for i in np.flatnonzero(~np.isfinite(arr)).tolist():
        out[i] = "null"
    return out


def _stamps(t_s: np.ndarray) -> tuple[list[int], list[str]]:
    ns = np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)
    sec, nsec = np.divmod(ns, 1_000_000_000)
    return ns.tolist(), [f'{{"sec":{s},"nsec":{n}}}' for s, n in zip(sec.tolist(), nsec.tolist())]


def _stream_schema(name: str, columns: list[str]) -> dict[str, Any]:
    return {
        "title": f"tarspot.{name}",
        "description": (
            f"A block of consecutive samples of the tarspot Flight stream '{name}' (columns as in "
            "tarspot.flight.SCHEMAS, one array per column, null = NaN)"
        ),
        "type": "object",
        "properties": {
            c: {"type": "array", "items": {"type": ["number", "null"]}} for c in columns
        },
        "required": ["t_s"],
    }


#: the tarspot channels hold blocks of at most this long / this many samples
BLOCK_S = 1.0
BLOCK_ROWS = 1000
#: with the tarspot channels present the foxglove visualisation topics are decimated to this
VIZ_RATE_HZ = 10.0


def _decimate(t: np.ndarray, rate_hz: float | None) -> np.ndarray:
    """Indices of the first sample in each 1/rate_hz interval (all indices when rate_hz is None)."""
    if rate_hz is None or len(t) == 0:
        return np.arange(len(t))
    k = np.floor(np.asarray(t) * rate_hz)
    return np.flatnonzero(np.concatenate([[True], k[1:] > k[:-1]]))


Msg = tuple[str, str, dict[str, Any], int, bytes]


def _fix_msgs(topic: str, df: pd.DataFrame, rate_hz: float | None = None) -> Iterator[Msg]:
    df = df.iloc[_decimate(df["t_s"].to_numpy(), rate_hz)]
    t = df["t_s"].to_numpy()
    ns, stamp = _stamps(t)
    hd = df["hdop"].to_numpy() if "hdop" in df else np.full(len(df), np.nan)
    var = np.where(np.isfinite(hd), (hd * 2.5) ** 2, 0.0)
    cov_type = 1 if "hdop" in df else 0
    la = _nums(df["lat_deg"].to_numpy())
    lo = _nums(df["lon_deg"].to_numpy())
    al = _nums(df["alt_m"].to_numpy())
    va = _nums(var)
    sname = "foxglove.LocationFix"
    schema = FOXGLOVE_SCHEMAS[sname]
    for i in range(len(df)):
        cov = f"[{va[i]},0,0,0,{va[i]},0,0,0,{va[i]}]"
        s = (
            f'{{"timestamp":{stamp[i]},"frame_id":"gnss","latitude":{la[i]},"longitude":{lo[i]},'
            f'"altitude":{al[i]},"position_covariance":{cov},"position_covariance_type":{cov_type}}}'
        )
        yield topic, sname, schema, ns[i], s.encode()


def _pose_msgs(flight: Flight, kind: str, rate_hz: float | None = None) -> Iterator[Msg]:
    pos = flight.position
    pos = pos.iloc[_decimate(pos["t_s"].to_numpy(), rate_hz)]
    t = pos["t_s"].to_numpy()
    if flight.has("attitude"):
        att = flight.at("attitude", t, columns=["roll_rad", "pitch_rad", "yaw_rad"])
        qw, qx, qy, qz = ned_frd_to_enu_flu(
            att["roll_rad"].to_numpy(), att["pitch_rad"].to_numpy(), att["yaw_rad"].to_numpy()
        )
        ok = np.isfinite(qw)
        qw, qx, qy, qz = (
            np.where(ok, a, d) for a, d in ((qw, 1.0), (qx, 0.0), (qy, 0.0), (qz, 0.0))
        )
    else:
        qw, qx, qy, qz = np.ones(len(t)), np.zeros(len(t)), np.zeros(len(t)), np.zeros(len(t))
    ns, stamp = _stamps(t)
    x = _nums(pos["east_m"].to_numpy())
    y = _nums(pos["north_m"].to_numpy())
    z = _nums(-pos["down_m"].to_numpy())
    w_, x_, y_, z_ = _nums(qw), _nums(qx), _nums(qy), _nums(qz)
    sname = "foxglove.PoseInFrame" if kind == "pose" else "foxglove.FrameTransform"
    schema = FOXGLOVE_SCHEMAS[sname]
    for i in range(len(t)):
        p = f'{{"x":{x[i]},"y":{y[i]},"z":{z[i]}}}'
        q = f'{{"x":{x_[i]},"y":{y_[i]},"z":{z_[i]},"w":{w_[i]}}}'
        if kind == "pose":
            s = (
                f'{{"timestamp":{stamp[i]},"frame_id":"{LOCAL_FRAME}",'
                f'"pose":{{"position":{p},"orientation":{q}}}}}'
            )
            yield "/pose", sname, schema, ns[i], s.encode()
        else:
            s = (
                f'{{"timestamp":{stamp[i]},"parent_frame_id":"{LOCAL_FRAME}",'
                f'"child_frame_id":"{BODY_FRAME}","translation":{p},"rotation":{q}}}'
            )
            yield "/tf", sname, schema, ns[i], s.encode()


def _stream_msgs(name: str, df: pd.DataFrame) -> Iterator[Msg]:
    cols = [c for c in df.columns if pd.api.types.is_numeric_dtype(df[c])]
    if "t_s" not in cols:
        return
    schema = _stream_schema(name, cols)
    sname = f"tarspot.{name}"
    t = df["t_s"].to_numpy(np.float64)
    ns, _ = _stamps(t)
    strs = [_nums(df[c].to_numpy()) for c in cols]
    keys = [json.dumps(c) for c in cols]
    topic = f"/tarspot/{name}"
    # block boundaries: every BLOCK_S of log time, at most BLOCK_ROWS samples
    k = np.floor((t - t[0]) / BLOCK_S) if len(t) else np.zeros(0)
    starts = (
        np.flatnonzero(np.concatenate([[True], k[1:] > k[:-1]])) if len(t) else np.zeros(0, int)
    )
    bounds: list[int] = []
    for a, b in zip(starts.tolist(), [*starts[1:].tolist(), len(t)]):
        bounds.extend(range(a, b, BLOCK_ROWS))
    bounds.append(len(t))
    for a, b in zip(bounds[:-1], bounds[1:]):
        body = ",".join(f"{key}:[{','.join(sv[a:b])}]" for key, sv in zip(keys, strs))
        yield topic, sname, schema, ns[a], ("{" + body + "}").encode()


def encode_messages(flight: Flight, *, tarspot_channels: bool = True) -> Iterator[Msg]:
    """Yield (topic, schema name, schema, log_time_ns, json bytes) for every message.

    Messages of all topics are merged in ``log_time`` order (as a recorder writes them), so a
    file cut at any point holds a time prefix of every topic. ``/gps`` carries every fix; with
    the exact ``/tarspot/*`` block channels present, ``/pose``, ``/tf`` and ``/global_position``
    (for Foxglove's panels) are decimated to :data:`VIZ_RATE_HZ`, else they are full rate.
    """
    gens: list[Iterator[Msg]] = []
    viz = VIZ_RATE_HZ if tarspot_channels else None
    if flight.has("gps"):
        g = flight.gps
        g = g[np.isfinite(g["lat_deg"].to_numpy()) & np.isfinite(g["lon_deg"].to_numpy())]
        gens.append(_fix_msgs("/gps", g))
    if flight.has("global_position"):
        gens.append(_fix_msgs("/global_position", flight.global_position, viz))
    if flight.has("position"):
        gens.append(_pose_msgs(flight, "pose", viz))
        gens.append(_pose_msgs(flight, "tf", viz))
    if tarspot_channels:
        for name in STREAMS:
            df = flight.stream(name)
            if len(df):
                gens.append(_stream_msgs(name, df))
    return heapq.merge(*gens, key=lambda m: m[3])


def _meta_record(flight: Flight) -> dict[str, str]:
    m = flight.meta
    o = flight.origin
    return {
        "autopilot": m.autopilot,
        "vehicle": m.vehicle,
        "firmware": m.firmware,
        "controls_unit": flight.controls_unit,
        "utc_offset_s": "" if flight.utc_offset_s is None else repr(float(flight.utc_offset_s)),
        "origin": ""
        if o is None
        else json.dumps(
            {
                "lat_deg": o.lat_deg,
                "lon_deg": o.lon_deg,
                "alt_m": o.alt_m,
                "projection": o.projection,
            }
        ),
        "params": json.dumps(
            {
                str(k): v
                for k, v in dict(m.extra.get("params", {})).items()
                if isinstance(v, (int, float))
            }
        )
        if isinstance(m.extra, dict)
        else "{}",
        "local_frame": f"{LOCAL_FRAME} (x east, y north, z up); tarspot channels hold NED",
    }


def write_mcap(
    flight: Flight, path: Path, *, overwrite: bool = True, tarspot_channels: bool = True
) -> Path:
    """Write ``flight`` as MCAP with foxglove JSON schemas (atomically).

    ``log_time`` is the log clock (``t_s``) in nanoseconds; the metadata record ``tarspot`` carries
    ``utc_offset_s``, the origin and the vehicle. With ``tarspot_channels=False`` only the
    foxglove topics are written (``/gps``, ``/global_position``, ``/pose``, ``/tf``).
    """
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer

    from tarspot.atomic import atomic_open

    t0 = flight.time_span_s[0]
    if not np.isfinite(t0):
        raise InputError("flight has no samples to write")
    if t0 < 0:
        raise InputError(f"flight starts at t = {t0:.3f} s: MCAP log_time cannot be negative")
    try:
        import zstandard  # noqa: F401

        comp = CompressionType.ZSTD
    except ImportError:  # pragma: no cover
        comp = CompressionType.LZ4
    with atomic_open(path, "wb", overwrite=overwrite) as fh:
        w = Writer(fh, chunk_size=256 * 1024, compression=comp)
        w.start(profile="", library="tarspot")
        # metadata first: a file cut later still says where its origin is
        w.add_metadata("tarspot", _meta_record(flight))
        schema_ids: dict[str, int] = {}
        channel_ids: dict[str, int] = {}
        seq: dict[int, int] = {}
        for topic, sname, schema, ns, data in encode_messages(
            flight, tarspot_channels=tarspot_channels
        ):
            cid = channel_ids.get(topic)
            if cid is None:
                sid = schema_ids.get(sname)
                if sid is None:
                    sid = w.register_schema(
                        name=sname,
                        encoding=SchemaEncoding.JSONSchema,
                        data=json.dumps(schema).encode(),
                    )
                    schema_ids[sname] = sid
                cid = w.register_channel(
                    topic=topic, message_encoding=MessageEncoding.JSON, schema_id=sid
                )
                channel_ids[topic] = cid
            k = seq.get(cid, 0)
            seq[cid] = k + 1
            w.add_message(channel_id=cid, log_time=ns, publish_time=ns, data=data, sequence=k)
        w.finish()
    return Path(path)


# ====================================================================== reading
class _Counting:
    """A read-only file wrapper that remembers the offset of the last complete record."""

    def __init__(self, fh: Any) -> None:
        self.fh = fh
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        b = self.fh.read(n)
        self.pos += len(b)
        return b

    def readable(self) -> bool:
        return True


def _ros_decoder(schema: Any, message_encoding: str, factory: Any, cache: dict[int, Any]) -> Any:
    if schema is None:
        return None
    if schema.id in cache:
        return cache[schema.id]
    dec = None
    sch = schema
    if not sch.data:
        from tarspot.logs.msgdefs import bundled_definition

        text = bundled_definition(sch.name)
        if text is not None:
            from mcap.records import Schema

            sch = Schema(id=schema.id, name=schema.name, encoding="ros2msg", data=text.encode())
    try:
        dec = factory.decoder_for(message_encoding, sch)
    except Exception as e:
        log.warning("cannot decode schema %s: %s", schema.name, e)
        dec = None
    cache[schema.id] = dec
    return dec


def _g(d: Any, *path: str, default: float = float("nan")) -> float:
    for p in path:
        if d is None:
            return default
        d = d.get(p) if isinstance(d, dict) else getattr(d, p, None)
    if d is None:
        return default
    try:
        return float(d)
    except (TypeError, ValueError):
        return default


def _seq(d: Any, name: str, n: int) -> list[float]:
    v = d.get(name) if isinstance(d, dict) else getattr(d, name, None)
    if v is None:
        return [float("nan")] * n
    out = [float(x) for x in list(v)[:n]]
    return out + [float("nan")] * (n - len(out))


def _stamp_s(d: Any) -> float:
    if d is None:
        return float("nan")
    sec = _g(d, "sec")
    nsec = _g(d, "nsec", default=_g(d, "nanosec", default=0.0))
    return sec + nsec * 1e-9


def read_mcap(path: Path, *, progress: ProgressFn | None = None) -> Flight:
    """Read an MCAP file into a :class:`Flight` (see the module docstring for what is understood)."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    size = path.stat().st_size
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    rows: dict[str, list[tuple[float, Any]]] = {}
    kinds: dict[str, str] = {}
    metadata: dict[str, dict[str, str]] = {}
    factory = DecoderFactory()
    dec_cache: dict[int, Any] = {}
    n_msgs = 0
    truncated = False
    warnings: list[str] = []
    good_pos = 0
    with open(path, "rb") as raw:
        fh = _Counting(raw)
        reader = StreamReader(fh, skip_magic=False, record_size_limit=1 << 31)  # type: ignore[arg-type]
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                break
            except Exception as e:
                if n_msgs == 0 and not channels:
                    why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
                    raise FormatError(
                        f"{path}: MCAP cut or damaged before its first complete chunk of "
                        f"messages (read {good_pos} of {size} bytes; {why}): nothing readable"
                    ) from e
                truncated = True
                warnings.append(
                    f"MCAP ends early or is damaged ({type(e).__name__}); read {good_pos} of {size} bytes"
                )
                break
            good_pos = fh.pos
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                sch = schemas.get(ch.schema_id)
                sname = sch.name if sch is not None else ""
                try:
                    if ch.message_encoding == "json":
                        obj: Any = rec.data  # decoded per topic, only if used
                    elif ch.message_encoding == "cdr":
                        dec = _ros_decoder(sch, ch.message_encoding, factory, dec_cache)
                        if dec is None:
                            continue
                        obj = dec(rec.data)
                    else:
                        continue
                except Exception:
                    continue
                key = ch.topic
                kinds[key] = sname
                rows.setdefault(key, []).append((rec.log_time * 1e-9, obj))
                n_msgs += 1
                if progress is not None and n_msgs % 50000 == 0:
                    progress(float(fh.pos), float(size), "B")
    if not (schemas or channels or metadata):
        raise FormatError(f"{path}: MCAP file holds no records")
    flight = _assemble(path, rows, kinds, metadata, n_msgs, truncated, warnings, good_pos, size)
    for w in flight.meta.warnings:
        log.warning("%s: %s", path.name, w)
    return flight


_PROVIDES: dict[str, set[str]] = {
    "foxglove.LocationFix": {"gps", "global_position"},
    "foxglove.PoseInFrame": {"position", "attitude"},
    "foxglove.FrameTransform": {"position", "attitude"},
    "geometry_msgs/PoseStamped": {"position", "attitude"},
    "px4_msgs/VehicleOdometry": {"position", "velocity", "attitude", "rates"},
    "px4_msgs/VehicleLocalPosition": set(STREAMS),  # also the origin
    "sensor_msgs/NavSatFix": {"gps"},
}


def _norm_schema(name: str) -> str:
    # "px4_msgs/msg/VehicleOdometry" and "px4_msgs/VehicleOdometry" are the same type
    parts = name.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) >= 2 else name


def _assemble(
    path: Path,
    rows: dict[str, list[tuple[float, Any]]],
    kinds: dict[str, str],
    metadata: dict[str, dict[str, str]],
    n_msgs: int,
    truncated: bool,
    warnings: list[str],
    good_pos: int,
    size: int,
) -> Flight:
    streams: dict[str, pd.DataFrame] = {}
    origin = None
    autopilot = "unknown"
    info = metadata.get("tarspot", {})

    # exact tarspot channels first: blocks of columns (or one object per sample)
    for topic, items in rows.items():
        sname = kinds.get(topic, "")
        if not (sname.startswith("tarspot.") and sname[8:] in SCHEMAS):
            continue
        cols: dict[str, list[Any]] = {}
        nrows = 0
        bad = 0
        for _, o in items:
            try:
                obj = json.loads(o) if isinstance(o, (bytes, str)) else o
            except ValueError:
                bad += 1
                continue
            if not isinstance(obj, dict) or "t_s" not in obj:
                bad += 1
                continue
            block = isinstance(obj["t_s"], list)
            m = len(obj["t_s"]) if block else 1
            for c, v in obj.items():
                lst = cols.setdefault(c, [None] * nrows)
                if block:
                    lst.extend(v if isinstance(v, list) and len(v) == m else [None] * m)
                else:
                    lst.append(v)
            nrows += m
            for lst in cols.values():
                if len(lst) < nrows:
                    lst.extend([None] * (nrows - len(lst)))
        if bad:
            warnings.append(f"{topic}: {bad} undecodable messages skipped")
        if nrows:
            streams[sname[8:]] = pd.DataFrame(
                {
                    c: pd.to_numeric(pd.Series(v, dtype=object), errors="coerce").astype(np.float64)
                    for c, v in cols.items()
                }
            )
    have = set(streams)
    needed = set(STREAMS) - have
    for topic in list(rows):
        sname = _norm_schema(kinds.get(topic, ""))
        if sname.startswith("tarspot."):
            continue
        provides = _PROVIDES.get(sname, set(STREAMS))
        if not (provides & needed):
            del rows[topic]
            continue
        items = rows[topic]
        if items and isinstance(items[0][1], bytes):
            decoded = []
            for t, o in items:
                try:
                    decoded.append((t, json.loads(o)))
                except ValueError:
                    continue
            rows[topic] = decoded

    def want(stream: str) -> bool:
        return stream not in have

    for topic, items in sorted(rows.items()):
        sname = _norm_schema(kinds.get(topic, ""))
        ts = np.array([t for t, _ in items])
        objs = [o for _, o in items]
        if sname == "foxglove.LocationFix":
            target = "global_position" if "global" in topic else "gps"
            if not want(target):
                continue
            lat = np.array([_g(o, "latitude") for o in objs])
            lon = np.array([_g(o, "longitude") for o in objs])
            alt = np.array([_g(o, "altitude") for o in objs])
            if target == "gps":
                # the message timestamp is UTC when a recorder stamped it with wall-clock time
                stamp = np.array([_stamp_s(o.get("timestamp")) for o in objs])
                ok = np.isfinite(lat) & np.isfinite(lon)
                streams["gps"] = frame(
                    ts,
                    lat_deg=lat,
                    lon_deg=lon,
                    alt_m=alt,
                    fix_type=np.where(ok, 3.0, 0.0),
                    satellites=np.nan,
                    hdop=np.nan,
                    speed_m_s=np.nan,
                    utc_s=np.where(ok & (stamp > 946_684_800.0), stamp, np.nan),
                )
            else:
                streams["global_position"] = frame(
                    ts, lat_deg=lat, lon_deg=lon, alt_m=alt, rel_alt_m=np.nan
                )
        elif sname in (
            "foxglove.PoseInFrame",
            "foxglove.FrameTransform",
            "geometry_msgs/PoseStamped",
        ):
            if not want("position") and not want("attitude"):
                continue
            if sname == "foxglove.FrameTransform":
                fid = str(objs[0].get("parent_frame_id", "")) if isinstance(objs[0], dict) else ""
                pos = [o.get("translation", {}) for o in objs]
                ori = [o.get("rotation", {}) for o in objs]
            elif sname == "foxglove.PoseInFrame":
                fid = str(objs[0].get("frame_id", ""))
                pos = [o.get("pose", {}).get("position", {}) for o in objs]
                ori = [o.get("pose", {}).get("orientation", {}) for o in objs]
            else:
                fid = str(getattr(getattr(objs[0], "header", None), "frame_id", ""))
                pos = [getattr(o.pose, "position", None) for o in objs]
                ori = [getattr(o.pose, "orientation", None) for o in objs]
            if (
                sname == "foxglove.FrameTransform"
                and "position" in streams
                and "attitude" in streams
            ):
                continue
            x = np.array([_g(p, "x") for p in pos])
            y = np.array([_g(p, "y") for p in pos])
            z = np.array([_g(p, "z") for p in pos])
            qx = np.array([_g(q, "x") for q in ori])
            qy = np.array([_g(q, "y") for q in ori])
            qz = np.array([_g(q, "z") for q in ori])
            qw = np.array([_g(q, "w", default=1.0) for q in ori])
            if fid.lower().endswith("ned"):
                n, e, d = x, y, z
                roll, pitch, yaw = quat_to_euler(qw, qx, qy, qz)
            else:
                n, e, d = y, x, -z
                roll, pitch, yaw = enu_flu_to_ned_frd(qw, qx, qy, qz)
            if want("position") and "position" not in streams:
                streams["position"] = frame(ts, north_m=n, east_m=e, down_m=d)
            # A pose whose orientation is the identity throughout carries no attitude (writers,
            # tarspot's included, fill it in when the vehicle's attitude is unknown).
            identity = bool(
                np.all(qw == 1.0) and np.all(qx == 0.0) and np.all(qy == 0.0) and np.all(qz == 0.0)
            )
            if want("attitude") and "attitude" not in streams and not identity:
                streams["attitude"] = frame(ts, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw)
        elif sname == "px4_msgs/VehicleOdometry":
            autopilot = "px4"
            if want("position"):
                if hasattr(objs[0], "position"):
                    p = np.array([_seq(o, "position", 3) for o in objs])
                    q = np.array([_seq(o, "q", 4) for o in objs])
                    v = np.array([_seq(o, "velocity", 3) for o in objs])
                    w = np.array([_seq(o, "angular_velocity", 3) for o in objs])
                else:  # PX4 <= 1.13 layout
                    p = np.array([[_g(o, "x"), _g(o, "y"), _g(o, "z")] for o in objs])
                    q = np.array([_seq(o, "q", 4) for o in objs])
                    v = np.array([[_g(o, "vx"), _g(o, "vy"), _g(o, "vz")] for o in objs])
                    w = np.array(
                        [[_g(o, "rollspeed"), _g(o, "pitchspeed"), _g(o, "yawspeed")] for o in objs]
                    )
                streams["position"] = frame(ts, north_m=p[:, 0], east_m=p[:, 1], down_m=p[:, 2])
                streams["velocity"] = frame(ts, vn_m_s=v[:, 0], ve_m_s=v[:, 1], vd_m_s=v[:, 2])
                r, pt, yw = quat_to_euler(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
                streams["attitude"] = frame(ts, roll_rad=r, pitch_rad=pt, yaw_rad=yw)
                streams["rates"] = frame(ts, p_rad_s=w[:, 0], q_rad_s=w[:, 1], r_rad_s=w[:, 2])
        elif sname == "px4_msgs/VehicleLocalPosition":
            autopilot = "px4"
            if want("position") and "position" not in streams:
                streams["position"] = frame(
                    ts,
                    north_m=[_g(o, "x") for o in objs],
                    east_m=[_g(o, "y") for o in objs],
                    down_m=[_g(o, "z") for o in objs],
                )
                streams["velocity"] = frame(
                    ts,
                    vn_m_s=[_g(o, "vx") for o in objs],
                    ve_m_s=[_g(o, "vy") for o in objs],
                    vd_m_s=[_g(o, "vz") for o in objs],
                )
            if origin is None:
                for o in objs:
                    if (
                        getattr(o, "xy_global", True)
                        and np.isfinite(_g(o, "ref_lat"))
                        and _g(o, "ref_lat") != 0
                    ):
                        origin = Origin(_g(o, "ref_lat"), _g(o, "ref_lon"), _g(o, "ref_alt"), "px4")
                        break
        elif sname == "sensor_msgs/NavSatFix":
            if want("gps"):
                status = np.array(
                    [_g(getattr(o, "status", None), "status", default=0.0) for o in objs]
                )
                stamp = np.array(
                    [_stamp_s(getattr(getattr(o, "header", None), "stamp", None)) for o in objs]
                )
                utc = np.where(stamp > 946_684_800.0, stamp, np.nan)
                fix = np.where(status >= 0, np.where(status >= 1, 4.0, 3.0), 0.0)
                streams["gps"] = frame(
                    ts,
                    lat_deg=[_g(o, "latitude") for o in objs],
                    lon_deg=[_g(o, "longitude") for o in objs],
                    alt_m=[_g(o, "altitude") for o in objs],
                    fix_type=fix,
                    satellites=np.nan,
                    hdop=np.nan,
                    speed_m_s=np.nan,
                    utc_s=np.where(fix >= 3, utc, np.nan),
                )

    utc_offset = None
    if info.get("utc_offset_s"):
        try:
            utc_offset = float(info["utc_offset_s"])
        except ValueError:
            utc_offset = None
    if info.get("origin"):
        try:
            o = json.loads(info["origin"])
            origin = Origin(
                float(o["lat_deg"]),
                float(o["lon_deg"]),
                float(o["alt_m"]),
                o.get("projection", "wgs84"),
            )
        except (ValueError, KeyError, TypeError):
            warnings.append("tarspot metadata: unreadable origin")
    params: dict[str, Any] = {}
    if info.get("params"):
        try:
            params = dict(json.loads(info["params"]))
        except (ValueError, TypeError):
            params = {}
    autopilot = info.get("autopilot") or autopilot
    if utc_offset is None and not (
        streams.get("gps") is not None and np.isfinite(streams["gps"]["utc_s"].to_numpy()).any()
    ):
        # a recorder's log_time is normally Unix time: the log clock then *is* UTC
        t_first = min((float(df["t_s"].iloc[0]) for df in streams.values() if len(df)), default=0.0)
        if t_first > 946_684_800.0:
            utc_offset = 0.0
    meta = FlightMeta(
        format="mcap",
        autopilot=autopilot,
        vehicle=info.get("vehicle", ""),
        firmware=info.get("firmware", ""),
        source=str(path),
        warnings=tuple(warnings),
        n_messages=n_msgs,
        truncated=truncated,
        bytes_read=good_pos if truncated else size,
        bytes_total=size,
        extra={
            "params": params,
            "topics": {k: len(v) for k, v in rows.items()},
            "schemas": dict(kinds),
        },
    )
    cu = info.get("controls_unit", "")
    if "controls" in streams and not cu:
        cu = "normalised"
    return finish_flight(
        streams, origin=origin, meta=meta, controls_unit=cu, path=path, utc_offset_s=utc_offset
    )
