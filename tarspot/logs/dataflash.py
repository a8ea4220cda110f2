"""ArduPilot DataFlash logs: binary ``.bin`` and text ``.log`` readers (pymavlink + numpy) and writers.

Reading opens the file with pymavlink (``DFReader_binary`` / ``DFReader_text``), which parses the
FMT/FMTU definitions and builds a per-type offset table; the bulk message types are then decoded
in one numpy gather per type instead of one Python object per message (30-50x faster than a
``recv_match`` loop). Writing packs each message type with one structured numpy array.
"""

from __future__ import annotations

import io
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import FormatError, InputError
from tarspot.flight import Flight, FlightMeta
from tarspot.geo.earth import LATLON_TO_M, Origin
from tarspot.logs.base import (
    actuator_columns,
    col,
    finish_flight,
    frame,
    gather_struct,
    gps_to_utc,
    interleave,
    interp_to,
    log,
    quiet_stdio,
    records_from_struct,
    to_int,
    utc_to_gps,
    wrap_pi,
)
from tarspot.progress import ProgressFn

HEAD = b"\xa3\x95"

#: DataFlash format character -> (numpy dtype, multiplier applied by pymavlink's binary reader).
FORMAT_DTYPES: dict[str, tuple[str, float | None]] = {
    "a": ("V64", None),
    "b": ("i1", None),
    "B": ("u1", None),
    "g": ("f2", None),
    "h": ("<i2", None),
    "H": ("<u2", None),
    "i": ("<i4", None),
    "I": ("<u4", None),
    "f": ("<f4", None),
    "n": ("S4", None),
    "N": ("S16", None),
    "Z": ("S64", None),
    "c": ("<i2", 0.01),
    "C": ("<u2", 0.01),
    "e": ("<i4", 0.01),
    "E": ("<u4", 0.01),
    "L": ("<i4", 1e-7),
    "d": ("<f8", None),
    "M": ("i1", None),
    "q": ("<i8", None),
    "Q": ("<u8", None),
}
STRING_FORMATS = frozenset("nNZa")

# ---------------------------------------------------------------------- message definitions
#: name -> (type id, format, columns) for everything the writer emits (ArduCopter 4.x layouts).
MESSAGES: dict[str, tuple[int, str, str]] = {
    "FMT": (128, "BBnNZ", "Type,Length,Name,Format,Columns"),
    "UNIT": (177, "QbZ", "TimeUS,Id,Label"),
    "MULT": (178, "Qbd", "TimeUS,Id,Mult"),
    "FMTU": (179, "QBNN", "TimeUS,FmtType,UnitIds,MultIds"),
    "PARM": (64, "QNff", "TimeUS,Name,Value,Default"),
    "VER": (
        180,
        "QBHBBBBIZH",
        "TimeUS,BT,BST,Maj,Min,Pat,FWT,GH,FWS,APJ",
    ),
    "MSG": (91, "QZ", "TimeUS,Message"),
    "MODE": (92, "QMBB", "TimeUS,Mode,ModeNum,Rsn"),
    "ORGN": (93, "QBLLe", "TimeUS,Type,Lat,Lng,Alt"),
    "GPS": (
        130,
        "QBBIHBcLLeffffB",
        "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
    ),
    "POS": (131, "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt"),
    "ATT": (132, "QffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF"),
    "RATE": (
        133,
        "Qffffffffffff",
        "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut,ADes,A,AOut",
    ),
    "PSCN": (134, "Qfffffffff", "TimeUS,DPN,TPN,PN,DVN,TVN,VN,DAN,TAN,AN"),
    "PSCE": (135, "Qfffffffff", "TimeUS,DPE,TPE,PE,DVE,TVE,VE,DAE,TAE,AE"),
    "PSCD": (136, "Qfffffffff", "TimeUS,DPD,TPD,PD,DVD,TVD,VD,DAD,TAD,AD"),
    "XKF1": (
        137,
        "QBccCfffffffccce",
        "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH",
    ),
    "IMU": (
        138,
        "QBffffffIIfBBHH",
        "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz",
    ),
    "RCOU": (139, "Q" + "H" * 14, "TimeUS," + ",".join(f"C{i}" for i in range(1, 15))),
    "CTUN": (
        140,
        "Qffffffffffhh",
        "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt",
    ),
    "CAM": (
        141,
        "QBHIHLLeeeccC",
        "TimeUS,I,Img,GPSTime,GPSWeek,Lat,Lng,Alt,RelAlt,GPSAlt,R,P,Y",
    ),
    "TRIG": (
        142,
        "QBHIHLLeeeccC",
        "TimeUS,I,Img,GPSTime,GPSWeek,Lat,Lng,Alt,RelAlt,GPSAlt,R,P,Y",
    ),
}

UNITS: tuple[tuple[str, str], ...] = (
    ("-", ""),
    ("#", "instance"),
    ("s", "s"),
    ("m", "m"),
    ("n", "m/s"),
    ("o", "m/s/s"),
    ("d", "deg"),
    ("k", "deg/s"),
    ("E", "rad/s"),
    ("D", "deglatitude"),
    ("U", "deglongitude"),
    ("Y", "PWM"),
    ("O", "degC"),
    ("z", "Hz"),
)
MULTS: tuple[tuple[str, float], ...] = (
    ("-", 0.0),
    ("?", 1.0),
    ("0", 1.0),
    ("F", 1e-6),
    ("G", 1e-7),
    ("B", 1e-2),
)

_UNIT_OF: dict[str, tuple[str, str]] = {
    "TimeUS": ("s", "F"),
    "I": ("#", "-"),
    "C": ("#", "-"),
    "Lat": ("D", "G"),
    "Lng": ("U", "G"),
    "GMS": ("s", "C"),
    "GPSTime": ("s", "C"),
    "HDop": ("-", "B"),
}
_M_COLS = {
    "Alt",
    "RelHomeAlt",
    "RelOriginAlt",
    "dPD",
    "OH",
    "DAlt",
    "BAlt",
    "DSAlt",
    "SAlt",
    "TAlt",
    "RelAlt",
    "GPSAlt",
}
_M_COLS |= {p + a for p in ("DP", "TP", "P") for a in "NED"}
_MS_COLS = {"Spd", "VZ", "VN", "VE", "VD", "DCRt", "CRt"} | {
    p + a for p in ("DV", "TV", "V") for a in "NED"
}
_DEG_COLS = {"DesRoll", "Roll", "DesPitch", "Pitch", "DesYaw", "Yaw", "GCrs", "R", "P", "Y"}
_DEGS_COLS = {"RDes", "PDes", "YDes", "ADes", "A"}


def _unit_mult(column: str, msg: str) -> tuple[str, str]:
    if msg == "RATE" and column in ("R", "P", "Y"):
        return ("k", "0")
    if column in _UNIT_OF:
        return _UNIT_OF[column]
    if column in _M_COLS:
        return ("m", "0")
    if column in _MS_COLS:
        return ("n", "0")
    if column in _DEG_COLS:
        return ("d", "0")
    if column in _DEGS_COLS:
        return ("k", "0")
    if column.startswith(("Gyr", "GX", "GY", "GZ")):
        return ("E", "0")
    if column.startswith("Acc") or column[:2] in ("DA", "TA") or column in ("AN", "AE", "AD"):
        return ("o", "0")
    if re.fullmatch(r"C\d+", column):
        return ("Y", "0")
    if column == "T":
        return ("O", "0")
    if column in ("GHz", "AHz"):
        return ("z", "0")
    return ("-", "-")


def _struct_dtype(fmt: str, columns: list[str]) -> np.dtype:
    names = []
    seen: dict[str, int] = {}
    for c in columns:
        k = seen.get(c, 0)
        seen[c] = k + 1
        names.append(c if k == 0 else f"{c}.{k}")
    return np.dtype([(n, FORMAT_DTYPES[ch][0]) for n, ch in zip(names, fmt)])


# ====================================================================== reading
class _Tables:
    """Decoded message tables of one DataFlash log: ``get(name) -> {column: array} | None``."""

    format_name = "dataflash"

    def __init__(self) -> None:
        self.cache: dict[str, dict[str, np.ndarray] | None] = {}
        self.counts: dict[str, int] = {}
        self.bytes_read = 0
        self.bytes_total = 0
        self.warnings: list[str] = []

    def names(self) -> set[str]:
        return {k for k, v in self.counts.items() if v > 0}

    def get(self, name: str) -> dict[str, np.ndarray] | None:
        if name not in self.cache:
            self.cache[name] = self._decode(name) if self.counts.get(name, 0) else None
        return self.cache[name]

    def _decode(self, name: str) -> dict[str, np.ndarray] | None:  # pragma: no cover - abstract
        raise NotImplementedError


class _BinTables(_Tables):
    format_name = "dataflash-bin"

    def __init__(self, path: Path, progress: ProgressFn | None) -> None:
        super().__init__()
        from pymavlink import DFReader

        # no progress callback into pymavlink: its output is captured (see quiet_stdio)
        try:
            with quiet_stdio():
                self.reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
        except Exception as e:  # pymavlink raises bare Exceptions, struct/index errors...
            raise FormatError(f"{path}: damaged DataFlash log ({type(e).__name__}: {e})") from e
        r = self.reader
        self.bytes_total = int(r.data_len)
        self.buf = np.frombuffer(r.data_map, dtype=np.uint8)
        end = 0
        covered = 0
        self.fmt: dict[str, Any] = {}
        self.offs: dict[str, np.ndarray] = {}
        for tid, f in r.formats.items():
            offs: np.ndarray = np.asarray(
                r.offsets[tid] if tid < len(r.offsets) else [], dtype=np.int64
            )
            if len(offs) == 0:
                continue
            ok = offs + f.len <= self.bytes_total
            offs = offs[ok]
            if len(offs) == 0:
                continue
            end = max(end, int(offs[-1]) + f.len, int(offs.max()) + f.len)
            self.fmt[f.name] = f
            self.offs[f.name] = offs
            self.counts[f.name] = len(offs)
            covered += len(offs) * f.len
        self.bytes_read = end
        if covered < end:
            self.warnings.append(f"skipped {end - covered} damaged or unknown bytes inside the log")

    def _decode(self, name: str) -> dict[str, np.ndarray] | None:
        f = self.fmt[name]
        fmt = "".join(f.msg_fmts)
        columns = list(f.columns)
        if len(columns) != len(fmt) or any(ch not in FORMAT_DTYPES for ch in fmt):
            return None
        dt = _struct_dtype(fmt, columns)
        if dt.itemsize != f.len - 3:
            self.warnings.append(f"{name}: FMT length {f.len} disagrees with format {fmt!r}")
            return None
        arr = gather_struct(self.buf, self.offs[name], 3, dt)
        out: dict[str, np.ndarray] = {}
        for cname, ch in zip(dt.names or (), fmt):
            v = arr[cname]
            if ch in STRING_FORMATS:
                if ch == "a":
                    out[cname] = v.view("<i2").reshape(len(v), 32).astype(np.float64)
                else:
                    out[cname] = np.array(
                        [b.split(b"\0", 1)[0].decode("utf-8", "replace") for b in v.tolist()],
                        dtype=object,
                    )
                continue
            mult = FORMAT_DTYPES[ch][1]
            a = v.astype(np.float64)
            if mult is not None:
                a = a / round(1.0 / mult)
            out[cname] = a
        return out

    def close(self) -> None:
        del self.buf
        try:
            self.reader.close()
        except Exception:  # pragma: no cover
            pass


class _TextTables(_Tables):
    format_name = "dataflash-text"

    def __init__(self, path: Path, progress: ProgressFn | None) -> None:
        super().__init__()
        from pymavlink import DFReader

        try:
            with quiet_stdio():
                self.reader = DFReader.DFReader_text(str(path), zero_time_base=True)
        except Exception as e:
            raise FormatError(
                f"{path}: damaged DataFlash text log ({type(e).__name__}: {e})"
            ) from e
        r = self.reader
        self.mm = r.data_map
        self.bytes_total = int(r.data_len)
        self.delim = r.delimiter
        buf = np.frombuffer(self.mm, dtype=np.uint8)
        self.newlines = np.flatnonzero(buf == 10)
        del buf
        # a last line without its newline was cut mid-write: ignore it
        self.bytes_read = int(self.newlines[-1]) + 1 if len(self.newlines) else 0
        self.fmt: dict[str, Any] = {}
        self.offs: dict[str, np.ndarray] = {}
        for name, offs in r.offsets.items():
            f = r.formats.get(name)
            if f is None:
                continue
            o = np.asarray(offs, dtype=np.int64)
            o = o[o < self.bytes_read]
            if len(o) == 0:
                continue
            self.fmt[name] = f
            self.offs[name] = o
            self.counts[name] = len(o)

    def _lines(self, name: str) -> list[bytes]:
        offs = self.offs[name]
        ends = self.newlines[np.searchsorted(self.newlines, offs)]
        mm = self.mm
        return [mm[a:b] for a, b in zip(offs.tolist(), ends.tolist())]

    def _decode(self, name: str) -> dict[str, np.ndarray] | None:
        f = self.fmt[name]
        fmt = "".join(f.msg_fmts)
        columns = list(f.columns)
        if len(columns) != len(fmt):
            return None
        lines = self._lines(name)
        ncol = len(columns) + 1
        if any(ch in STRING_FORMATS for ch in fmt):
            return self._decode_strings(lines, columns, fmt)
        blob = b"\n".join(lines)
        df = pd.read_csv(
            io.BytesIO(blob),
            header=None,
            names=list(range(ncol)),
            sep=",",
            skipinitialspace=True,
            on_bad_lines="skip",
            engine="c",
            na_values=["nan", "NaN", "-nan"],
            keep_default_na=True,
        )
        out: dict[str, np.ndarray] = {}
        for i, cname in enumerate(columns):
            out[cname] = pd.to_numeric(df[i + 1], errors="coerce").to_numpy(np.float64)
        first = columns[0] if columns else None
        if first is not None:
            ok = np.isfinite(out[first])
            if not ok.all():
                out = {k: v[ok] for k, v in out.items()}
        return out

    def _decode_strings(
        self, lines: list[bytes], columns: list[str], fmt: str
    ) -> dict[str, np.ndarray]:
        rows: list[list[Any]] = []
        n = len(columns)
        for raw in lines:
            parts = raw.decode("utf-8", "replace").rstrip().split(self.delim)[1:]
            if len(parts) < n:
                continue
            if len(parts) > n:  # a comma inside the last (string) field
                parts = parts[: n - 1] + [self.delim.join(parts[n - 1 :])]
            rows.append(parts)
        out: dict[str, np.ndarray] = {}
        for i, (cname, ch) in enumerate(zip(columns, fmt)):
            vals = [r[i] for r in rows]
            if ch in STRING_FORMATS:
                out[cname] = np.array([v.strip() for v in vals], dtype=object)
            else:
                out[cname] = pd.to_numeric(pd.Series(vals, dtype=object), errors="coerce").to_numpy(
                    np.float64
                )
        return out

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:  # pragma: no cover
            pass


def _time_s(tab: dict[str, np.ndarray], name: str) -> np.ndarray | None:
    if "TimeUS" in tab:
        return tab["TimeUS"] * 1e-6
    if name in ("GPS", "GPS2") and "T" in tab:  # 3.3-era: TimeMS is GPS ms-of-week, T boot ms
        return tab["T"] * 1e-3
    if "TimeMS" in tab:
        return tab["TimeMS"] * 1e-3
    return None


def _instance(tab: dict[str, np.ndarray], key: str) -> dict[str, np.ndarray]:
    if key not in tab or len(tab[key]) == 0:
        return tab
    inst = tab[key]
    pick = 0.0 if (inst == 0).any() else float(np.nanmin(inst))
    m = inst == pick
    return {k: v[m] for k, v in tab.items()}


def _has_attitude(tab: Any) -> bool:
    rpy = np.stack([np.asarray(_g(tab, k), dtype=float) for k in ("Roll", "Pitch", "Yaw")])
    ok = np.isfinite(rpy)
    return bool(ok.any() and np.any(rpy[ok] != 0.0))


def _g(tab: dict[str, np.ndarray], *names: str, scale: float = 1.0) -> np.ndarray:
    for n in names:
        if n in tab:
            return np.asarray(tab[n], dtype=np.float64) * scale
    first = next(iter(tab.values()))
    return np.full(len(first), np.nan)


_FW_RE = re.compile(r"(Ardu\w+|Copter|Plane|Rover|Sub|Blimp|AntennaTracker)\b.*V?\d+\.\d+", re.I)


def _flight_from_tables(tabs: _Tables, path: Path) -> Flight:
    warnings = list(tabs.warnings)
    get = tabs.get

    def timed(
        name: str, inst_key: str | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        tab = get(name)
        if tab is None:
            return None
        if inst_key:
            tab = _instance(tab, inst_key)
        t = _time_s(tab, name)
        if t is None or len(t) == 0:
            return None
        return t, tab

    streams: dict[str, pd.DataFrame] = {}
    src: dict[str, str] = {}

    # -- local position / velocity: EKF3, EKF2, EKF1 (3.x), then the position controller
    for name in ("XKF1", "NKF1", "EKF1"):
        got = timed(name, "C")
        if got:
            t, tab = got
            streams["position"] = frame(
                t, north_m=_g(tab, "PN"), east_m=_g(tab, "PE"), down_m=_g(tab, "PD")
            )
            streams["velocity"] = frame(
                t, vn_m_s=_g(tab, "VN"), ve_m_s=_g(tab, "VE"), vd_m_s=_g(tab, "VD")
            )
            src["position"] = name
            break
    psc = {a: timed("PSC" + a) for a in "NED"}
    if "position" not in streams and psc["N"] and psc["E"]:
        t = psc["N"][0]
        vals = {}
        for a, key in (("N", "north_m"), ("E", "east_m"), ("D", "down_m")):
            got = psc[a]
            vals[key] = (
                interp_to(t, got[0], _g(got[1], "P" + a)) if got else np.full(len(t), np.nan)
            )
        streams["position"] = frame(t, **vals)
        vel = {}
        for a, key in (("N", "vn_m_s"), ("E", "ve_m_s"), ("D", "vd_m_s")):
            got = psc[a]
            vel[key] = interp_to(t, got[0], _g(got[1], "V" + a)) if got else np.full(len(t), np.nan)
        streams["velocity"] = frame(t, **vel)
        src["position"] = "PSCN/PSCE/PSCD"
    if "position" not in streams:
        got = timed("NTUN")
        if got and "PosX" in got[1]:
            t, tab = got
            streams["position"] = frame(
                t,
                north_m=_g(tab, "PosX", scale=0.01),
                east_m=_g(tab, "PosY", scale=0.01),
                down_m=np.nan,
            )
            src["position"] = "NTUN"
            warnings.append("position from NTUN (cm, relative to home; no vertical)")

    # -- setpoints
    if psc["N"] and psc["E"]:
        t = psc["N"][0]
        sp = {}
        for a, key in (("N", "north_m"), ("E", "east_m"), ("D", "down_m")):
            got = psc[a]
            sp[key] = interp_to(t, got[0], _g(got[1], "TP" + a)) if got else np.full(len(t), np.nan)
        for a, key in (("N", "vn_m_s"), ("E", "ve_m_s"), ("D", "vd_m_s")):
            got = psc[a]
            if got and "TV" + a in got[1]:
                sp[key] = interp_to(t, got[0], _g(got[1], "TV" + a))
        streams["setpoints"] = frame(t, **sp)
        src["setpoints"] = "PSCN/PSCE/PSCD"
    else:
        got = timed("PSC")
        if got and "TPX" in got[1]:
            t, tab = got
            streams["setpoints"] = frame(
                t, north_m=_g(tab, "TPX"), east_m=_g(tab, "TPY"), down_m=-_g(tab, "TPZ")
            )
            src["setpoints"] = "PSC"
        else:
            got = timed("NTUN")
            if got and "DPosX" in got[1]:
                t, tab = got
                streams["setpoints"] = frame(
                    t,
                    north_m=_g(tab, "DPosX", scale=0.01),
                    east_m=_g(tab, "DPosY", scale=0.01),
                    down_m=np.nan,
                )
                src["setpoints"] = "NTUN"

    # -- attitude
    att = timed("ATT")
    if att:
        t, tab = att
        streams["attitude"] = frame(
            t,
            roll_rad=np.radians(_g(tab, "Roll")),
            pitch_rad=np.radians(_g(tab, "Pitch")),
            yaw_rad=wrap_pi(np.radians(_g(tab, "Yaw"))),
        )
        src["attitude"] = "ATT"
        if "setpoints" in streams and "DesYaw" in tab:
            spf = streams["setpoints"]
            streams["setpoints"] = spf.assign(
                yaw_rad=interp_to(
                    spf["t_s"].to_numpy(), t, wrap_pi(np.radians(tab["DesYaw"])), circular=True
                )
            )
    else:
        for name in ("XKF1", "NKF1", "EKF1"):
            got = timed(name, "C")
            # An EKF message whose attitude is missing (NaN in text, packed as 0 in the binary
            # int16 fields, e.g. written from a flight without attitude) is not an attitude
            # source: a real estimator never reports exactly zero roll, pitch and yaw throughout.
            if got and _has_attitude(got[1]):
                t, tab = got
                streams["attitude"] = frame(
                    t,
                    roll_rad=np.radians(_g(tab, "Roll")),
                    pitch_rad=np.radians(_g(tab, "Pitch")),
                    yaw_rad=wrap_pi(np.radians(_g(tab, "Yaw"))),
                )
                src["attitude"] = name
                break

    # -- IMU and rates
    imu = timed("IMU", "I") or timed("GYR", "I")
    if imu:
        t, tab = imu
        streams["imu"] = frame(
            t,
            gx_rad_s=_g(tab, "GyrX"),
            gy_rad_s=_g(tab, "GyrY"),
            gz_rad_s=_g(tab, "GyrZ"),
            ax_m_s2=_g(tab, "AccX"),
            ay_m_s2=_g(tab, "AccY"),
            az_m_s2=_g(tab, "AccZ"),
        )
    rate = timed("RATE")
    if rate:
        t, tab = rate
        d2r = np.pi / 180.0
        body = frame(
            t,
            p_rad_s=_g(tab, "R", scale=d2r),
            q_rad_s=_g(tab, "P", scale=d2r),
            r_rad_s=_g(tab, "Y", scale=d2r),
        )
        if np.isfinite(body[["p_rad_s", "q_rad_s", "r_rad_s"]].to_numpy()).any():
            streams["rates"] = body
            src["rates"] = "RATE"
        ctun = timed("CTUN")
        thr = np.full(len(t), np.nan)
        if ctun:
            ct = ctun[1]
            # 4.x ThO is 0..1; 3.x ThrOut is an integer 0..1000
            th = _g(ct, "ThO") if "ThO" in ct else _g(ct, "ThrOut", scale=1e-3)
            thr = interp_to(t, ctun[0], th)
        if "ROut" in tab:
            ctl = frame(
                t, roll=_g(tab, "ROut"), pitch=_g(tab, "POut"), yaw=_g(tab, "YOut"), thrust=thr
            )
            if np.isfinite(ctl[["roll", "pitch", "yaw", "thrust"]].to_numpy()).any():
                streams["controls"] = ctl
                src["controls"] = "RATE.ROut/POut/YOut + CTUN.ThO"
    if "rates" not in streams and imu:
        t, tab = imu
        streams["rates"] = frame(
            t, p_rad_s=_g(tab, "GyrX"), q_rad_s=_g(tab, "GyrY"), r_rad_s=_g(tab, "GyrZ")
        )
        src["rates"] = "IMU gyro"

    # -- GPS
    gps = timed("GPS", "I")
    if gps:
        t, tab = gps
        status = _g(tab, "Status")
        fix = np.where(status >= 2, status, 0.0)
        if "GWk" in tab:
            utc = gps_to_utc(tab["GWk"], tab["GMS"])
        elif "Week" in tab and "TimeMS" in tab:
            utc = gps_to_utc(tab["Week"], tab["TimeMS"])
        else:
            utc = np.full(len(t), np.nan)
        utc = np.where(fix >= 2, utc, np.nan)
        lat, lon = _g(tab, "Lat"), _g(tab, "Lng")
        # no fix: ArduPilot logs zeros (or the last position); neither is a measurement
        bad = ((lat == 0) & (lon == 0)) | (fix < 2)
        lat, lon = np.where(bad, np.nan, lat), np.where(bad, np.nan, lon)
        streams["gps"] = frame(
            t,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=np.where(bad, np.nan, _g(tab, "Alt")),
            fix_type=fix,
            satellites=_g(tab, "NSats"),
            hdop=_g(tab, "HDop"),
            speed_m_s=_g(tab, "Spd"),
            utc_s=utc,
            course_rad=wrap_pi(np.radians(_g(tab, "GCrs"))),
            vd_m_s=_g(tab, "VZ"),
        )

    # -- fused global position
    pos = timed("POS")
    if pos:
        t, tab = pos
        lat, lon = _g(tab, "Lat"), _g(tab, "Lng")
        bad = (lat == 0) & (lon == 0)
        streams["global_position"] = frame(
            t,
            lat_deg=np.where(bad, np.nan, lat),
            lon_deg=np.where(bad, np.nan, lon),
            alt_m=_g(tab, "Alt"),
            rel_alt_m=_g(tab, "RelHomeAlt"),
        )

    # -- actuators (PWM -> 0..1 with the log's own MOT_PWM_MIN/MAX)
    params = _params(tabs)
    rcou = timed("RCOU")
    if rcou:
        t, tab = rcou
        lo, hi = _pwm_range(params)
        # 4.x names the outputs C1..C14, 3.x Chan1..Chan8
        chans: dict[int, np.ndarray] = {}
        for k, v in tab.items():
            mch = re.fullmatch(r"(?:C|Chan)(\d+)", k)
            if mch:
                chans[int(mch.group(1))] = np.asarray(v, dtype=np.float64)
        used = [i for i in sorted(chans) if np.nanmax(chans[i], initial=0) > 0]
        if used:
            cols = {
                f"m{i}": (
                    np.clip((chans[i] - lo) / (hi - lo), 0.0, 1.0)
                    if i in chans
                    else np.full(len(t), np.nan)
                )
                for i in range(1, used[-1] + 1)
            }
            streams["actuators"] = frame(t, **cols)

    # -- camera
    for name in ("CAM", "TRIG"):
        got = timed(name, "I")
        if got:
            t, tab = got
            utc = gps_to_utc(_g(tab, "GPSWeek"), _g(tab, "GPSTime"))
            seq = _g(tab, "Img") if "Img" in tab else np.arange(len(t), dtype=np.float64)
            streams["triggers"] = frame(
                t,
                seq=seq,
                lat_deg=_g(tab, "Lat"),
                lon_deg=_g(tab, "Lng"),
                alt_m=_g(tab, "Alt"),
                utc_s=utc,
                rel_alt_m=_g(tab, "RelAlt"),
                roll_rad=np.radians(_g(tab, "R")),
                pitch_rad=np.radians(_g(tab, "P")),
                yaw_rad=wrap_pi(np.radians(_g(tab, "Y"))),
            )
            src["triggers"] = name
            break

    # -- origin
    origin = None
    org = timed("ORGN")
    if org:
        t, tab = org
        typ = _g(tab, "Type")
        m = typ == 0
        if m.any():
            i = int(np.flatnonzero(m)[0])
            origin = Origin(
                float(tab["Lat"][i]), float(tab["Lng"][i]), float(tab["Alt"][i]), "ardupilot"
            )
    if origin is None and "position" in streams and "global_position" in streams:
        origin = _origin_from_pos(streams["position"], streams["global_position"])
        if origin is not None:
            warnings.append("no ORGN message: EKF origin recovered from POS and the local position")
    if origin is None and "position" in streams and "gps" in streams:
        origin = _origin_from_pos(streams["position"], streams["gps"])
        if origin is not None:
            warnings.append(
                "no ORGN or POS message: EKF origin estimated from GPS fixes and the local "
                "position (metre-level)"
            )

    # -- metadata
    messages = [str(s) for s in (get("MSG") or {}).get("Message", [])]
    fws = ""
    ver = get("VER")
    if ver is not None and "FWS" in ver and len(ver["FWS"]):
        fws = str(ver["FWS"][0])
    if not fws:
        fws = next((s for s in messages if _FW_RE.search(s)), "")
    vehicle = fws.split()[0] if fws else ""
    controls_unit = "normalised" if "controls" in streams else ""
    for s in messages:
        mm = re.match(r"tarspot: controls_unit=(.+)", s)
        if mm:
            controls_unit = unquote_unit(mm.group(1).strip())
    modes: list[dict[str, Any]] = []
    mode_tab = timed("MODE")
    if mode_tab:
        t, tab = mode_tab
        for i in range(min(len(t), 200)):
            modes.append(
                {
                    "t_s": round(float(t[i]), 6),
                    "mode": _num(tab.get("Mode"), i),
                    "mode_num": _num(tab.get("ModeNum"), i),
                }
            )

    truncated = tabs.bytes_read < tabs.bytes_total
    if truncated:
        warnings.append(
            f"file ends mid-message (cut log?): read {tabs.bytes_read} of {tabs.bytes_total} bytes"
        )
    n_msgs = int(sum(tabs.counts.values()))
    extra: dict[str, Any] = {
        "params": params,
        "message_counts": {k: int(v) for k, v in sorted(tabs.counts.items())},
        "messages": messages[:100],
        "modes": modes,
        "sources": {
            **_default_sources(streams, tabs),
            **src,
            **(
                {"velocity": src["position"]} if "velocity" in streams and "position" in src else {}
            ),
        },
    }
    meta = FlightMeta(
        format=tabs.format_name,
        autopilot="ardupilot",
        vehicle=vehicle,
        firmware=fws,
        source=str(path),
        warnings=tuple(warnings),
        n_messages=n_msgs,
        truncated=truncated,
        bytes_read=int(tabs.bytes_read),
        bytes_total=int(tabs.bytes_total),
        extra=extra,
    )
    return finish_flight(streams, origin=origin, meta=meta, controls_unit=controls_unit, path=path)


def quote_unit(unit: str) -> str:
    """A unit string safe in a DataFlash string field (no commas: the text reader splits on them)."""
    return unit.replace("%", "%25").replace(",", "%2C")


def unquote_unit(text: str) -> str:
    return text.replace("%2C", ",").replace("%25", "%")


def _course_rad(g: pd.DataFrame) -> np.ndarray:
    if "course_rad" in g:
        return np.nan_to_num(col(g, "course_rad"))
    if "vn_m_s" in g and "ve_m_s" in g:
        return np.nan_to_num(np.arctan2(col(g, "ve_m_s"), col(g, "vn_m_s")))
    return np.zeros(len(g))


def _num(arr: np.ndarray | None, i: int) -> float | None:
    if arr is None:
        return None
    try:
        v = float(arr[i])
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _default_sources(streams: dict[str, pd.DataFrame], tabs: _Tables) -> dict[str, str]:
    names = tabs.names()
    pick = {
        "imu": next((n for n in ("IMU", "GYR") if n in names), None),
        "gps": "GPS" if "GPS" in names else None,
        "global_position": "POS" if "POS" in names else None,
        "actuators": "RCOU" if "RCOU" in names else None,
    }
    return {k: v for k, v in pick.items() if v and k in streams}


def _params(tabs: _Tables) -> dict[str, float]:
    p = tabs.get("PARM")
    if not p or "Name" not in p:
        return {}
    out: dict[str, float] = {}
    for name, val in zip(p["Name"], p["Value"]):
        if name and np.isfinite(val):
            out[str(name)] = float(val)
    return out


def _pwm_range(params: dict[str, float]) -> tuple[float, float]:
    lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
    if not (lo > 0 and hi > lo):
        lo, hi = params.get("RC3_MIN", 1000.0), params.get("RC3_MAX", 2000.0)
    if not (lo > 0 and hi > lo):
        lo, hi = 1000.0, 2000.0
    return float(lo), float(hi)


def _origin_from_pos(position: pd.DataFrame, glob: pd.DataFrame) -> Origin | None:
    t = glob["t_s"].to_numpy()
    n = interp_to(t, position["t_s"].to_numpy(), position["north_m"].to_numpy())
    e = interp_to(t, position["t_s"].to_numpy(), position["east_m"].to_numpy())
    d = interp_to(t, position["t_s"].to_numpy(), position["down_m"].to_numpy())
    lat = glob["lat_deg"].to_numpy()
    lon = glob["lon_deg"].to_numpy()
    alt = glob["alt_m"].to_numpy()
    ok = np.isfinite(n) & np.isfinite(e) & np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return None
    lat0 = np.median(lat[ok] - n[ok] / LATLON_TO_M * 1e-7)
    scale = max(np.cos(np.radians(lat0)), 0.01)
    lon0 = np.median(lon[ok] - e[ok] / LATLON_TO_M * 1e-7 / scale)
    okd = ok & np.isfinite(d) & np.isfinite(alt)
    alt0 = float(np.median(alt[okd] + d[okd])) if okd.any() else float("nan")
    return Origin(float(lat0), float(lon0), alt0, "ardupilot")


def read_dataflash(path: Path, *, text: bool = False, progress: ProgressFn | None = None) -> Flight:
    """Read an ArduPilot DataFlash log (binary ``.bin`` or text ``.log``) into a :class:`Flight`."""
    size = float(path.stat().st_size)
    if progress is not None:
        progress(0.0, size, "B")
    tabs: _BinTables | _TextTables = (
        _TextTables(path, progress) if text else _BinTables(path, progress)
    )
    if progress is not None:
        progress(size / 2, size, "B")  # indexed; decoding next
    try:
        try:
            flight = _flight_from_tables(tabs, path)
        except (FormatError, InputError):
            raise
        except Exception as e:
            raise FormatError(f"{path}: damaged DataFlash log ({type(e).__name__}: {e})") from e
    finally:
        tabs.close()
    if progress is not None:
        progress(size, size, "B")
    for w in flight.meta.warnings:
        log.warning("%s: %s", path.name, w)
    return flight


# ====================================================================== writing
def _fmt_record(tid: int, name: str, fmt: str, columns: str) -> bytes:
    length = 3 + _struct_dtype(fmt, columns.split(",")).itemsize
    return (
        HEAD
        + bytes([128])
        + struct.pack("<BB4s16s64s", tid, length, name.encode(), fmt.encode(), columns.encode())
    )


class _Msg:
    """Columns for one message type (float64 in human units; converted on packing)."""

    def __init__(self, name: str, t_s: np.ndarray, **values: Any) -> None:
        self.name = name
        tid, fmt, columns = MESSAGES[name]
        self.tid, self.fmt, self.columns = tid, fmt, columns.split(",")
        self.t = np.asarray(t_s, dtype=np.float64)
        n = len(self.t)
        self.values: dict[str, Any] = {"TimeUS": np.round(self.t * 1e6)}
        for c in self.columns[1:]:
            v = values.get(c, 0.0)
            if isinstance(v, (str, bytes)) or (isinstance(v, np.ndarray) and v.dtype == object):
                self.values[c] = np.broadcast_to(np.asarray(v, dtype=object), (n,))
            elif isinstance(v, list) and v and isinstance(v[0], str):
                self.values[c] = np.asarray(v, dtype=object)
            else:
                self.values[c] = np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))

    def __len__(self) -> int:
        return len(self.t)

    def packed(self) -> np.ndarray:
        dt = _struct_dtype(self.fmt, self.columns)
        arr = np.zeros(len(self.t), dtype=dt)
        for c, ch in zip(self.columns, self.fmt):
            v = self.values[c]
            kind, mult = FORMAT_DTYPES[ch]
            if ch in STRING_FORMATS:
                size = np.dtype(kind).itemsize
                arr[c] = [str(s).encode("utf-8")[:size] for s in v]
            elif np.dtype(kind).kind == "f":
                arr[c] = np.asarray(v, dtype=np.float64)
            else:
                scale = 1.0 / mult if mult else 1.0
                arr[c] = to_int(np.asarray(v, dtype=np.float64), np.dtype(kind), scale=scale)
        return arr

    def text_lines(self) -> list[str]:
        cols: list[list[str]] = []
        for c, ch in zip(self.columns, self.fmt):
            v = self.values[c]
            if ch in STRING_FORMATS:
                # the text reader splits on commas and drops lines ending in an empty field
                cols.append([str(s).replace(",", ";").strip() or "-" for s in v])
                continue
            a = np.asarray(v, dtype=np.float64)
            kind, mult = FORMAT_DTYPES[ch]
            if ch == "L":
                q = to_int(a, np.int32, scale=1e7).astype(np.float64) / 1e7
                cols.append([f"{x:.7f}" for x in q.tolist()])
            elif mult:
                q = to_int(a, np.dtype(kind), scale=1.0 / mult).astype(np.float64) * mult
                cols.append([f"{x:.2f}" for x in q.tolist()])
            elif np.dtype(kind).kind == "f":
                if kind == "<f4":
                    cols.append([repr(x) for x in a.astype(np.float32).tolist()])
                else:
                    cols.append([repr(x) for x in a.tolist()])
            else:
                cols.append([str(x) for x in to_int(a, np.dtype(kind)).tolist()])
        prefix = self.name
        return [", ".join((prefix, *row)) for row in zip(*cols)]


def _build_messages(flight: Flight) -> tuple[list[_Msg], list[_Msg]]:
    """(definition-like messages at the start, data messages) for a Flight."""
    t0 = flight.time_span_s[0]
    if not np.isfinite(t0):
        raise InputError("flight has no samples to write")
    if t0 < 0:
        raise InputError(f"flight starts at t = {t0:.3f} s: DataFlash TimeUS cannot be negative")
    t_start = np.array([t0])
    head: list[_Msg] = []
    data: list[_Msg] = []
    params: dict[str, float] = {}
    extra_params = (
        flight.meta.extra.get("params", {}) if isinstance(flight.meta.extra, dict) else {}
    )
    for k, v in dict(extra_params).items():
        try:
            params[str(k)[:16]] = float(v)
        except (TypeError, ValueError):
            continue
    if flight.has("actuators"):
        params.setdefault("MOT_PWM_MIN", 1000.0)
        params.setdefault("MOT_PWM_MAX", 2000.0)
    lo, hi = _pwm_range(params)
    vehicle = flight.meta.vehicle or "ArduCopter"
    fw = flight.meta.firmware or "V4.5.7 (tarspot)"
    fws = fw if fw.startswith(vehicle) else f"{vehicle} {fw}"
    head.append(
        _Msg("VER", t_start, BT=0, BST=0, Maj=4, Min=5, Pat=7, FWT=255, GH=0, FWS=fws, APJ=0)
    )
    head.append(_Msg("MSG", t_start, Message=fws[:64]))
    cu = flight.controls_unit
    if flight.has("controls") and cu and cu != "normalised":
        head.append(_Msg("MSG", t_start, Message=f"tarspot: controls_unit={quote_unit(cu)}"[:64]))
    mode = flight.meta.extra.get("mode_num", 3) if isinstance(flight.meta.extra, dict) else 3
    head.append(_Msg("MODE", t_start, Mode=mode, ModeNum=mode, Rsn=0))
    if params:
        names = sorted(params)
        head.append(
            _Msg(
                "PARM",
                np.full(len(names), t0),
                Name=np.array(names, dtype=object),
                Value=np.array([params[n] for n in names]),
                Default=np.array([params[n] for n in names]),
            )
        )
    if flight.origin is not None:
        o = flight.origin
        head.append(
            _Msg(
                "ORGN",
                np.array([t0, t0]),
                Type=np.array([0.0, 1.0]),
                Lat=o.lat_deg,
                Lng=o.lon_deg,
                Alt=o.alt_m,
            )
        )

    att = flight.attitude
    sp = flight.setpoints
    if flight.has("gps"):
        g = flight.gps
        wk, ms = utc_to_gps(col(g, "utc_s"))
        fix = col(g, "fix_type", 3.0)
        data.append(
            _Msg(
                "GPS",
                g["t_s"].to_numpy(),
                I=0,
                Status=np.where(np.isfinite(fix) & (fix >= 2), fix, 1.0),
                GMS=ms,
                GWk=wk,
                NSats=col(g, "satellites", 0.0),
                HDop=col(g, "hdop", 99.99),
                Lat=col(g, "lat_deg", 0.0),
                Lng=col(g, "lon_deg", 0.0),
                Alt=col(g, "alt_m", 0.0),
                Spd=col(g, "speed_m_s", 0.0),
                GCrs=np.degrees(_course_rad(g)) % 360.0,
                VZ=np.nan_to_num(col(g, "vd_m_s")),
                Yaw=0.0,
                U=1,
            )
        )
    if flight.has("global_position"):
        gp = flight.global_position
        rel_origin = col(gp, "alt_m") - (flight.origin.alt_m if flight.origin else np.nan)
        data.append(
            _Msg(
                "POS",
                gp["t_s"].to_numpy(),
                Lat=col(gp, "lat_deg"),
                Lng=col(gp, "lon_deg"),
                Alt=col(gp, "alt_m"),
                RelHomeAlt=col(gp, "rel_alt_m"),
                RelOriginAlt=rel_origin,
            )
        )
    if flight.has("attitude"):
        ta = att["t_s"].to_numpy()
        des_yaw = (
            interp_to(ta, sp["t_s"].to_numpy(), col(sp, "yaw_rad"), circular=True)
            if flight.has("setpoints")
            else np.full(len(ta), np.nan)
        )
        data.append(
            _Msg(
                "ATT",
                ta,
                DesRoll=np.degrees(col(att, "roll_sp_rad")),
                Roll=np.degrees(col(att, "roll_rad")),
                DesPitch=np.degrees(col(att, "pitch_sp_rad")),
                Pitch=np.degrees(col(att, "pitch_rad")),
                DesYaw=np.degrees(des_yaw) % 360.0,
                Yaw=np.degrees(col(att, "yaw_rad")) % 360.0,
                AEKF=3,
            )
        )
    if flight.has("rates") or flight.has("controls"):
        # RATE carries both; without body rates it is written at the control instants
        r = flight.rates if flight.has("rates") else flight.controls[["t_s"]]
        tr = r["t_s"].to_numpy()
        c = flight.controls
        tc = c["t_s"].to_numpy()
        outs = {
            k: interp_to(tr, tc, col(c, s))
            for k, s in (("ROut", "roll"), ("POut", "pitch"), ("YOut", "yaw"))
        }
        data.append(
            _Msg(
                "RATE",
                tr,
                RDes=np.degrees(col(r, "p_sp_rad_s")),
                R=np.degrees(col(r, "p_rad_s")),
                PDes=np.degrees(col(r, "q_sp_rad_s")),
                P=np.degrees(col(r, "q_rad_s")),
                YDes=np.degrees(col(r, "r_sp_rad_s")),
                Y=np.degrees(col(r, "r_rad_s")),
                ADes=np.nan,
                A=np.nan,
                AOut=np.nan,
                **outs,
            )
        )
    pos = flight.position
    vel = flight.velocity
    if flight.has("controls"):
        c = flight.controls
        tc = c["t_s"].to_numpy()
        data.append(
            _Msg(
                "CTUN",
                tc,
                ThI=np.nan,
                ABst=0.0,
                ThO=col(c, "thrust"),
                ThH=np.nan,
                DAlt=-interp_to(tc, sp["t_s"].to_numpy(), col(sp, "down_m")),
                Alt=-interp_to(tc, pos["t_s"].to_numpy(), col(pos, "down_m")),
                BAlt=np.nan,
                DSAlt=np.nan,
                SAlt=np.nan,
                TAlt=np.nan,
                DCRt=0.0,
                CRt=-interp_to(tc, vel["t_s"].to_numpy(), col(vel, "vd_m_s")) * 100.0,
            )
        )
    if flight.has("setpoints"):
        ts = sp["t_s"].to_numpy()
        for a, key, vkey in (
            ("N", "north_m", "vn_m_s"),
            ("E", "east_m", "ve_m_s"),
            ("D", "down_m", "vd_m_s"),
        ):
            tp = col(sp, key)
            data.append(
                _Msg(
                    "PSC" + a,
                    ts,
                    **{
                        "DP" + a: tp,
                        "TP" + a: tp,
                        "P" + a: interp_to(ts, pos["t_s"].to_numpy(), col(pos, key)),
                        "DV" + a: np.nan,
                        "TV" + a: col(sp, vkey),
                        "V" + a: interp_to(ts, vel["t_s"].to_numpy(), col(vel, vkey)),
                        "DA" + a: np.nan,
                        "TA" + a: np.nan,
                        "A" + a: np.nan,
                    },
                )
            )
    if flight.has("position"):
        tp = pos["t_s"].to_numpy()
        ta = att["t_s"].to_numpy()
        tv = vel["t_s"].to_numpy()
        vd = interp_to(tp, tv, col(vel, "vd_m_s"))
        data.append(
            _Msg(
                "XKF1",
                tp,
                C=0,
                Roll=np.degrees(interp_to(tp, ta, col(att, "roll_rad"))),
                Pitch=np.degrees(interp_to(tp, ta, col(att, "pitch_rad"))),
                Yaw=np.degrees(interp_to(tp, ta, col(att, "yaw_rad"), circular=True)) % 360.0,
                VN=interp_to(tp, tv, col(vel, "vn_m_s")),
                VE=interp_to(tp, tv, col(vel, "ve_m_s")),
                VD=vd,
                dPD=vd,
                PN=col(pos, "north_m"),
                PE=col(pos, "east_m"),
                PD=col(pos, "down_m"),
                GX=0.0,
                GY=0.0,
                GZ=0.0,
                OH=0.0,
            )
        )
    if flight.has("imu"):
        im = flight.imu
        ti = im["t_s"].to_numpy()
        hz = round(1.0 / np.median(np.diff(ti))) if len(ti) > 2 else 0
        data.append(
            _Msg(
                "IMU",
                ti,
                I=0,
                GyrX=col(im, "gx_rad_s"),
                GyrY=col(im, "gy_rad_s"),
                GyrZ=col(im, "gz_rad_s"),
                AccX=col(im, "ax_m_s2"),
                AccY=col(im, "ay_m_s2"),
                AccZ=col(im, "az_m_s2"),
                EG=0,
                EA=0,
                T=25.0,
                GH=1,
                AH=1,
                GHz=hz,
                AHz=hz,
            )
        )
    if flight.has("actuators"):
        ac = flight.actuators
        ms_cols = actuator_columns(ac)[:14]
        vals: dict[str, Any] = {f"C{i}": 0.0 for i in range(1, 15)}
        for k in ms_cols:
            v = col(ac, k)
            vals[f"C{int(k[1:])}"] = np.where(
                np.isfinite(v), lo + np.clip(v, 0, 1) * (hi - lo), 0.0
            )
        data.append(_Msg("RCOU", ac["t_s"].to_numpy(), **vals))
    if flight.has("triggers"):
        tr_df = flight.triggers
        tt = tr_df["t_s"].to_numpy()
        wk, ms = utc_to_gps(col(tr_df, "utc_s"))
        alt = col(tr_df, "alt_m")
        rel = (
            col(tr_df, "rel_alt_m")
            if "rel_alt_m" in tr_df
            else alt - (flight.origin.alt_m if flight.origin else np.nan)
        )

        def trig_angle(c: str) -> np.ndarray:
            if c in tr_df:
                return col(tr_df, c)
            return interp_to(tt, att["t_s"].to_numpy(), col(att, c), circular=c == "yaw_rad")

        base = dict(
            I=0,
            Img=col(tr_df, "seq", 0.0),
            GPSTime=ms,
            GPSWeek=wk,
            Lat=col(tr_df, "lat_deg", 0.0),
            Lng=col(tr_df, "lon_deg", 0.0),
            Alt=alt,
            RelAlt=rel,
            GPSAlt=alt,
            R=np.degrees(trig_angle("roll_rad")),
            P=np.degrees(trig_angle("pitch_rad")),
            Y=np.degrees(trig_angle("yaw_rad")) % 360.0,
        )
        data.append(_Msg("TRIG", tt, **base))
        data.append(_Msg("CAM", tt, **base))
    return head, data


def _definition_names(head: list[_Msg], data: list[_Msg]) -> list[str]:
    names = ["FMT", "UNIT", "MULT", "FMTU"]
    for m in (*head, *data):
        if m.name not in names:
            names.append(m.name)
    return names


def _preamble_msgs(names: list[str], t0: float) -> list[_Msg]:
    t = np.array([t0])
    out = [
        _Msg(
            "UNIT",
            np.full(len(UNITS), t0),
            Id=np.array([float(ord(u)) for u, _ in UNITS]),
            Label=np.array([lab for _, lab in UNITS], dtype=object),
        ),
        _Msg(
            "MULT",
            np.full(len(MULTS), t0),
            Id=np.array([float(ord(u)) for u, _ in MULTS]),
            Mult=np.array([m for _, m in MULTS]),
        ),
    ]
    fmtu_t, fmtu_id, fmtu_u, fmtu_m = [], [], [], []
    for name in names:
        if name == "FMT":
            continue
        tid, _fmt, columns = MESSAGES[name]
        um = [_unit_mult(c, name) for c in columns.split(",")]
        fmtu_t.append(t0)
        fmtu_id.append(float(tid))
        fmtu_u.append("".join(u for u, _ in um))
        fmtu_m.append("".join(m for _, m in um))
    out.append(
        _Msg(
            "FMTU",
            np.array(fmtu_t),
            FmtType=np.array(fmtu_id),
            UnitIds=np.array(fmtu_u, dtype=object),
            MultIds=np.array(fmtu_m, dtype=object),
        )
    )
    del t
    return out


def encode_bin(flight: Flight) -> bytes:
    """The bytes of a DataFlash ``.bin`` log for ``flight`` (ArduCopter 4.x message layouts)."""
    head, data = _build_messages(flight)
    names = _definition_names(head, data)
    t0 = float(flight.time_span_s[0])
    prefix = bytearray()
    for name in names:
        tid, fmt, columns = MESSAGES[name]
        prefix += _fmt_record(tid, name, fmt, columns)
    for m in (*_preamble_msgs(names, t0), *head):
        recs = records_from_struct(HEAD + bytes([m.tid]), m.packed())
        prefix += recs.tobytes()
    blocks = [(records_from_struct(HEAD + bytes([m.tid]), m.packed()), m.t) for m in data if len(m)]
    return interleave(blocks, prefix=bytes(prefix))


def encode_text(flight: Flight) -> str:
    """A DataFlash text log in the well-formed subset pymavlink's ``DFReader_text`` reads exactly.

    Every line is ``NAME, v1, v2, ...`` with ``", "`` separators; FMT columns are joined with plain
    commas; string fields never contain commas and are never empty (an empty trailing field makes
    ``DFReader_text`` drop the line); integers are integer literals; UNIT entries with an empty label
    are left out for the same reason.
    """
    head, data = _build_messages(flight)
    names = _definition_names(head, data)
    t0 = float(flight.time_span_s[0])
    lines: list[str] = []
    for name in names:
        tid, fmt, columns = MESSAGES[name]
        length = 3 + _struct_dtype(fmt, columns.split(",")).itemsize
        lines.append(f"FMT, {tid}, {length}, {name}, {fmt}, {columns}")
    pre = _preamble_msgs(names, t0)
    unit = pre[0]
    keep = np.array([bool(str(s)) for s in unit.values["Label"]])
    unit.t = unit.t[keep]
    unit.values = {k: np.asarray(v)[keep] for k, v in unit.values.items()}
    for m in (*pre, *head):
        lines.extend(m.text_lines())
    per_type = [(m.text_lines(), m.t) for m in data if len(m)]
    if per_type:
        times = np.concatenate([t for _, t in per_type])
        which = np.concatenate([np.full(len(t), i) for i, (_, t) in enumerate(per_type)])
        order = np.lexsort((np.arange(len(times)), which, times))
        flat: list[str] = [s for ls, _ in per_type for s in ls]
        lines.extend(flat[i] for i in order.tolist())
    return "\n".join(lines) + "\n"


def write_bin(flight: Flight, path: Path, *, overwrite: bool = True) -> Path:
    """Write ``flight`` as a DataFlash ``.bin`` (atomically)."""
    from tarspot.atomic import write_bytes

    return write_bytes(path, encode_bin(flight), overwrite=overwrite)


def write_text(flight: Flight, path: Path, *, overwrite: bool = True) -> Path:
    """Write ``flight`` as a DataFlash text ``.log`` (atomically)."""
    from tarspot.atomic import write_text as _wt

    return _wt(path, encode_text(flight), overwrite=overwrite)
