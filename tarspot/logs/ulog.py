"""PX4 ULog: reader (pyulog) and a from-scratch writer with PX4 topic and field names."""

from __future__ import annotations

import mmap
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import FormatError, InputError
from tarspot.flight import Flight, FlightMeta
from tarspot.geo.earth import Origin
from tarspot.logs.base import (
    actuator_columns,
    col,
    euler_to_quat,
    finish_flight,
    frame,
    gather_rows,
    gather_struct,
    interleave,
    interp_to,
    log,
    quat_to_euler,
    quiet_stdio,
    records_from_struct,
)
from tarspot.progress import ProgressFn

MAGIC = b"ULog\x01\x12\x35"
HEADER_SIZE = 16

#: Topics tarspot reads (everything else in the log is skipped).
TOPICS = (
    "vehicle_local_position",
    "vehicle_local_position_setpoint",
    "trajectory_setpoint",
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "sensor_combined",
    "sensor_gyro",
    "sensor_gps",
    "vehicle_gps_position",
    "vehicle_global_position",
    "home_position",
    "vehicle_torque_setpoint",
    "vehicle_thrust_setpoint",
    "actuator_controls_0",
    "actuator_motors",
    "actuator_outputs",
    "camera_capture",
    "camera_trigger",
)


# ====================================================================== reading
#: message types of ULog format version 1 (a walk meeting anything else has hit corruption)
KNOWN_TYPES = frozenset(b"BFIMPQARDLCOS")


def _walk_py(buf: Any, start: int, out_off: Any, out_typ: Any, fill: bool) -> tuple[int, int]:
    """Follow the ULog message chain from ``start``.

    Returns (end of the last complete message, message count); with ``fill`` also stores each
    message's offset and type byte into ``out_off``/``out_typ`` (sized by a first, counting pass).
    """
    n = len(buf)
    pos = start
    count = 0
    while pos + 3 <= n:
        size = int(buf[pos]) | (int(buf[pos + 1]) << 8)
        if pos + 3 + size > n:
            break
        if fill:
            out_off[count] = pos
            out_typ[count] = buf[pos + 2]
        pos += 3 + size
        count += 1
    return pos, count


def _walk_struct(buf: bytes | mmap.mmap, start: int) -> tuple[int, np.ndarray, np.ndarray]:
    n = len(buf)
    pos = start
    offs: list[int] = []
    typs = bytearray()
    unpack = struct.unpack_from
    while pos + 3 <= n:
        size, typ = unpack("<HB", buf, pos)
        if pos + 3 + size > n:
            break
        offs.append(pos)
        typs.append(typ)
        pos += 3 + size
    return pos, np.array(offs, dtype=np.int64), np.frombuffer(bytes(typs), dtype=np.uint8)


_walk_jit: Any = None
#: above this size the chain walk is compiled with numba (its start-up cost then pays off)
JIT_WALK_BYTES = 24 * 1024 * 1024


def walk_messages(mm: mmap.mmap | bytes, start: int = 16) -> tuple[int, np.ndarray, np.ndarray]:
    """(end of the last complete message, offsets, type bytes) of every message from ``start``."""
    global _walk_jit
    if len(mm) < JIT_WALK_BYTES:
        return _walk_struct(mm, start)
    if _walk_jit is None:
        try:
            from tarspot.color.lut import ensure_numba_cache_dir

            ensure_numba_cache_dir()
            import numba

            _walk_jit = numba.njit(cache=True, nogil=True)(_walk_py)
        except Exception:  # pragma: no cover - numba missing or broken
            _walk_jit = False
    if _walk_jit is False:  # pragma: no cover
        return _walk_struct(mm, start)
    buf = np.frombuffer(mm, dtype=np.uint8)
    try:
        dummy_o = np.zeros(1, dtype=np.int64)
        dummy_t = np.zeros(1, dtype=np.uint8)
        _, count = _walk_jit(buf, start, dummy_o, dummy_t, False)
        offs = np.empty(count, dtype=np.int64)
        typs = np.empty(count, dtype=np.uint8)
        end, _ = _walk_jit(buf, start, offs, typs, True)
    finally:
        del buf
    return int(end), offs, typs


def _scan(path: Path) -> tuple[int, int, int]:
    """(bytes in complete messages, file size, message count) of a ULog file."""
    size = path.stat().st_size
    if size <= HEADER_SIZE:
        return size, size, 0
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        end, offs, _ = walk_messages(mm, HEADER_SIZE)
    return int(end), size, len(offs)


# ---------------------------------------------------------------------- fast data section
_NP_TYPES = {
    "int8_t": "i1",
    "uint8_t": "u1",
    "int16_t": "<i2",
    "uint16_t": "<u2",
    "int32_t": "<i4",
    "uint32_t": "<u4",
    "int64_t": "<i8",
    "uint64_t": "<u8",
    "float": "<f4",
    "double": "<f8",
    "bool": "u1",
    "char": "i1",
}


def _flatten(formats: dict[str, Any], name: str, prefix: str = "") -> list[tuple[str, str]]:
    """Flattened (field name, numpy type) of a ULog format, nested types expanded like pyulog
    (``a[0]``, ``esc[1].rpm``), trailing padding removed."""
    out: list[tuple[str, str]] = []
    for typ, n, fname in formats[name].fields:
        if typ in _NP_TYPES:
            if n > 0:
                out.extend((f"{prefix}{fname}[{i}]", _NP_TYPES[typ]) for i in range(n))
            else:
                out.append((prefix + fname, _NP_TYPES[typ]))
        elif n > 0:
            for i in range(n):
                out.extend(_flatten(formats, typ, f"{prefix}{fname}[{i}]."))
        else:
            out.extend(_flatten(formats, typ, f"{prefix}{fname}."))
    if not prefix:
        while out and out[-1][0].startswith("_padding"):
            out.pop()
    return out


class _Data:
    def __init__(self, name: str, multi_id: int, data: dict[str, np.ndarray]) -> None:
        self.name = name
        self.multi_id = multi_id
        self.data = data


class _Logged:
    def __init__(self, message: str) -> None:
        self.message = message


class _FastULog:
    """The parts of ``pyulog.ULog`` tarspot uses, with the data section decoded by numpy.

    Definitions (formats, info, initial parameters) come from pyulog (``parse_header_only``);
    the message chain is walked once (numba for large files) and every needed topic's ``D``
    messages are gathered into a structured array in one numpy operation.
    """

    file_corruption = False

    def __init__(self, path: Path, header: Any, topics: tuple[str, ...]) -> None:
        self.msg_info_dict = dict(header.msg_info_dict)
        self.initial_parameters = dict(header.initial_parameters)
        self.data_list: list[_Data] = []
        self.dropouts: list[int] = []
        self.logged_messages: list[_Logged] = []
        formats = header.message_formats
        with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            end, offs, typs = walk_messages(mm, HEADER_SIZE)
            self.end = end
            self.count = len(offs)
            if len(offs) and not np.isin(typs, np.frombuffer(bytes(KNOWN_TYPES), np.uint8)).all():
                raise _NeedPyulog("unknown message type in the chain (corruption)")
            if len(offs) and typs[0] == ord("B"):
                b = mm[offs[0] + 3 : offs[0] + 3 + 40]
                if len(b) >= 40 and any(struct.unpack_from("<3Q", b, 16)):
                    raise _NeedPyulog("data appended after a crash")
            buf = np.frombuffer(mm, dtype=np.uint8)
            try:
                self._decode(mm, buf, offs, typs, formats, topics)
            finally:
                del buf

    def _decode(
        self,
        mm: Any,
        buf: np.ndarray,
        offs: np.ndarray,
        typs: np.ndarray,
        formats: dict[str, Any],
        topics: tuple[str, ...],
    ) -> None:
        subs: dict[int, tuple[int, str]] = {}
        for o in offs[typs == ord("A")].tolist():
            (size,) = struct.unpack_from("<H", mm, o)
            multi_id, msg_id = struct.unpack_from("<BH", mm, o + 3)
            name = bytes(mm[o + 6 : o + 3 + size]).decode("utf-8", "replace")
            subs[msg_id] = (multi_id, name)
        for o in offs[typs == ord("L")].tolist()[:100]:
            (size,) = struct.unpack_from("<H", mm, o)
            self.logged_messages.append(
                _Logged(bytes(mm[o + 12 : o + 3 + size]).decode("utf-8", "replace"))
            )
        self.dropouts = offs[typs == ord("O")].tolist()
        d_offs = offs[typs == ord("D")]
        if len(d_offs) == 0:
            return
        hdr = gather_rows(buf, d_offs, 0, 5)
        sizes = hdr[:, 0].astype(np.int64) | (hdr[:, 1].astype(np.int64) << 8)
        ids = hdr[:, 3].astype(np.int64) | (hdr[:, 4].astype(np.int64) << 8)
        unknown = np.setdiff1d(np.unique(ids), np.array(list(subs), dtype=np.int64))
        if len(unknown):
            raise _NeedPyulog(f"data for unsubscribed message ids {unknown[:5].tolist()}")
        for msg_id, (multi_id, name) in sorted(subs.items()):
            if name not in topics or name not in formats:
                continue
            fields = _flatten(formats, name)
            dt = np.dtype(fields)
            sel = ids == msg_id
            o = d_offs[sel]
            ok = sizes[sel] - 2 >= dt.itemsize  # shorter is corrupt (pyulog skips them too)
            if not ok.all():
                self.file_corruption = True
                o = o[ok]
            arr = gather_struct(buf, o, 5, dt)
            self.data_list.append(_Data(name, multi_id, {f: arr[f] for f in dt.names or ()}))


class _NeedPyulog(Exception):
    """The fast path met something only pyulog's full parser handles (corruption, appended data)."""


def _datasets(ulog: Any) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for d in ulog.data_list:
        out.setdefault(d.name, []).append(d)
    for v in out.values():
        v.sort(key=lambda d: d.multi_id)
    return out


def _pick(ds: dict[str, list[Any]], name: str) -> dict[str, np.ndarray] | None:
    lst = ds.get(name)
    if not lst:
        return None
    d = lst[0]
    if name in ("sensor_gps", "vehicle_gps_position") and len(lst) > 1:
        d = max(lst, key=lambda x: len(x.data.get("timestamp", ())))
    data = d.data
    if "timestamp" not in data or len(data["timestamp"]) == 0:
        return None
    return data


def _f(data: dict[str, np.ndarray], *names: str, scale: float = 1.0) -> np.ndarray:
    for n in names:
        if n in data:
            return np.asarray(data[n], dtype=np.float64) * scale
    return np.full(len(data["timestamp"]), np.nan)


def _t(data: dict[str, np.ndarray]) -> np.ndarray:
    return np.asarray(data["timestamp"], dtype=np.float64) * 1e-6


def _flight_from_ulog(ulog: Any, path: Path, scan: tuple[int, int, int]) -> Flight:
    ds = _datasets(ulog)
    streams: dict[str, pd.DataFrame] = {}
    warnings: list[str] = []
    origin = None

    lp = _pick(ds, "vehicle_local_position")
    if lp is not None:
        t = _t(lp)
        streams["position"] = frame(t, north_m=_f(lp, "x"), east_m=_f(lp, "y"), down_m=_f(lp, "z"))
        streams["velocity"] = frame(
            t, vn_m_s=_f(lp, "vx"), ve_m_s=_f(lp, "vy"), vd_m_s=_f(lp, "vz")
        )
        valid = np.ones(len(t), dtype=bool)
        if "xy_global" in lp:
            valid &= np.asarray(lp["xy_global"]).astype(bool)
        lat0, lon0, alt0 = _f(lp, "ref_lat"), _f(lp, "ref_lon"), _f(lp, "ref_alt")
        valid &= np.isfinite(lat0) & np.isfinite(lon0) & ~((lat0 == 0) & (lon0 == 0))
        if valid.any():
            i = int(np.flatnonzero(valid)[0])
            ref_alt = float(alt0[i]) if np.isfinite(alt0[i]) else float("nan")
            origin = Origin(float(lat0[i]), float(lon0[i]), ref_alt, "px4")
            if "xy_reset_counter" in lp:
                resets = np.count_nonzero(
                    np.diff(np.asarray(lp["xy_reset_counter"], dtype=np.int64))
                )
                if resets:
                    warnings.append(
                        f"vehicle_local_position: {resets} xy resets of the local frame"
                    )

    sp = _pick(ds, "vehicle_local_position_setpoint")
    if sp is not None:
        streams["setpoints"] = frame(
            _t(sp),
            north_m=_f(sp, "x"),
            east_m=_f(sp, "y"),
            down_m=_f(sp, "z"),
            yaw_rad=_f(sp, "yaw"),
            vn_m_s=_f(sp, "vx"),
            ve_m_s=_f(sp, "vy"),
            vd_m_s=_f(sp, "vz"),
        )
    else:
        ts = _pick(ds, "trajectory_setpoint")
        if ts is not None:
            streams["setpoints"] = frame(
                _t(ts),
                north_m=_f(ts, "position[0]", "x"),
                east_m=_f(ts, "position[1]", "y"),
                down_m=_f(ts, "position[2]", "z"),
                yaw_rad=_f(ts, "yaw"),
            )

    att = _pick(ds, "vehicle_attitude")
    if att is not None:
        t = _t(att)
        roll, pitch, yaw = quat_to_euler(
            _f(att, "q[0]"), _f(att, "q[1]"), _f(att, "q[2]"), _f(att, "q[3]")
        )
        streams["attitude"] = frame(t, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw)
        if "rollspeed" in att:  # PX4 <= 1.9 logged rates in vehicle_attitude
            streams["rates"] = frame(
                t,
                p_rad_s=_f(att, "rollspeed"),
                q_rad_s=_f(att, "pitchspeed"),
                r_rad_s=_f(att, "yawspeed"),
            )
    av = _pick(ds, "vehicle_angular_velocity")
    if av is not None:
        streams["rates"] = frame(
            _t(av), p_rad_s=_f(av, "xyz[0]"), q_rad_s=_f(av, "xyz[1]"), r_rad_s=_f(av, "xyz[2]")
        )

    sc = _pick(ds, "sensor_combined")
    if sc is not None:
        streams["imu"] = frame(
            _t(sc),
            gx_rad_s=_f(sc, "gyro_rad[0]"),
            gy_rad_s=_f(sc, "gyro_rad[1]"),
            gz_rad_s=_f(sc, "gyro_rad[2]"),
            ax_m_s2=_f(sc, "accelerometer_m_s2[0]"),
            ay_m_s2=_f(sc, "accelerometer_m_s2[1]"),
            az_m_s2=_f(sc, "accelerometer_m_s2[2]"),
        )
    else:
        sg = _pick(ds, "sensor_gyro")
        if sg is not None:
            streams["imu"] = frame(
                _t(sg), gx_rad_s=_f(sg, "x"), gy_rad_s=_f(sg, "y"), gz_rad_s=_f(sg, "z")
            )
    if "rates" not in streams and "imu" in streams:
        im = streams["imu"]
        streams["rates"] = frame(
            im["t_s"].to_numpy(),
            p_rad_s=im["gx_rad_s"],
            q_rad_s=im["gy_rad_s"],
            r_rad_s=im["gz_rad_s"],
        )
        warnings.append("no vehicle_angular_velocity: body rates taken from the raw gyro")

    gps = _pick(ds, "vehicle_gps_position")
    gps_topic = "vehicle_gps_position"
    if gps is None:
        gps, gps_topic = _pick(ds, "sensor_gps"), "sensor_gps"
    if gps is not None:
        if "latitude_deg" in gps:
            lat, lon = _f(gps, "latitude_deg"), _f(gps, "longitude_deg")
            alt = _f(gps, "altitude_msl_m")
        else:  # PX4 < 1.15: int 1e-7 deg and mm
            lat, lon = _f(gps, "lat", scale=1e-7), _f(gps, "lon", scale=1e-7)
            alt = _f(gps, "alt", scale=1e-3)
        fix = _f(gps, "fix_type")
        fix = np.where(fix >= 2, fix, 0.0)
        bad = (fix < 2) | ((lat == 0) & (lon == 0))
        utc_us = _f(gps, "time_utc_usec")
        utc = np.where((utc_us > 0) & (fix >= 2), utc_us * 1e-6, np.nan)
        streams["gps"] = frame(
            _t(gps),
            lat_deg=np.where(bad, np.nan, lat),
            lon_deg=np.where(bad, np.nan, lon),
            alt_m=np.where(bad, np.nan, alt),
            fix_type=fix,
            satellites=_f(gps, "satellites_used"),
            hdop=_f(gps, "hdop"),
            speed_m_s=_f(gps, "vel_m_s"),
            utc_s=utc,
            vn_m_s=_f(gps, "vel_n_m_s"),
            ve_m_s=_f(gps, "vel_e_m_s"),
            vd_m_s=_f(gps, "vel_d_m_s"),
            course_rad=_f(gps, "cog_rad"),
        )

    gp = _pick(ds, "vehicle_global_position")
    if gp is not None:
        alt = _f(gp, "alt")
        home = _pick(ds, "home_position")
        rel = np.full(len(alt), np.nan)
        if home is not None and "alt" in home and len(home["alt"]):
            rel = alt - float(home["alt"][-1])
        lat, lon = _f(gp, "lat"), _f(gp, "lon")
        bad = (lat == 0) & (lon == 0)
        streams["global_position"] = frame(
            _t(gp),
            lat_deg=np.where(bad, np.nan, lat),
            lon_deg=np.where(bad, np.nan, lon),
            alt_m=alt,
            rel_alt_m=rel,
        )

    controls_unit = ""
    tq = _pick(ds, "vehicle_torque_setpoint")
    if tq is not None:
        t = _t(tq)
        th = _pick(ds, "vehicle_thrust_setpoint")
        thrust = np.full(len(t), np.nan)
        if th is not None:
            thrust = interp_to(t, _t(th), -_f(th, "xyz[2]"))
        streams["controls"] = frame(
            t, roll=_f(tq, "xyz[0]"), pitch=_f(tq, "xyz[1]"), yaw=_f(tq, "xyz[2]"), thrust=thrust
        )
        controls_unit = "normalised"
    else:
        ac = _pick(ds, "actuator_controls_0")
        if ac is not None:
            streams["controls"] = frame(
                _t(ac),
                roll=_f(ac, "control[0]"),
                pitch=_f(ac, "control[1]"),
                yaw=_f(ac, "control[2]"),
                thrust=_f(ac, "control[3]"),
            )
            controls_unit = "normalised"

    am = _pick(ds, "actuator_motors")
    if am is not None:
        n = 0
        while f"control[{n}]" in am:
            n += 1
        used = [i for i in range(n) if np.isfinite(am[f"control[{i}]"]).any()]
        if used:
            streams["actuators"] = frame(
                _t(am), **{f"m{i + 1}": _f(am, f"control[{i}]") for i in range(used[-1] + 1)}
            )
    else:
        ao = _pick(ds, "actuator_outputs")
        if ao is not None:
            nout = int(np.nanmax(_f(ao, "noutputs"), initial=0)) if "noutputs" in ao else 0
            n = 0
            while f"output[{n}]" in ao:
                n += 1
            nout = nout or n
            cols = {}
            for i in range(min(nout, n)):
                v = _f(ao, f"output[{i}]")
                pwm = np.nanmax(np.abs(v), initial=0) > 2.0
                cols[f"m{i + 1}"] = np.clip((v - 1000.0) / 1000.0, 0, 1) if pwm else v
            if cols:
                streams["actuators"] = frame(_t(ao), **cols)

    cc = _pick(ds, "camera_capture")
    if cc is not None:
        tu = _f(cc, "timestamp_utc")
        cam_att: dict[str, np.ndarray] = {}
        if "q[0]" in cc:
            r, p_, y = quat_to_euler(_f(cc, "q[0]"), _f(cc, "q[1]"), _f(cc, "q[2]"), _f(cc, "q[3]"))
            cam_att = {"roll_rad": r, "pitch_rad": p_, "yaw_rad": y}
        streams["triggers"] = frame(
            _t(cc),
            seq=_f(cc, "seq"),
            lat_deg=_f(cc, "lat"),
            lon_deg=_f(cc, "lon"),
            alt_m=_f(cc, "alt"),
            utc_s=np.where(tu > 0, tu * 1e-6, np.nan),
            **cam_att,
        )
    else:
        ct = _pick(ds, "camera_trigger")
        if ct is not None:
            tu = _f(ct, "timestamp_utc")
            streams["triggers"] = frame(
                _t(ct),
                seq=_f(ct, "seq"),
                lat_deg=np.nan,
                lon_deg=np.nan,
                alt_m=np.nan,
                utc_s=np.where(tu > 0, tu * 1e-6, np.nan),
            )

    info = dict(ulog.msg_info_dict)
    cu = info.get("tarspot_controls_unit")
    if cu and "controls" in streams:
        controls_unit = str(cu)
    sys_name = str(info.get("sys_name", "")) or "PX4"
    release = info.get("ver_sw_release")
    firmware = _release_str(release) if release else str(info.get("ver_sw", ""))
    hw = str(info.get("ver_hw", ""))
    used_bytes, total, n_walk = scan
    truncated = used_bytes < total
    if truncated:
        warnings.append(f"file ends mid-message (cut log?): read {used_bytes} of {total} bytes")
    if ulog.file_corruption:
        warnings.append("file corruption detected: pyulog skipped damaged bytes and resynchronised")
    n_msgs = int(sum(len(d.data["timestamp"]) for d in ulog.data_list if "timestamp" in d.data))
    params = {}
    for k, v in ulog.initial_parameters.items():
        try:
            params[str(k)] = float(v)
        except (TypeError, ValueError):
            continue
    extra: dict[str, Any] = {
        "params": params,
        "topics": {
            f"{d.name}/{d.multi_id}": len(d.data.get("timestamp", ())) for d in ulog.data_list
        },
        "ver_hw": hw,
        "ver_sw": str(info.get("ver_sw", "")),
        "gps_topic": gps_topic if gps is not None else None,
        "sources": _sources(ds, streams),
        "dropouts": len(ulog.dropouts),
        "logged_messages": [m.message for m in ulog.logged_messages[:100]],
    }
    meta = FlightMeta(
        format="ulog",
        autopilot="px4",
        vehicle=sys_name,
        firmware=firmware,
        source=str(path),
        warnings=tuple(warnings),
        n_messages=n_msgs,
        truncated=truncated,
        bytes_read=used_bytes,
        bytes_total=total,
        extra=extra,
    )
    return finish_flight(streams, origin=origin, meta=meta, controls_unit=controls_unit, path=path)


#: stream -> topics in the order the reader tries them
_SOURCE_ORDER = {
    "position": ("vehicle_local_position",),
    "velocity": ("vehicle_local_position",),
    "setpoints": ("vehicle_local_position_setpoint", "trajectory_setpoint"),
    "attitude": ("vehicle_attitude",),
    "rates": ("vehicle_angular_velocity", "vehicle_attitude", "sensor_combined", "sensor_gyro"),
    "imu": ("sensor_combined", "sensor_gyro"),
    "gps": ("vehicle_gps_position", "sensor_gps"),
    "global_position": ("vehicle_global_position",),
    "controls": ("vehicle_torque_setpoint", "actuator_controls_0"),
    "actuators": ("actuator_motors", "actuator_outputs"),
    "triggers": ("camera_capture", "camera_trigger"),
}


def _sources(ds: dict[str, list[Any]], streams: dict[str, pd.DataFrame]) -> dict[str, str]:
    out = {}
    for name in streams:
        topic = next((t for t in _SOURCE_ORDER.get(name, ()) if _pick(ds, t) is not None), None)
        if topic:
            out[name] = topic + (
                " + vehicle_thrust_setpoint" if topic == "vehicle_torque_setpoint" else ""
            )
    return out


def _release_str(v: Any) -> str:
    """PX4's ``ver_sw_release`` (0xAABBCCTT) as ``v1.15.0`` (+ ``-rc``/``-dev`` from the type byte)."""
    try:
        x = int(v)
    except (TypeError, ValueError):
        return str(v)
    major, minor, patch, typ = (x >> 24) & 0xFF, (x >> 16) & 0xFF, (x >> 8) & 0xFF, x & 0xFF
    suffix = (
        ""
        if typ == 255
        else (
            "-dev" if typ == 0 else ("-alpha" if typ < 128 else ("-beta" if typ < 192 else "-rc"))
        )
    )
    return f"v{major}.{minor}.{patch}{suffix}"


def read_ulog(path: Path, *, progress: ProgressFn | None = None, fast: bool = True) -> Flight:
    """Read a PX4 ULog (``.ulg``) into a :class:`Flight`.

    pyulog parses the definitions (formats, info, parameters); the data section is decoded by a
    numpy fast path (``fast=True``) that gives pyulog's own arrays several times faster. Files the
    fast path cannot take (corruption needing resynchronisation, data appended after a crash)
    fall back to pyulog's full parser, as does ``fast=False``.
    """
    from pyulog import ULog

    size = path.stat().st_size
    if size < HEADER_SIZE:
        raise FormatError(f"{path}: ULog too short ({size} bytes, header is {HEADER_SIZE})")
    if progress is not None:
        progress(0.0, float(size), "B")
    ulog: Any = None
    scan: tuple[int, int, int] | None = None
    if fast:
        try:
            with quiet_stdio():
                header = ULog(str(path), parse_header_only=True, disable_str_exceptions=True)
            ulog = _FastULog(path, header, TOPICS)
            scan = (ulog.end, size, ulog.count)
        except _NeedPyulog as e:
            log.info("%s: %s; using pyulog's full parser", path.name, e)
            ulog = None
        except Exception as e:  # pyulog raises ULogException, struct.error, IndexError, ...
            raise FormatError(f"{path}: damaged ULog ({type(e).__name__}: {e})") from e
    if ulog is None:
        try:
            with quiet_stdio():
                ulog = ULog(
                    str(path), message_name_filter_list=list(TOPICS), disable_str_exceptions=True
                )
        except Exception as e:
            raise FormatError(f"{path}: damaged ULog ({type(e).__name__}: {e})") from e
        scan = _scan(path)
    assert scan is not None
    try:
        flight = _flight_from_ulog(ulog, path, scan)
    except (FormatError, InputError):
        raise
    except Exception as e:
        raise FormatError(f"{path}: damaged ULog ({type(e).__name__}: {e})") from e
    if progress is not None:
        progress(float(size), float(size), "B")
    for w in flight.meta.warnings:
        log.warning("%s: %s", path.name, w)
    return flight


# ====================================================================== writing
_ULOG_TYPES = {
    "int8_t": "i1",
    "uint8_t": "u1",
    "int16_t": "<i2",
    "uint16_t": "<u2",
    "int32_t": "<i4",
    "uint32_t": "<u4",
    "int64_t": "<i8",
    "uint64_t": "<u8",
    "float": "<f4",
    "double": "<f8",
    "bool": "u1",
    "char": "S1",
}


class Topic:
    """One ULog topic: its format and a column per field (arrays expand to ``name[i]``)."""

    def __init__(
        self, name: str, fields: list[tuple[str, str, int]], t_s: np.ndarray, values: dict[str, Any]
    ):
        self.name = name
        self.fields = fields  # (type, name, array length or 0)
        self.t = np.asarray(t_s, dtype=np.float64)
        self.values = values

    def format_str(self) -> str:
        parts = [f"{typ}{'[' + str(n) + ']' if n else ''} {name}" for typ, name, n in self.fields]
        return f"{self.name}:" + ";".join(parts) + ";"

    def dtype(self) -> np.dtype:
        spec = []
        for typ, name, n in self.fields:
            base = _ULOG_TYPES[typ]
            spec.append((name, base, (n,)) if n else (name, base))
        return np.dtype(spec)

    def packed(self) -> np.ndarray:
        dt = self.dtype()
        arr = np.zeros(len(self.t), dtype=dt)
        arr["timestamp"] = np.round(self.t * 1e6).astype(np.uint64)
        for typ, name, n in self.fields:
            if name == "timestamp":
                continue
            if n:
                for i in range(n):
                    v = self.values.get(f"{name}[{i}]", np.nan if typ in ("float", "double") else 0)
                    arr[name][:, i] = _cast(v, typ, len(self.t))
            else:
                v = self.values.get(name, np.nan if typ in ("float", "double") else 0)
                arr[name] = _cast(v, typ, len(self.t))
        return arr


def _cast(v: Any, typ: str, n: int) -> np.ndarray:
    a = np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))
    if typ in ("float", "double"):
        return a
    info = np.iinfo(np.dtype(_ULOG_TYPES[typ]) if typ != "bool" else np.uint8)
    a = np.where(np.isfinite(a), np.round(a), 0.0)
    return np.clip(a, info.min, info.max)


def _msg(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def _info(key: str, typ: str, value: bytes) -> bytes:
    k = f"{typ} {key}".encode()
    return _msg(b"I", bytes([len(k)]) + k + value)


def _topics(flight: Flight) -> list[Topic]:
    out: list[Topic] = []
    o = flight.origin
    pos, vel, att = flight.position, flight.velocity, flight.attitude
    if flight.has("position"):
        t = pos["t_s"].to_numpy()
        tv = vel["t_s"].to_numpy()
        has_o = o is not None
        out.append(
            Topic(
                "vehicle_local_position",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("double", "ref_lat", 0),
                    ("double", "ref_lon", 0),
                    ("uint64_t", "ref_timestamp", 0),
                    ("float", "x", 0),
                    ("float", "y", 0),
                    ("float", "z", 0),
                    ("float", "vx", 0),
                    ("float", "vy", 0),
                    ("float", "vz", 0),
                    ("float", "heading", 0),
                    ("float", "ref_alt", 0),
                    ("float", "eph", 0),
                    ("float", "epv", 0),
                    ("uint8_t", "xy_reset_counter", 0),
                    ("uint8_t", "z_reset_counter", 0),
                    ("bool", "xy_valid", 0),
                    ("bool", "z_valid", 0),
                    ("bool", "v_xy_valid", 0),
                    ("bool", "v_z_valid", 0),
                    ("bool", "xy_global", 0),
                    ("bool", "z_global", 0),
                ],
                t,
                {
                    "timestamp_sample": np.round(t * 1e6),
                    "ref_lat": o.lat_deg if o is not None else np.nan,
                    "ref_lon": o.lon_deg if o is not None else np.nan,
                    "ref_alt": o.alt_m if o is not None else np.nan,
                    "ref_timestamp": np.round(t[0] * 1e6),
                    "x": col(pos, "north_m"),
                    "y": col(pos, "east_m"),
                    "z": col(pos, "down_m"),
                    "vx": interp_to(t, tv, col(vel, "vn_m_s")),
                    "vy": interp_to(t, tv, col(vel, "ve_m_s")),
                    "vz": interp_to(t, tv, col(vel, "vd_m_s")),
                    "heading": interp_to(
                        t, att["t_s"].to_numpy(), col(att, "yaw_rad"), circular=True
                    ),
                    "eph": 0.5,
                    "epv": 0.8,
                    "xy_valid": 1,
                    "z_valid": 1,
                    "v_xy_valid": 1,
                    "v_z_valid": 1,
                    "xy_global": 1 if has_o else 0,
                    "z_global": 1 if has_o else 0,
                },
            )
        )
    if flight.has("setpoints"):
        sp = flight.setpoints
        t = sp["t_s"].to_numpy()
        out.append(
            Topic(
                "vehicle_local_position_setpoint",
                [("uint64_t", "timestamp", 0)]
                + [("float", k, 0) for k in ("x", "y", "z", "vx", "vy", "vz")]
                + [
                    ("float", "acceleration", 3),
                    ("float", "thrust", 3),
                    ("float", "yaw", 0),
                    ("float", "yawspeed", 0),
                ],
                t,
                {
                    "x": col(sp, "north_m"),
                    "y": col(sp, "east_m"),
                    "z": col(sp, "down_m"),
                    "yaw": col(sp, "yaw_rad"),
                    "vx": col(sp, "vn_m_s"),
                    "vy": col(sp, "ve_m_s"),
                    "vz": col(sp, "vd_m_s"),
                },
            )
        )
    if flight.has("attitude"):
        t = att["t_s"].to_numpy()
        w, x, y, z = euler_to_quat(col(att, "roll_rad"), col(att, "pitch_rad"), col(att, "yaw_rad"))
        out.append(
            Topic(
                "vehicle_attitude",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("float", "q", 4),
                    ("float", "delta_q_reset", 4),
                    ("uint8_t", "quat_reset_counter", 0),
                ],
                t,
                {
                    "timestamp_sample": np.round(t * 1e6),
                    "q[0]": w,
                    "q[1]": x,
                    "q[2]": y,
                    "q[3]": z,
                    "delta_q_reset[0]": 1.0,
                    "delta_q_reset[1]": 0.0,
                    "delta_q_reset[2]": 0.0,
                    "delta_q_reset[3]": 0.0,
                },
            )
        )
    if flight.has("rates"):
        r = flight.rates
        t = r["t_s"].to_numpy()
        out.append(
            Topic(
                "vehicle_angular_velocity",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("float", "xyz", 3),
                    ("float", "xyz_derivative", 3),
                ],
                t,
                {
                    "timestamp_sample": np.round(t * 1e6),
                    "xyz[0]": col(r, "p_rad_s"),
                    "xyz[1]": col(r, "q_rad_s"),
                    "xyz[2]": col(r, "r_rad_s"),
                },
            )
        )
    if flight.has("imu"):
        im = flight.imu
        t = im["t_s"].to_numpy()
        dt_us = np.round(np.median(np.diff(t)) * 1e6) if len(t) > 2 else 0
        out.append(
            Topic(
                "sensor_combined",
                [
                    ("uint64_t", "timestamp", 0),
                    ("float", "gyro_rad", 3),
                    ("uint32_t", "gyro_integral_dt", 0),
                    ("int32_t", "accelerometer_timestamp_relative", 0),
                    ("float", "accelerometer_m_s2", 3),
                    ("uint32_t", "accelerometer_integral_dt", 0),
                    ("uint8_t", "accelerometer_clipping", 0),
                    ("uint8_t", "gyro_clipping", 0),
                    ("uint8_t", "accel_calibration_count", 0),
                    ("uint8_t", "gyro_calibration_count", 0),
                ],
                t,
                {
                    "gyro_rad[0]": col(im, "gx_rad_s"),
                    "gyro_rad[1]": col(im, "gy_rad_s"),
                    "gyro_rad[2]": col(im, "gz_rad_s"),
                    "accelerometer_m_s2[0]": col(im, "ax_m_s2"),
                    "accelerometer_m_s2[1]": col(im, "ay_m_s2"),
                    "accelerometer_m_s2[2]": col(im, "az_m_s2"),
                    "gyro_integral_dt": dt_us,
                    "accelerometer_integral_dt": dt_us,
                },
            )
        )
    if flight.has("gps"):
        g = flight.gps
        t = g["t_s"].to_numpy()
        utc = col(g, "utc_s")
        out.append(
            Topic(
                "vehicle_gps_position",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("double", "latitude_deg", 0),
                    ("double", "longitude_deg", 0),
                    ("double", "altitude_msl_m", 0),
                    ("double", "altitude_ellipsoid_m", 0),
                    ("uint64_t", "time_utc_usec", 0),
                    ("uint32_t", "device_id", 0),
                    ("float", "s_variance_m_s", 0),
                    ("float", "c_variance_rad", 0),
                    ("float", "eph", 0),
                    ("float", "epv", 0),
                    ("float", "hdop", 0),
                    ("float", "vdop", 0),
                    ("int32_t", "noise_per_ms", 0),
                    ("int32_t", "jamming_indicator", 0),
                    ("float", "vel_m_s", 0),
                    ("float", "vel_n_m_s", 0),
                    ("float", "vel_e_m_s", 0),
                    ("float", "vel_d_m_s", 0),
                    ("float", "cog_rad", 0),
                    ("int32_t", "timestamp_time_relative", 0),
                    ("float", "heading", 0),
                    ("float", "heading_offset", 0),
                    ("uint8_t", "fix_type", 0),
                    ("uint8_t", "jamming_state", 0),
                    ("uint8_t", "spoofing_state", 0),
                    ("bool", "vel_ned_valid", 0),
                    ("uint8_t", "satellites_used", 0),
                ],
                t,
                {
                    "timestamp_sample": np.round(t * 1e6),
                    "latitude_deg": col(g, "lat_deg"),
                    "longitude_deg": col(g, "lon_deg"),
                    "altitude_msl_m": col(g, "alt_m"),
                    "altitude_ellipsoid_m": col(g, "alt_m"),
                    "time_utc_usec": np.where(np.isfinite(utc), np.round(utc * 1e6), 0),
                    "eph": col(g, "hdop") * 1.0,
                    "epv": col(g, "hdop") * 1.5,
                    "hdop": col(g, "hdop"),
                    "vdop": col(g, "hdop") * 1.5,
                    "vel_m_s": col(g, "speed_m_s"),
                    "vel_n_m_s": col(g, "vn_m_s"),
                    "vel_e_m_s": col(g, "ve_m_s"),
                    "vel_d_m_s": col(g, "vd_m_s"),
                    "vel_ned_valid": 1 if "vn_m_s" in g else 0,
                    "cog_rad": col(g, "course_rad"),
                    "fix_type": col(g, "fix_type", 0.0),
                    "satellites_used": col(g, "satellites", 0.0),
                    "heading": np.nan,
                    "heading_offset": np.nan,
                },
            )
        )
    if flight.has("global_position"):
        gp = flight.global_position
        t = gp["t_s"].to_numpy()
        out.append(
            Topic(
                "vehicle_global_position",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("double", "lat", 0),
                    ("double", "lon", 0),
                    ("float", "alt", 0),
                    ("float", "alt_ellipsoid", 0),
                    ("float", "delta_alt", 0),
                    ("float", "eph", 0),
                    ("float", "epv", 0),
                    ("float", "terrain_alt", 0),
                    ("uint8_t", "lat_lon_reset_counter", 0),
                    ("uint8_t", "alt_reset_counter", 0),
                    ("bool", "terrain_alt_valid", 0),
                    ("bool", "dead_reckoning", 0),
                ],
                t,
                {
                    "timestamp_sample": np.round(t * 1e6),
                    "lat": col(gp, "lat_deg"),
                    "lon": col(gp, "lon_deg"),
                    "alt": col(gp, "alt_m"),
                    "alt_ellipsoid": col(gp, "alt_m"),
                    "delta_alt": 0.0,
                    "eph": 0.5,
                    "epv": 0.8,
                },
            )
        )
    if flight.has("global_position") and o is not None:
        gp = flight.global_position
        rel = col(gp, "rel_alt_m")
        alt = col(gp, "alt_m")
        ok = np.isfinite(rel) & np.isfinite(alt)
        if ok.any():
            home_alt = float(np.median(alt[ok] - rel[ok]))
            t0 = np.array([float(gp["t_s"].iloc[0])])
            out.append(
                Topic(
                    "home_position",
                    [
                        ("uint64_t", "timestamp", 0),
                        ("double", "lat", 0),
                        ("double", "lon", 0),
                        ("float", "alt", 0),
                        ("float", "x", 0),
                        ("float", "y", 0),
                        ("float", "z", 0),
                        ("float", "yaw", 0),
                        ("bool", "valid_alt", 0),
                        ("bool", "valid_hpos", 0),
                        ("bool", "valid_lpos", 0),
                    ],
                    t0,
                    {
                        "lat": o.lat_deg,
                        "lon": o.lon_deg,
                        "alt": home_alt,
                        "x": 0.0,
                        "y": 0.0,
                        "z": o.alt_m - home_alt,
                        "yaw": 0.0,
                        "valid_alt": 1,
                        "valid_hpos": 1,
                        "valid_lpos": 1,
                    },
                )
            )
    if flight.has("controls"):
        c = flight.controls
        t = c["t_s"].to_numpy()
        out.append(
            Topic(
                "vehicle_torque_setpoint",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("float", "xyz", 3),
                ],
                t,
                {
                    "timestamp_sample": np.round(t * 1e6),
                    "xyz[0]": col(c, "roll"),
                    "xyz[1]": col(c, "pitch"),
                    "xyz[2]": col(c, "yaw"),
                },
            )
        )
        out.append(
            Topic(
                "vehicle_thrust_setpoint",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("float", "xyz", 3),
                ],
                t,
                {
                    "timestamp_sample": np.round(t * 1e6),
                    "xyz[0]": 0.0,
                    "xyz[1]": 0.0,
                    "xyz[2]": -col(c, "thrust"),
                },
            )
        )
    if flight.has("actuators"):
        ac = flight.actuators
        t = ac["t_s"].to_numpy()
        vals: dict[str, Any] = {"timestamp_sample": np.round(t * 1e6)}
        for k in actuator_columns(ac)[:12]:
            vals[f"control[{int(k[1:]) - 1}]"] = col(ac, k)
        out.append(
            Topic(
                "actuator_motors",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_sample", 0),
                    ("uint16_t", "reversible_flags", 0),
                    ("float", "control", 12),
                ],
                t,
                vals,
            )
        )
    if flight.has("triggers"):
        tr = flight.triggers
        t = tr["t_s"].to_numpy()

        def trig_angle(c: str) -> np.ndarray:
            if c in tr:
                return col(tr, c)
            return interp_to(t, att["t_s"].to_numpy(), col(att, c), circular=c == "yaw_rad")

        w, x, y, z = euler_to_quat(
            trig_angle("roll_rad"), trig_angle("pitch_rad"), trig_angle("yaw_rad")
        )
        utc = col(tr, "utc_s")
        ground = col(tr, "alt_m") - (o.alt_m if o is not None else np.nan)
        out.append(
            Topic(
                "camera_capture",
                [
                    ("uint64_t", "timestamp", 0),
                    ("uint64_t", "timestamp_utc", 0),
                    ("double", "lat", 0),
                    ("double", "lon", 0),
                    ("uint32_t", "seq", 0),
                    ("float", "alt", 0),
                    ("float", "ground_distance", 0),
                    ("float", "q", 4),
                    ("int8_t", "result", 0),
                ],
                t,
                {
                    "timestamp_utc": np.where(np.isfinite(utc), np.round(utc * 1e6), 0),
                    "lat": col(tr, "lat_deg"),
                    "lon": col(tr, "lon_deg"),
                    "seq": col(tr, "seq", 0.0),
                    "alt": col(tr, "alt_m"),
                    "ground_distance": ground,
                    "q[0]": w,
                    "q[1]": x,
                    "q[2]": y,
                    "q[3]": z,
                    "result": 1,
                },
            )
        )
    return out


def _release_int(firmware: str) -> int:
    import re

    m = re.search(r"(\d+)\.(\d+)\.(\d+)", firmware or "")
    if not m:
        return (1 << 24) | (15 << 16) | 255
    a, b, c = (min(int(x), 255) for x in m.groups())
    return (a << 24) | (b << 16) | (c << 8) | 255


def encode_topics(
    topics: list[Topic],
    *,
    start_s: float,
    info: dict[str, str | int] | None = None,
    params: dict[str, Any] | None = None,
) -> bytes:
    """Low-level ULog encoder: the given topics (any PX4 layout), string/uint32 info, parameters.

    Every topic becomes one ``F`` format, one ``A`` subscription (multi id 0) and its ``D``
    messages, merged in timestamp order. No trailing padding is written (pyulog rejects it).
    """
    topics = [tp for tp in topics if len(tp.t)]
    head = bytearray(MAGIC + b"\x01" + struct.pack("<Q", int(round(start_s * 1e6))))
    head += _msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for tp in topics:
        head += _msg(b"F", tp.format_str().encode())
    for key, val in (info or {}).items():
        if isinstance(val, int):
            head += _info(key, "uint32_t", struct.pack("<I", val & 0xFFFFFFFF))
        else:
            b = str(val).encode()
            head += _info(key, f"char[{len(b)}]", b)
    for k, v in (params or {}).items():
        key = str(k)[:16]
        if isinstance(v, (bool, np.bool_)):
            v = int(v)
        if isinstance(v, (int, np.integer)) and -(2**31) <= int(v) < 2**31:
            kk = f"int32_t {key}".encode()
            head += _msg(b"P", bytes([len(kk)]) + kk + struct.pack("<i", int(v)))
        else:
            try:
                fv = float(v)
            except (TypeError, ValueError):
                continue
            kk = f"float {key}".encode()
            head += _msg(b"P", bytes([len(kk)]) + kk + struct.pack("<f", fv))
    for msg_id, tp in enumerate(topics):
        head += _msg(b"A", struct.pack("<BH", 0, msg_id) + tp.name.encode())
    blocks = []
    for msg_id, tp in enumerate(topics):
        arr = tp.packed()
        size = arr.dtype.itemsize + 2
        header = struct.pack("<HBH", size, ord("D"), msg_id)
        blocks.append((records_from_struct(header, arr), tp.t))
    return interleave(blocks, prefix=bytes(head))


def encode_ulog(flight: Flight) -> bytes:
    """The bytes of a ULog file (format version 1) holding ``flight`` in PX4 topics."""
    t0 = flight.time_span_s[0]
    if not np.isfinite(t0):
        raise InputError("flight has no samples to write")
    if t0 < 0:
        raise InputError(f"flight starts at t = {t0:.3f} s: ULog timestamps cannot be negative")
    sys_name = (
        flight.meta.vehicle if flight.meta.autopilot == "px4" and flight.meta.vehicle else "PX4"
    )
    info: dict[str, str | int] = {
        "sys_name": sys_name,
        "ver_hw": "TARSPOT_SIM",
        "ver_sw": "tarspot",
        "sys_os_name": "tarspot",
        "sys_toolchain": "python",
        "ver_sw_release": _release_int(flight.meta.firmware),
    }
    if flight.controls_unit and flight.controls_unit != "normalised" and flight.has("controls"):
        info["tarspot_controls_unit"] = flight.controls_unit
    params = flight.meta.extra.get("params", {}) if isinstance(flight.meta.extra, dict) else {}
    data = encode_topics(_topics(flight), start_s=float(t0), info=info, params=dict(params))
    return data


def write_ulog(flight: Flight, path: Path, *, overwrite: bool = True) -> Path:
    """Write ``flight`` as a PX4 ULog (atomically)."""
    from tarspot.atomic import write_bytes

    return write_bytes(path, encode_ulog(flight), overwrite=overwrite)
