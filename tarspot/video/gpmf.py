"""GPMF (GoPro Metadata Format) KLV parsing and telemetry on the video clock.

GPMF is a big-endian key-length-value format: an 8-byte header (FourCC, type char, struct size,
repeat count), then ``size * repeat`` data bytes padded to 32 bits. Type ``\\0`` nests further KLVs
(``DEVC`` -> ``STRM`` -> modifiers and data). Each ``gpmd`` track sample ("payload", ~1 s) is one
``DEVC`` tree; its time span on the video clock comes from the MP4 sample table (the reader passes
it in with every payload).

Sample times inside a payload:

* ``STMP`` present (HERO6 and later, all streams): ``STMP`` is the microsecond camera-clock time of
  the payload's first sample. Samples ``j`` of payload ``k`` are at ``STMP_k + j / rate`` where
  ``rate`` is a least-squares fit of ``STMP`` against cumulative sample counts. The camera clock is
  put on the video clock with one offset per device: the first ``SHUT`` sample (one per frame, so
  it is the first frame's exposure) is the first payload's start; without ``SHUT``, the device's
  earliest ``STMP`` is.
* no ``STMP``: ``GetGPMFSampleRate``'s precise method: a least-squares line through the cumulative
  count (``TSMP``, or the running sum of repeats) at each payload's end time; sample ``i`` is at
  ``(i + 0.5 - n0) / rate`` (``count(t) = rate * t + n0``).
* ``TIMO`` (seconds the data lags) is subtracted.

Values are divided by ``SCAL`` (one divisor or one per element). IMU channels are reordered and
negated per ``ORIN`` (input channel labels, lower case = negated; when an ``MTRX`` is given it is
applied first and ``ORIO`` labels its output); without ``ORIN`` the documented per-model order is
used (HERO5: Z, X, Y; HERO6 and later: Y, -X, Z).
"""

from __future__ import annotations

import logging
import math
import re
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import FormatError

log = logging.getLogger(__name__)

__all__ = [
    "KLV",
    "Payload",
    "StreamInfo",
    "Telemetry",
    "decode_values",
    "merge_telemetry",
    "parse_gpsu",
    "parse_payload",
    "parse_telemetry",
    "walk",
]

#: numpy dtype (big-endian) for each GPMF type char; ``None`` = string-like or special.
_DTYPES: dict[str, str] = {
    "b": ">i1",
    "B": ">u1",
    "d": ">f8",
    "f": ">f4",
    "j": ">i8",
    "J": ">u8",
    "l": ">i4",
    "L": ">u4",
    "q": ">i4",  # Q15.16 fixed point
    "Q": ">i8",  # Q31.32 fixed point
    "s": ">i2",
    "S": ">u2",
}
_SIZES = {"b": 1, "B": 1, "c": 1, "d": 8, "f": 4, "F": 4, "G": 16, "j": 8, "J": 8}
_SIZES.update({"l": 4, "L": 4, "q": 4, "Q": 8, "s": 2, "S": 2, "U": 16})

#: Keys that modify the data that follows them inside a STRM (sticky within the stream).
MODIFIERS = frozenset(
    {
        "STNM",
        "SCAL",
        "SIUN",
        "UNIT",
        "TYPE",
        "TSMP",
        "STMP",
        "TIMO",
        "EMPT",
        "TMPC",
        "ORIN",
        "ORIO",
        "MTRX",
        "RMRK",
        "QUAN",
        "VERS",
        "FACE",
    }
)
#: Per-payload side values of the GPS stream, never scaled by the stream's SCAL.
_UNSCALED = frozenset({"GPSU", "GPSF", "GPSP", "GPSA"})

_GPSU_RE = re.compile(r"^(\d{2})(\d{2})(\d{2})(\d{2})(\d{2})(\d{2})(?:\.(\d{1,3}))?$")
_GPS_EPOCH_2000 = 946_684_800.0  # 2000-01-01T00:00:00Z in Unix seconds


@dataclass(frozen=True)
class KLV:
    """One GPMF entry.

    Attributes
    ----------
    key : str
        FourCC (e.g. ``"GYRO"``).
    type : str
        Type char (``"s"``, ``"f"``, ``"c"``, ``"?"``...); ``"\\0"`` for a nest.
    size : int
        Struct size: bytes per sample.
    repeat : int
        Number of samples.
    data : bytes
        The ``size * repeat`` data bytes (padding removed).
    children : tuple of KLV
        Nested entries when ``type == "\\0"``.
    """

    key: str
    type: str
    size: int
    repeat: int
    data: bytes
    children: tuple[KLV, ...] = ()

    @property
    def nested(self) -> bool:
        return self.type == "\0"

    def find(self, key: str) -> KLV | None:
        """The first direct child with FourCC ``key``."""
        for c in self.children:
            if c.key == key:
                return c
        return None

    def values(self, type_spec: str | None = None) -> Any:
        """Decoded values: see :func:`decode_values`."""
        return decode_values(self, type_spec)

    def text(self) -> str:
        """The data as an ASCII string (for ``c``/``U``/``F`` entries), NULs stripped."""
        return self.data.decode("latin-1").rstrip("\0 ").strip("\0")


@dataclass(frozen=True)
class Payload:
    """One ``gpmd`` sample: its bytes and its span on the video clock (s)."""

    data: bytes
    t_in_s: float
    t_out_s: float


def parse_payload(data: bytes, *, strict: bool = True) -> list[KLV]:
    """Parse a GPMF buffer (one payload) into its top-level KLVs, nests parsed recursively.

    Parameters
    ----------
    data : bytes
        The payload bytes (starts with ``DEVC`` on GoPro cameras).
    strict : bool
        Raise :class:`~tarspot.errors.FormatError` on a malformed or truncated entry. When False,
        parsing stops at the first bad entry and what was read is returned.
    """
    out: list[KLV] = []
    _parse_into(memoryview(bytes(data)), 0, len(data), out, strict, 0)
    return out


def _parse_into(
    buf: memoryview, pos: int, end: int, out: list[KLV], strict: bool, depth: int
) -> bool:
    """Parse KLVs in ``buf[pos:end]`` into ``out``; return False when stopped by an error."""
    if depth > 16:
        if strict:
            raise FormatError("GPMF nesting deeper than 16 levels")
        return False
    while pos + 8 <= end:
        raw_key = bytes(buf[pos : pos + 4])
        if raw_key == b"\0\0\0\0":  # zero padding at the end of a payload
            break
        try:
            key = raw_key.decode("ascii")
        except UnicodeDecodeError:
            key = ""
        if len(key) != 4 or not all(ch.isalnum() or ch in " _" for ch in key):
            if strict:
                raise FormatError(f"GPMF: invalid FourCC {raw_key!r} at byte {pos}")
            return False
        type_char = chr(buf[pos + 4])
        size = buf[pos + 5]
        repeat = struct.unpack(">H", bytes(buf[pos + 6 : pos + 8]))[0]
        n = size * repeat
        start = pos + 8
        if start + n > end:
            if strict:
                raise FormatError(
                    f"GPMF: {key} claims {n} bytes but only {end - start} remain (truncated payload)"
                )
            return False
        payload = bytes(buf[start : start + n])
        children: tuple[KLV, ...] = ()
        if type_char == "\0":
            kids: list[KLV] = []
            ok = _parse_into(buf, start, start + n, kids, strict, depth + 1)
            children = tuple(kids)
            out.append(KLV(key, type_char, size, repeat, payload, children))
            if not ok:
                return False
        else:
            out.append(KLV(key, type_char, size, repeat, payload))
        pos = start + ((n + 3) & ~3)
    return True


def walk(klvs: Iterable[KLV]) -> Iterable[KLV]:
    """Every KLV in the trees, depth-first."""
    for k in klvs:
        yield k
        if k.children:
            yield from walk(k.children)


def _struct_dtype(type_spec: str) -> np.dtype[Any]:
    """A structured numpy dtype for a ``TYPE`` string such as ``"lllllllSS"``."""
    fields = []
    i = 0
    spec = type_spec
    # TYPE may use [n] repetition (e.g. "f[4]"); expand it.
    expanded = ""
    while i < len(spec):
        ch = spec[i]
        if i + 1 < len(spec) and spec[i + 1] == "[":
            close = spec.index("]", i)
            expanded += ch * int(spec[i + 2 : close])
            i = close + 1
        else:
            expanded += ch
            i += 1
    for j, ch in enumerate(expanded):
        if ch in _DTYPES:
            fields.append((f"f{j}", _DTYPES[ch]))
        elif ch in _SIZES:
            fields.append((f"f{j}", f"S{_SIZES[ch]}"))
        else:
            raise FormatError(f"GPMF: unknown type {ch!r} in TYPE {type_spec!r}")
    return np.dtype(fields)


def decode_values(k: KLV, type_spec: str | None = None) -> Any:
    """Decode a KLV's data.

    Returns
    -------
    numpy.ndarray, float64, shape (repeat, elements)
        For numeric types (and ``?`` with a ``TYPE`` spec whose fields are all numeric); Q15.16 and
        Q31.32 are converted to floats. Not yet scaled by ``SCAL``.
    list of str
        For ``c`` (one string per sample), ``U`` (16-char UTC strings) and ``F`` (FourCCs).
    bytes
        For ``G`` (IDs), nests, and complex types without a usable ``TYPE``.
    """
    t = k.type
    if k.repeat == 0 or k.size == 0:
        if t in _DTYPES:
            return np.zeros((0, max(k.size // _SIZES[t], 1)))
        return [] if t in ("c", "U", "F") else b""
    if t in _DTYPES:
        item = _SIZES[t]
        per = k.size // item
        if per == 0 or k.size % item:
            raise FormatError(f"GPMF: {k.key} struct size {k.size} not a multiple of type {t!r}")
        arr = np.frombuffer(k.data, dtype=_DTYPES[t]).astype(np.float64)
        if t == "q":
            arr = arr / 65536.0
        elif t == "Q":
            arr = arr / 4294967296.0
        return arr.reshape(k.repeat, per)
    if t == "c":
        if k.repeat == 1 or k.size > 1:
            return [
                k.data[i * k.size : (i + 1) * k.size].decode("latin-1").rstrip("\0 ")
                for i in range(k.repeat)
            ]
        return [k.data.decode("latin-1").rstrip("\0 ")]
    if t == "U":
        return [k.data[i : i + 16].decode("latin-1") for i in range(0, len(k.data), 16)]
    if t == "F":
        return [k.data[i : i + 4].decode("latin-1") for i in range(0, len(k.data), 4)]
    if t == "?" and type_spec:
        dt = _struct_dtype(type_spec)
        if dt.itemsize != k.size:
            raise FormatError(
                f"GPMF: {k.key} TYPE {type_spec!r} is {dt.itemsize} bytes, struct size {k.size}"
            )
        rec = np.frombuffer(k.data, dtype=dt)
        names = dt.names or ()
        if all(dt.fields is not None and dt.fields[n][0].kind in "iuf" for n in names):
            cols = [rec[n].astype(np.float64) for n in names]
            return np.stack(cols, axis=1) if cols else np.zeros((k.repeat, 0))
        return rec
    return k.data


def parse_gpsu(text: str) -> float | None:
    """``yymmddhhmmss.sss`` (GPSU) -> Unix seconds UTC, or None when malformed or implausible."""
    s = text.strip("\0 ")
    m = _GPSU_RE.match(s)
    if not m:
        return None
    yy, mo, dd, hh, mi, ss = (int(g) for g in m.groups()[:6])
    frac = m.group(7) or ""
    if not (1 <= mo <= 12 and 1 <= dd <= 31 and hh <= 23 and mi <= 59 and ss <= 60):
        return None
    try:
        ts = pd.Timestamp(year=2000 + yy, month=mo, day=dd, hour=hh, minute=mi, tz="UTC")
    except ValueError:
        return None
    return float(ts.timestamp()) + ss + (float("0." + frac) if frac else 0.0)


# ------------------------------------------------------------------------------ telemetry


@dataclass(frozen=True)
class StreamInfo:
    """Summary of one telemetry stream (one FourCC of one device)."""

    device: str
    fourcc: str
    name: str
    count: int
    rate_hz: float | None
    units: str
    timing: str  # "STMP", "TSMP" or "payload"


@dataclass(frozen=True)
class Telemetry:
    """GPMF telemetry of a video, every time on the (joined) video clock in seconds.

    DataFrames (all float64, ``t_s`` strictly increasing):

    ``gyro``      ``t_s, x_rad_s, y_rad_s, z_rad_s`` camera angular rate, camera axes after ORIN
    ``accl``      ``t_s, x_m_s2, y_m_s2, z_m_s2`` camera acceleration (same axes)
    ``gps``       ``t_s, lat_deg, lon_deg, alt_m, speed2d_m_s, speed3d_m_s, fix, dop`` (``fix``
                  0 none / 2 2D / 3 3D from GPSF or GPS9; ``dop`` = GPSP/100); GPS9 adds ``utc_s``
    ``gpsu``      ``t_s, utc_s, fix`` one row per payload with a valid UTC stamp; ``t_s`` is the
                  time of the payload's first GPS sample (payload start if it has none)
    ``shutter``   ``t_s, exposure_s`` one per frame
    ``iso``       ``t_s, iso``
    ``cori``      ``t_s, w, x, y, z`` camera orientation quaternion (per frame)
    ``iori``      ``t_s, w, x, y, z`` image orientation relative to the camera body (per frame)

    Attributes
    ----------
    device : str
        Name (DVNM) of the camera device.
    model : str
        Camera model (``MINF``/``DVNM``), ``""`` when unknown.
    devices : tuple of str
        All device names seen.
    streams : dict[str, StreamInfo]
        Every data stream seen, keyed ``"DEVICE/FOURCC"``.
    extra : dict[str, pandas.DataFrame]
        Numeric streams not mapped above (other devices, GRAV, ...), keyed like ``streams``,
        columns ``t_s, v0 .. vN`` (scaled).
    n_payloads, bad_payloads : int
        Payloads read / payloads that could not be parsed fully.
    warnings : tuple of str
    """

    gyro: pd.DataFrame
    accl: pd.DataFrame
    gps: pd.DataFrame
    gpsu: pd.DataFrame
    shutter: pd.DataFrame
    iso: pd.DataFrame
    cori: pd.DataFrame
    iori: pd.DataFrame
    device: str = ""
    model: str = ""
    devices: tuple[str, ...] = ()
    streams: dict[str, StreamInfo] = field(default_factory=dict)
    extra: dict[str, pd.DataFrame] = field(default_factory=dict)
    n_payloads: int = 0
    bad_payloads: int = 0
    warnings: tuple[str, ...] = ()

    @classmethod
    def from_frames(cls, **kwargs: Any) -> Telemetry:
        """A Telemetry from some DataFrames (missing streams empty); for tests and adapters."""
        frames = {name: kwargs.pop(name, None) for name in _COLS}
        filled: dict[str, Any] = {
            k: (_empty(k) if v is None else v.reset_index(drop=True)) for k, v in frames.items()
        }
        return cls(**filled, **kwargs)

    @property
    def gps_lock_fraction(self) -> float | None:
        """Fraction of GPS samples with a 2D/3D fix (None without GPS)."""
        if len(self.gps) == 0:
            return None
        return float(np.mean(self.gps["fix"].to_numpy() >= 2))

    def utc_span(self) -> tuple[float, float] | None:
        """(first, last) UTC of locked GPSU stamps (Unix s), or None."""
        g = self.gpsu[self.gpsu["fix"] >= 2] if len(self.gpsu) else self.gpsu
        if len(g) == 0:
            return None
        return float(g["utc_s"].iloc[0]), float(g["utc_s"].iloc[-1])


_COLS = {
    "gyro": ("x_rad_s", "y_rad_s", "z_rad_s"),
    "accl": ("x_m_s2", "y_m_s2", "z_m_s2"),
    "gps": ("lat_deg", "lon_deg", "alt_m", "speed2d_m_s", "speed3d_m_s", "fix", "dop"),
    "gpsu": ("utc_s", "fix"),
    "shutter": ("exposure_s",),
    "iso": ("iso",),
    "cori": ("w", "x", "y", "z"),
    "iori": ("w", "x", "y", "z"),
}


def _empty(name: str, extra: Sequence[str] = ()) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in ("t_s", *_COLS[name], *extra)})


@dataclass
class _Chunk:
    """One payload's worth of one stream."""

    payload: int
    t_in: float
    t_out: float
    values: Any  # ndarray (n, e) or list[str]
    n: int
    stmp_us: float | None
    tsmp: float | None
    timo: float
    side: dict[str, Any]  # other entries of the same STRM in this payload (GPSF, GPSU...)
    orin: str | None
    orio: str | None
    mtrx: np.ndarray | None
    name: str
    units: str


@dataclass
class _Device:
    name: str
    dvid: str
    streams: dict[str, list[_Chunk]] = field(default_factory=dict)


def _scale(values: np.ndarray, scal: np.ndarray | None) -> np.ndarray:
    if scal is None or values.size == 0:
        return values
    s = scal.reshape(-1)
    s = np.where(s == 0, 1.0, s)
    if s.size == 1:
        return values / s[0]
    if s.size == values.shape[1]:
        return values / s[None, :]
    return values  # mismatched SCAL: leave raw rather than guess


def _extract(
    klvs: list[KLV], k: int, t_in: float, t_out: float, devices: dict[str, _Device]
) -> None:
    for dev in klvs:
        if dev.key != "DEVC" or not dev.nested:
            continue
        dvid_k = dev.find("DVID")
        dvnm_k = dev.find("DVNM")
        dvid = ""
        if dvid_k is not None:
            v = dvid_k.values()
            dvid = (
                str(int(v[0, 0]))
                if isinstance(v, np.ndarray) and v.size
                else str(v[0] if v else "")
            )
        name = dvnm_k.text() if dvnm_k is not None else ""
        devkey = dvid or name or "0"
        d = devices.setdefault(devkey, _Device(name=name or f"device {devkey}", dvid=dvid))
        for strm in dev.children:
            if strm.key != "STRM" or not strm.nested:
                continue
            mods: dict[str, KLV] = {}
            datas: list[tuple[KLV, dict[str, KLV]]] = []
            for e in strm.children:
                if e.key in MODIFIERS:
                    mods[e.key] = e
                elif not e.nested:
                    datas.append((e, dict(mods)))
            if not datas:
                continue
            # The stream's main data is the last data entry; the others are side values.
            main, mmods = datas[-1]
            side: dict[str, Any] = {}
            for e, _ in datas[:-1]:
                try:
                    side[e.key] = e.values()
                except FormatError:
                    continue
            tspec = mmods["TYPE"].text() if "TYPE" in mmods else None
            try:
                vals = main.values(tspec)
            except FormatError as exc:
                log.debug("payload %d: %s", k, exc)
                continue
            if isinstance(vals, np.ndarray) and vals.dtype.names is None:
                scal = mmods.get("SCAL")
                scal_v = None
                if scal is not None and scal.type in _DTYPES:
                    scal_v = scal.values()
                if main.key not in _UNSCALED:
                    vals = _scale(vals, scal_v)
                n = vals.shape[0]
            elif isinstance(vals, list):
                n = len(vals)
            else:
                continue

            def _num(key: str, mods: dict[str, KLV] = mmods) -> float | None:
                kv = mods.get(key)
                if kv is None or kv.type not in _DTYPES:
                    return None
                a = kv.values()
                return float(a.reshape(-1)[0]) if a.size else None

            mtrx = None
            if "MTRX" in mmods and mmods["MTRX"].type in _DTYPES:
                m = mmods["MTRX"].values().reshape(-1)
                side_n = int(round(math.sqrt(m.size)))
                if side_n * side_n == m.size:
                    mtrx = m.reshape(side_n, side_n)
            units = ""
            for ukey in ("SIUN", "UNIT"):
                if ukey in mmods:
                    u = mmods[ukey].values()
                    units = ",".join(u) if isinstance(u, list) else ""
                    break
            chunk = _Chunk(
                payload=k,
                t_in=t_in,
                t_out=t_out,
                values=vals,
                n=n,
                stmp_us=_num("STMP"),
                tsmp=_num("TSMP"),
                timo=_num("TIMO") or 0.0,
                side=side,
                orin=mmods["ORIN"].text() if "ORIN" in mmods else None,
                orio=mmods["ORIO"].text() if "ORIO" in mmods else None,
                mtrx=mtrx,
                name=mmods["STNM"].text() if "STNM" in mmods else "",
                units=units,
            )
            d.streams.setdefault(main.key, []).append(chunk)


def _stmp_times(chunks: list[_Chunk]) -> tuple[np.ndarray, float] | None:
    """Camera-clock (s) time of every sample from STMP; None when STMP is not usable."""
    use = [c for c in chunks if c.n > 0]
    if not use or any(c.stmp_us is None for c in use):
        return None
    stmp = np.array([c.stmp_us for c in use], dtype=np.float64) / 1e6
    if np.any(np.diff(stmp) <= 0):
        return None
    counts = np.array([c.n for c in use], dtype=np.float64)
    start_idx = np.concatenate([[0.0], np.cumsum(counts)[:-1]])
    if len(use) >= 2:
        slope, _ = np.polyfit(start_idx, stmp, 1)  # seconds per sample
        dt = float(slope)
    else:
        dur = use[0].t_out - use[0].t_in
        dt = dur / use[0].n if use[0].n else 0.0
    if not (dt > 0):
        return None
    t = np.concatenate([s + np.arange(c.n) * dt for s, c in zip(stmp, use)])
    return t, 1.0 / dt


def _tsmp_times(chunks: list[_Chunk]) -> tuple[np.ndarray, float, str]:
    """Video-clock times from a least-squares fit of cumulative counts vs payload end times."""
    use = [c for c in chunks if c.n > 0]
    counts = np.array([c.n for c in use], dtype=np.float64)
    cum = np.cumsum(counts)
    tsmp = np.array([np.nan if c.tsmp is None else c.tsmp for c in use])
    timing = "payload"
    if np.all(np.isfinite(tsmp)) and np.all(np.diff(tsmp) > 0) and len(tsmp):
        # TSMP counts since the recording started; offset so the first payload starts at 0.
        cum = tsmp - (tsmp[0] - counts[0])
        timing = "TSMP"
    t_out = np.array([c.t_out for c in use])
    if len(use) >= 2:
        rate, n0 = np.polyfit(t_out, cum, 1)
    else:
        dur = use[0].t_out - use[0].t_in
        rate = use[0].n / dur if dur > 0 else float(use[0].n)
        n0 = use[0].n - rate * use[0].t_out
    if not (rate > 0):
        rate = float(cum[-1] / max(t_out[-1] - use[0].t_in, 1e-9))
        n0 = 0.0
    # Cumulative index of every sample present (a gap in TSMP leaves a gap in time too).
    present = np.concatenate([np.arange(c.n) + (cum[j] - c.n) for j, c in enumerate(use)])
    t = (present + 0.5 - n0) / rate
    return t, float(rate), timing


_DEFAULT_ORIN = {"HERO5": "ZXY"}


def _axis_map(values: np.ndarray, chunk: _Chunk, model: str) -> np.ndarray:
    """Reorder/negate 3-axis IMU channels to camera x, y, z."""
    if values.shape[1] != 3:
        return values
    v = values
    labels = chunk.orin
    if chunk.mtrx is not None and chunk.mtrx.shape == (3, 3):
        v = v @ chunk.mtrx.T
        labels = chunk.orio or "XYZ"
    if labels is None:
        labels = next((o for m, o in _DEFAULT_ORIN.items() if m in model.upper()), "YxZ")
    if len(labels) != 3 or {c.upper() for c in labels} != {"X", "Y", "Z"}:
        return v
    out = np.empty_like(v)
    for j, ch in enumerate(labels):
        axis = "XYZ".index(ch.upper())
        out[:, axis] = -v[:, j] if ch.islower() else v[:, j]
    return out


def _first(side: dict[str, Any], key: str) -> float | None:
    v = side.get(key)
    if isinstance(v, np.ndarray) and v.size:
        return float(v.reshape(-1)[0])
    return None


def parse_telemetry(
    payloads: Iterable[Payload], *, model: str = "", strict: bool = False
) -> Telemetry | None:
    """Parse ``gpmd`` payloads (in order) into :class:`Telemetry` on the video clock.

    Parameters
    ----------
    payloads : iterable of Payload
        Payload bytes with their video-clock spans (chapters already chained by the caller).
    model : str
        Camera model hint (from the MP4 header) used for default axis orders.
    strict : bool
        Raise on a malformed payload instead of counting it in ``bad_payloads``.

    Returns None when there is not a single parseable payload.
    """
    devices: dict[str, _Device] = {}
    warnings: list[str] = []
    n = bad = 0
    for k, p in enumerate(payloads):
        n += 1
        try:
            klvs = parse_payload(p.data, strict=True)
        except FormatError as exc:
            if strict:
                raise
            bad += 1
            log.debug("gpmd payload %d at %.3f s: %s", k, p.t_in_s, exc)
            klvs = parse_payload(p.data, strict=False)
        _extract(klvs, k, p.t_in_s, p.t_out_s, devices)
    if n == 0 or not devices:
        return None
    if bad:
        warnings.append(f"{bad} of {n} GPMF payloads were malformed (read up to the damage)")

    # Camera device: the one carrying the most camera streams; then DVID 1; then the first.
    wanted = ("GYRO", "ACCL", "SHUT", "GPS5", "GPS9", "ISOE", "ISOG", "CORI", "IORI", "GRAV")
    order = list(devices.values())

    def score(d: _Device) -> tuple[int, int, int]:
        return (sum(k in d.streams for k in wanted), int(d.dvid == "1"), -order.index(d))

    cam = max(devices.values(), key=score)
    model_name = model
    for d in devices.values():
        if not model_name and d is cam and d.name.upper().startswith(("HERO", "GOPRO", "MAX")):
            model_name = d.name

    out: dict[str, pd.DataFrame] = {name: _empty(name) for name in _COLS}
    streams: dict[str, StreamInfo] = {}
    extra: dict[str, pd.DataFrame] = {}

    for d in devices.values():
        # Per-device STMP -> video clock offset.
        cam_clock: dict[str, tuple[np.ndarray, float]] = {}
        for key, chunks in d.streams.items():
            r = _stmp_times(chunks)
            if r is not None:
                cam_clock[key] = r
        offset = 0.0
        if cam_clock:
            t0 = min(c.t_in for chunks in d.streams.values() for c in chunks)
            if "SHUT" in cam_clock and len(cam_clock["SHUT"][0]):
                anchor = float(cam_clock["SHUT"][0][0])
            else:
                anchor = min(float(v[0][0]) for v in cam_clock.values() if len(v[0]))
            offset = t0 - anchor

        for key, chunks in d.streams.items():
            use = [c for c in chunks if c.n > 0]
            skey = f"{d.name}/{key}"
            if not use:
                streams[skey] = StreamInfo(
                    d.name, key, chunks[0].name, 0, None, chunks[0].units, ""
                )
                continue
            if key in cam_clock:
                t_cam, rate = cam_clock[key]
                t = t_cam + offset
                timing = "STMP"
            else:
                t, rate, timing = _tsmp_times(use)
            timo = np.concatenate([np.full(c.n, c.timo) for c in use])
            t = t - timo
            streams[skey] = StreamInfo(
                d.name, key, use[0].name, int(len(t)), float(rate), use[0].units, timing
            )
            if isinstance(use[0].values, list):
                if key != "GPSU":
                    continue
            is_cam = d is cam
            if is_cam and key in ("GYRO", "ACCL"):
                vals = np.concatenate([_axis_map(c.values, c, model_name) for c in use])
                if vals.shape[1] != 3:
                    warnings.append(f"{key} has {vals.shape[1]} channels, expected 3")
                    continue
                name = key.lower()
                df = pd.DataFrame(vals, columns=list(_COLS[name]))
                df.insert(0, "t_s", t)
                out[name] = df
            elif is_cam and key in ("GPS5", "GPS9"):
                out["gps"], gpsu_rows, w = _gps_frames(key, use, t)
                warnings.extend(w)
                if key == "GPS9" or len(out["gpsu"]) == 0:
                    if gpsu_rows is not None and len(gpsu_rows):
                        out["gpsu"] = gpsu_rows
            elif is_cam and key == "SHUT":
                vals = np.concatenate([c.values for c in use])
                out["shutter"] = pd.DataFrame({"t_s": t, "exposure_s": vals[:, 0]})
            elif is_cam and key in ("ISOE", "ISOG"):
                vals = np.concatenate([c.values for c in use])
                out["iso"] = pd.DataFrame({"t_s": t, "iso": vals[:, 0]})
            elif is_cam and key in ("CORI", "IORI"):
                vals = np.concatenate([c.values for c in use])
                if vals.shape[1] == 4:
                    # int16 quaternions: the stream's SCAL (32767) is already applied when present.
                    if np.nanmax(np.abs(vals)) > 2.0:
                        vals = vals / 32767.0
                    df = pd.DataFrame(vals, columns=["w", "x", "y", "z"])
                    df.insert(0, "t_s", t)
                    out[key.lower()] = df
            elif isinstance(use[0].values, np.ndarray) and use[0].values.dtype.names is None:
                try:
                    vals = np.concatenate([c.values for c in use])
                except ValueError:
                    continue
                df = pd.DataFrame(vals, columns=[f"v{i}" for i in range(vals.shape[1])])
                df.insert(0, "t_s", t)
                extra[skey] = df

    # GPSU from GPS5 streams whose payloads carry it as a side value.
    if len(out["gpsu"]) == 0 or "GPS9" not in cam.streams:
        rows, w = _gpsu_from_side(cam, out["gps"])
        warnings.extend(w)
        if rows is not None:
            out["gpsu"] = rows
    for name, df in out.items():
        if len(df):
            df = df.sort_values("t_s", kind="stable")
            df = df[~df["t_s"].duplicated(keep="first")].reset_index(drop=True)
            out[name] = df
    return Telemetry(
        **out,
        device=cam.name,
        model=model_name,
        devices=tuple(d.name for d in devices.values()),
        streams=streams,
        extra=extra,
        n_payloads=n,
        bad_payloads=bad,
        warnings=tuple(warnings),
    )


def _gps_frames(
    key: str, use: list[_Chunk], t: np.ndarray
) -> tuple[pd.DataFrame, pd.DataFrame | None, list[str]]:
    warnings: list[str] = []
    vals = np.concatenate([c.values for c in use])
    if key == "GPS5":
        if vals.shape[1] < 5:
            return _empty("gps"), None, [f"GPS5 with {vals.shape[1]} elements ignored"]
        fix = np.concatenate(
            [np.full(c.n, np.nan if (f := _first(c.side, "GPSF")) is None else f) for c in use]
        )
        dop = np.concatenate(
            [
                np.full(c.n, np.nan if (p := _first(c.side, "GPSP")) is None else p / 100.0)
                for c in use
            ]
        )
        if np.all(np.isnan(fix)):
            fix = np.full(len(vals), 3.0)  # no GPSF at all: cameras that omit it only log locks
            warnings.append("GPS5 without GPSF: fix assumed 3D")
        df = pd.DataFrame(
            {
                "t_s": t,
                "lat_deg": vals[:, 0],
                "lon_deg": vals[:, 1],
                "alt_m": vals[:, 2],
                "speed2d_m_s": vals[:, 3],
                "speed3d_m_s": vals[:, 4],
                "fix": np.nan_to_num(fix, nan=0.0),
                "dop": dop,
            }
        )
        return df, None, warnings
    # GPS9: lat, lon, alt, speed2d, speed3d, days since 2000, seconds since midnight, DOP, fix.
    if vals.shape[1] < 9:
        return _empty("gps"), None, [f"GPS9 with {vals.shape[1]} elements ignored"]
    utc = _GPS_EPOCH_2000 + vals[:, 5] * 86400.0 + vals[:, 6]
    df = pd.DataFrame(
        {
            "t_s": t,
            "lat_deg": vals[:, 0],
            "lon_deg": vals[:, 1],
            "alt_m": vals[:, 2],
            "speed2d_m_s": vals[:, 3],
            "speed3d_m_s": vals[:, 4],
            "fix": vals[:, 8],
            "dop": vals[:, 7],
            "utc_s": utc,
        }
    )
    # One GPSU-like row per payload: its first sample's own UTC.
    rows = []
    i = 0
    for c in use:
        if c.n:
            rows.append((t[i], utc[i], vals[i, 8]))
        i += c.n
    g = pd.DataFrame(rows, columns=["t_s", "utc_s", "fix"]) if rows else _empty("gpsu")
    g = g[np.isfinite(g["utc_s"]) & (g["utc_s"] > _GPS_EPOCH_2000)].reset_index(drop=True)
    return df, g, warnings


def _gpsu_from_side(cam: _Device, gps: pd.DataFrame) -> tuple[pd.DataFrame | None, list[str]]:
    """GPSU rows from the side values of the camera's GPS stream (or a GPSU-only stream)."""
    rows: list[tuple[float, float, float]] = []
    invalid = 0
    last_utc = -math.inf
    chunks: list[_Chunk] = []
    for key in ("GPS5", "GPS9"):
        chunks.extend(cam.streams.get(key, []))
    if not chunks:
        # GPSU as the stream's main data (no GPS5 in that STRM): its chunks carry it as values.
        for c in cam.streams.get("GPSU", []):
            c.side = {**c.side, "GPSU": c.values}
            chunks.append(c)
    if not chunks:
        return None, []
    gps_t = gps["t_s"].to_numpy() if len(gps) else np.zeros(0)
    # gps rows are in chunk order (chunks without samples contribute none).
    i = 0
    for c in sorted(chunks, key=lambda c: c.payload):
        u = c.side.get("GPSU")
        numeric = isinstance(c.values, np.ndarray)
        t_first = float(gps_t[i]) if numeric and c.n and i < len(gps_t) else c.t_in
        if numeric:
            i += c.n
        if not u:
            continue
        utc = parse_gpsu(u[0])
        if utc is None or utc <= last_utc - 1.0 or utc < _GPS_EPOCH_2000:
            invalid += 1
            continue
        last_utc = max(last_utc, utc)
        f = _first(c.side, "GPSF")
        rows.append((t_first, utc, 3.0 if f is None else f))
    warnings = [f"{invalid} invalid GPSU stamps ignored"] if invalid else []
    df = pd.DataFrame(rows, columns=["t_s", "utc_s", "fix"]) if rows else _empty("gpsu")
    return df, warnings


def merge_telemetry(parts: Sequence[Telemetry]) -> Telemetry | None:
    """Join per-chapter telemetry (already on the joined clock) into one, in order."""
    parts = [p for p in parts if p is not None]
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    frames: dict[str, pd.DataFrame] = {}
    for name in _COLS:
        dfs = [getattr(p, name) for p in parts if len(getattr(p, name))]
        if not dfs:
            frames[name] = _empty(name)
            continue
        df = pd.concat(dfs, ignore_index=True).sort_values("t_s", kind="stable")
        frames[name] = df[~df["t_s"].duplicated(keep="first")].reset_index(drop=True)
    streams: dict[str, StreamInfo] = {}
    for p in parts:
        for k, s in p.streams.items():
            if k in streams:
                o = streams[k]
                count = o.count + s.count
                rates = [r for r in (o.rate_hz, s.rate_hz) if r]
                rate = (
                    sum(r * c for r, c in zip(rates, (o.count, s.count))) / max(count, 1)
                    if len(rates) == 2
                    else (rates[0] if rates else None)
                )
                streams[k] = StreamInfo(o.device, o.fourcc, o.name, count, rate, o.units, o.timing)
            else:
                streams[k] = s
    extra: dict[str, pd.DataFrame] = {}
    for p in parts:
        for k, df in p.extra.items():
            extra[k] = pd.concat([extra[k], df], ignore_index=True) if k in extra else df
    devices: list[str] = []
    for p in parts:
        devices.extend(d for d in p.devices if d not in devices)
    warnings: list[str] = []
    for i, p in enumerate(parts):
        warnings.extend(f"chapter {i + 1}: {w}" for w in p.warnings)
    return Telemetry(
        **frames,
        device=parts[0].device,
        model=next((p.model for p in parts if p.model), ""),
        devices=tuple(devices),
        streams=streams,
        extra=extra,
        n_payloads=sum(p.n_payloads for p in parts),
        bad_payloads=sum(p.bad_payloads for p in parts),
        warnings=tuple(warnings),
    )
