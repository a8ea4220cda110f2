"""GoPro-like MP4 output: H.264/HEVC video (PyAV) plus a real GPMF ``gpmd`` telemetry track.

:class:`GoProWriter` encodes frames as they come, keeps the (small) telemetry in memory, and at
:meth:`GoProWriter.close` adds to each chapter file the ``gpmd`` track PyAV cannot mux (see
:mod:`tarspot.video.mp4box`), then renames the finished files into place. The file layout, the
GPMF streams and the real-camera quirks it reproduces are described in ``docs/gopro_mp4.md``.

Times given to ``add_*`` are on the CAMERA clock: seconds since the first frame was captured
(frame ``k`` is at exactly ``k / fps``). Chapters continue that clock; each chapter file's own
tracks start at 0.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import math
import os
import re
import struct
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np

from tarspot.atomic import plain_permissions
from tarspot.errors import InputError, OutputExistsError
from tarspot.video import mp4box

log = logging.getLogger(__name__)

__all__ = [
    "GoProWriter",
    "GOPRO_NAME_RE",
    "chapter_path",
    "exact_fps",
    "gpsu_string",
    "klv",
    "klv_nest",
    "klv_string",
    "klv_values",
]

GOPRO_NAME_RE = re.compile(r"^G([HX])(\d{2})(\d{4})\.(MP4|mp4)$")
"""GoPro file names: ``G`` + codec letter (H = AVC, X = HEVC) + 2-digit chapter + recording id."""

GYRO_SCAL = 939
"""HERO8/HERO9 gyro divisor: raw int16 / 939 = rad/s (full scale ±34.9 rad/s)."""
ACCL_SCAL = 418
"""HERO8/HERO9 accelerometer divisor: raw int16 / 418 = m/s² (full scale ±78 m/s², 8 g)."""
GPS5_SCAL = (10_000_000, 10_000_000, 1000, 1000, 100)
"""GPS5 divisors: lat deg, lon deg, alt m (WGS 84), 2D speed m/s, 3D speed m/s."""
GPSP_NO_FIX = 9999
"""GPSP (DOP x 100) real cameras write while they have no lock."""

_NTSC = {24: Fraction(24000, 1001), 30: Fraction(30000, 1001), 60: Fraction(60000, 1001),
         120: Fraction(120000, 1001), 240: Fraction(240000, 1001)}  # fmt: skip


def exact_fps(fps: float | Fraction | int) -> Fraction:
    """The exact frame rate: 29.97 -> 30000/1001 (likewise 23.976, 59.94, 119.88, 239.76)."""
    if isinstance(fps, Fraction):
        f = fps
    else:
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise InputError(f"frame rate must be a positive number, got {fps!r}")
        nominal = round(fps * 1.001)
        if nominal in _NTSC and abs(fps - float(_NTSC[nominal])) < 0.006:
            return _NTSC[nominal]
        f = Fraction(fps).limit_denominator(1001)
    if f <= 0 or f > 1000:
        raise InputError(f"frame rate {float(f):g} is out of range (0, 1000]")
    return f


def chapter_path(first: str | os.PathLike[str], chapter: int) -> Path:
    """The path of ``chapter`` (1-based) of the recording whose chapter 1 is ``first``.

    ``first`` must follow GoPro's rule (e.g. ``GH010042.MP4``); chapter 2 is ``GH020042.MP4``.
    """
    p = Path(first)
    m = GOPRO_NAME_RE.match(p.name)
    if m is None:
        raise InputError(
            f"chaptered output needs a GoPro file name like GH010001.MP4, got {p.name!r}"
        )
    if not 1 <= chapter <= 99:
        raise InputError(f"chapter number {chapter} is outside 1..99")
    return p.with_name(f"G{m.group(1)}{chapter:02d}{m.group(3)}.{m.group(4)}")


# --------------------------------------------------------------------------------------------
# GPMF KLV encoding (big-endian, every entry padded to 32 bits)

_TYPE_DTYPE = {
    "b": ">i1", "B": ">u1", "s": ">i2", "S": ">u2", "l": ">i4", "L": ">u4",
    "f": ">f4", "d": ">f8", "j": ">i8", "J": ">u8",
}  # fmt: skip


def klv(fourcc: bytes, type_char: str, size: int, repeat: int, data: bytes) -> bytes:
    """One KLV: 4-char key, type, struct size (bytes per sample), repeat, data padded to 4."""
    if len(fourcc) != 4:
        raise ValueError(f"FourCC must be 4 bytes: {fourcc!r}")
    if not (0 <= size <= 255 and 0 <= repeat <= 0xFFFF):
        raise ValueError(f"{fourcc!r}: struct size {size} / repeat {repeat} out of range")
    if len(data) != size * repeat:
        raise ValueError(f"{fourcc!r}: {len(data)} data bytes != {size} x {repeat}")
    pad = (-len(data)) % 4
    tc = b"\0" if type_char == "\0" else type_char.encode("ascii")
    return fourcc + tc + struct.pack(">BH", size, repeat) + data + b"\0" * pad


def klv_nest(fourcc: bytes, *children: bytes) -> bytes:
    """A nested KLV (type 0) such as ``DEVC`` or ``STRM``: struct size 4, repeat = words."""
    body = b"".join(children)
    if len(body) // 4 > 0xFFFF:  # would need GPMF's >256 kB form; payloads here are ~10 kB
        raise ValueError(f"{fourcc!r}: nested payload of {len(body)} bytes is too large")
    return klv(fourcc, "\0", 4, len(body) // 4, body)


def klv_string(fourcc: bytes, text: str | Sequence[str]) -> bytes:
    """A ``c`` string (Latin-1, so GPMF's single-byte µ and ² work); a list -> equal-width cells."""
    if isinstance(text, str):
        raw = text.encode("latin-1")
        return klv(fourcc, "c", len(raw), 1, raw)
    cells = [t.encode("latin-1") for t in text]
    width = max(len(c) for c in cells)
    return klv(fourcc, "c", width, len(cells), b"".join(c.ljust(width, b"\0") for c in cells))


def klv_values(fourcc: bytes, type_char: str, values: Any) -> bytes:
    """Numeric samples: ``values`` shaped (repeat,) or (repeat, elements), stored as ``type``."""
    arr = np.asarray(values)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    dt = np.dtype(_TYPE_DTYPE[type_char])
    raw = np.ascontiguousarray(arr, dtype=dt).tobytes()
    return klv(fourcc, type_char, dt.itemsize * arr.shape[1], arr.shape[0], raw)


def gpsu_string(utc_s: float) -> bytes:
    """GPSU text ``yymmddhhmmss.sss`` (16 bytes) for a UTC Unix time, rounded to the ms."""
    ms = round(utc_s * 1000.0)
    t = _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC) + _dt.timedelta(milliseconds=ms)
    if not 2000 <= t.year <= 2099:
        raise InputError(f"GPS time {t.isoformat()} is outside GPSU's 20xx range")
    return (t.strftime("%y%m%d%H%M%S") + f".{ms % 1000:03d}").encode("ascii")


def _orin_map(orin: str) -> tuple[np.ndarray, np.ndarray]:
    """Column index into camera (X, Y, Z) and sign for each stored element of ``ORIN``."""
    if len(orin) != 3 or sorted(orin.upper()) != ["X", "Y", "Z"]:
        raise InputError(f"ORIN must be a permutation of XYZ (lower case = negated), got {orin!r}")
    idx = np.array(["XYZ".index(c.upper()) for c in orin])
    sign = np.array([1.0 if c.isupper() else -1.0 for c in orin])
    return idx, sign


def _payload_bounds(t: np.ndarray, lo: float, hi: float, p_us: int, n_pay: int) -> np.ndarray:
    """For sorted times ``t``: index bounds (n_pay + 1,) of each payload's samples.

    Payload j of a chapter starting at ``lo`` holds samples with ``lo + j·P <= t < lo + (j+1)·P``
    (the last one everything up to ``hi``).
    """
    i0, i1 = np.searchsorted(t, [lo, hi], side="left")
    idx = np.floor((t[i0:i1] - lo) * 1e6 / p_us + 1e-9).astype(np.int64)
    idx = np.minimum(idx, n_pay - 1)
    return i0 + np.searchsorted(idx, np.arange(n_pay + 1), side="left")


# --------------------------------------------------------------------------------------------


@dataclass
class _Series:
    """Telemetry samples of one stream, appended in pieces and joined at close."""

    t: list[np.ndarray] = field(default_factory=list)
    v: list[np.ndarray] = field(default_factory=list)

    def add(self, t: np.ndarray, v: np.ndarray) -> None:
        self.t.append(t)
        self.v.append(v)

    def arrays(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        if not self.t:
            return np.zeros(0), np.zeros((0, width))
        t = np.concatenate(self.t)
        v = np.concatenate(self.v)
        order = np.argsort(t, kind="stable")
        return t[order], v[order]


@dataclass
class _Chapter:
    number: int
    final: Path
    tmp: Path
    first_frame: int
    n_frames: int = 0
    container: Any = None
    stream: Any = None


class GoProWriter:
    """Write a GoPro HERO8-like recording: MP4 chapter file(s) with an optional GPMF track.

    Parameters
    ----------
    path : path
        Output file (chapter 1). With ``chapter_s`` it must be a GoPro name (``GH010042.MP4``;
        ``GX…`` for HEVC); later chapters are ``GH020042.MP4``, … in the same folder.
    width, height : int
        Frame size in pixels (even, for 4:2:0 chroma).
    fps : float or Fraction
        Frame rate; 29.97 is stored as exactly 30000/1001 (likewise other NTSC rates).
    codec : {"h264", "hevc"}
        Video codec (PyAV's bundled libx264 / libx265).
    crf, preset : int, str
        Encoder quality (constant rate factor) and speed preset.
    gop : int, optional
        Keyframe interval in frames; default one second (``round(fps)``), no scene-cut keyframes,
        so keyframe-only decoding samples once a second.
    gpmf : bool
        True: GoPro file (``gpmd`` track, GoPro header boxes, local-time ``creation_time``).
        False: plain MP4 for other cameras (no telemetry; ``add_*`` calls are ignored;
        ``creation_time`` is true UTC).
    chapter_s : float, optional
        Split into chapters of this many seconds of video (rounded to whole frames).
    camera_model, firmware, serial : str
        Written as GPMF ``DVNM`` / ``udta`` ``FIRM``, ``©mod`` and the ``udta/GPMF`` header.
    lens_mode : str
        Header ``VFOV`` lens letter: ``"L"`` linear, ``"W"`` wide, ``"N"`` narrow, ``"S"``.
    readout_s : float
        Rolling-shutter readout time for the header ``SROT`` (ms on disk).
    start_utc_s : float, optional
        UTC (Unix s) at camera time 0. Sets ``creation_time`` and the default GPS UTC.
    tz_offset_min : int
        Camera's time-zone offset: GoPro writes local time (UTC + offset) labelled as UTC.
    stale_first_gpsu_s : float
        The first payload's GPSU is this much older than the true time (real-camera quirk).
    shutter_s : float
        Default exposure time per frame (``SHUT``) when :meth:`add_frame` gets none.
    imu_orin : str
        GPMF ``ORIN`` for GYRO and ACCL: stored element i is camera axis ``imu_orin[i]``
        (lower case = negated). ``add_gyro``/``add_accl`` take (X, Y, Z) camera axes.
    imu_temperature_c : float
        ``TMPC`` written with the IMU streams.
    last_known_position : (lat_deg, lon_deg, alt_m), optional
        What a camera without lock repeats before its first fix (it remembers an old position).
    overwrite : bool
        Replace existing outputs (and stale higher chapters of the same recording).
    reproducible : bool
        Bit-identical H.264 for identical frames. The bundled libx264 is not run-to-run
        deterministic with macroblock-tree rate control (measured: 3-21 of 21 decoded frames
        differed between runs, even with threads=1); this turns it off (``no-mbtree``) at a cost
        of a few percent of bitrate. Used for the bundled sample and tests.
    rgb_to_yuv : {"swscale", "opencv"}
        Who converts the RGB frames to YUV 4:2:0: PyAV's libswscale (default) or OpenCV
        (``cv2.COLOR_RGB2YUV_I420``: the same BT.601 limited-range matrix, chroma as 2x2
        means). OpenCV is ~5 ms per 1080p frame cheaper with the same quality after encoding
        (PSNR vs the source frames 34.34 vs 34.29 dB, luma identical to +-1); the renderer uses
        it (``docs/field_and_render.md``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        width: int,
        height: int,
        fps: float | Fraction = 29.97,
        codec: str = "h264",
        crf: int = 23,
        preset: str = "veryfast",
        gop: int | None = None,
        gpmf: bool = True,
        chapter_s: float | None = None,
        camera_model: str = "HERO8 Black",
        firmware: str = "HD8.01.02.50.00",
        serial: str = "C3321325012345",
        lens_mode: str = "L",
        readout_s: float = 0.017,
        start_utc_s: float | None = None,
        tz_offset_min: int = 0,
        stale_first_gpsu_s: float = 1.4,
        shutter_s: float = 1 / 240,
        imu_orin: str = "ZXY",
        imu_temperature_c: float = 41.0,
        last_known_position: tuple[float, float, float] | None = None,
        overwrite: bool = True,
        reproducible: bool = False,
        rgb_to_yuv: str = "swscale",
    ) -> None:
        self.path = Path(path)
        self.reproducible = bool(reproducible)
        if rgb_to_yuv not in ("swscale", "opencv"):
            raise InputError(f"rgb_to_yuv must be 'swscale' or 'opencv', got {rgb_to_yuv!r}")
        self.rgb_to_yuv = rgb_to_yuv
        if not (isinstance(width, int) and isinstance(height, int)) or width < 16 or height < 16:
            raise InputError(f"frame size must be integers >= 16, got {width}x{height}")
        if width % 2 or height % 2:
            raise InputError(f"frame size must be even for 4:2:0 video, got {width}x{height}")
        self.width, self.height = width, height
        self.fps = exact_fps(fps)
        if codec not in ("h264", "hevc"):
            raise InputError(f"codec must be 'h264' or 'hevc', got {codec!r}")
        self.codec = codec
        if not 0 <= crf <= 51:
            raise InputError(f"crf must be in 0..51, got {crf}")
        self.crf, self.preset = crf, preset
        self.gop = max(1, round(self.fps)) if gop is None else int(gop)
        if self.gop < 1:
            raise InputError(f"gop must be >= 1 frame, got {gop}")
        self.gpmf = gpmf
        self.frames_per_chapter: int | None = None
        if chapter_s is not None:
            if not (math.isfinite(chapter_s) and chapter_s > 0):
                raise InputError(f"chapter length must be positive seconds, got {chapter_s!r}")
            self.frames_per_chapter = max(1, round(chapter_s * self.fps))
            m = GOPRO_NAME_RE.match(self.path.name)
            chapter_path(self.path, 1)  # validates the name
            want = "H" if codec == "h264" else "X"
            if m is not None and m.group(1) != want:
                raise InputError(
                    f"{self.path.name}: GoPro names {codec} files G{want}…, not G{m.group(1)}…"
                )
            if m is not None and m.group(2) != "01":
                raise InputError(f"{self.path.name}: the first chapter's name must be G?01xxxx")
        self.camera_model, self.firmware, self.serial = camera_model, firmware, serial
        self.lens_mode, self.readout_s = lens_mode, float(readout_s)
        self.start_utc_s = None if start_utc_s is None else float(start_utc_s)
        self.tz_offset_min = int(tz_offset_min)
        self.stale_first_gpsu_s = float(stale_first_gpsu_s)
        if not (math.isfinite(shutter_s) and shutter_s > 0):
            raise InputError(f"shutter time must be positive seconds, got {shutter_s!r}")
        self.shutter_s = float(shutter_s)
        self._orin_idx, self._orin_sign = _orin_map(imu_orin)
        self.imu_orin = imu_orin
        self.imu_temperature_c = float(imu_temperature_c)
        self.last_known_position = last_known_position
        self.overwrite = overwrite
        if not overwrite and self.path.exists():
            raise OutputExistsError(f"{self.path} exists (use --overwrite to replace it)")

        self._gyro = _Series()
        self._accl = _Series()
        self._gps = _Series()  # columns: lat, lon, alt, speed2d, speed3d, fix, dop, utc
        self._shutter: list[float] = []
        self._chapters: list[_Chapter] = []
        self._n_frames = 0
        self._closed = False
        self._ignored_telemetry = False
        self._saturated: set[bytes] = set()
        self._paths: list[Path] = []

    # ---- context manager -------------------------------------------------------------------

    def __enter__(self) -> GoProWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # ---- properties ------------------------------------------------------------------------

    @property
    def n_frames(self) -> int:
        """Frames added so far."""
        return self._n_frames

    @property
    def duration_s(self) -> float:
        """Video duration so far: ``n_frames / fps``."""
        return float(self._n_frames / self.fps)

    def frame_time_s(self, index: int) -> float:
        """Camera-clock time of frame ``index`` (its presentation time on the joined timeline)."""
        return float(index / self.fps)

    # ---- frames ----------------------------------------------------------------------------

    def _open_chapter(self) -> _Chapter:
        import av

        number = len(self._chapters) + 1
        final = self.path if number == 1 else chapter_path(self.path, number)
        if not self.overwrite and final.exists():
            raise OutputExistsError(f"{final} exists (use --overwrite to replace it)")
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".part", dir=final.parent)
        os.close(fd)
        plain_permissions(tmp)  # mkstemp's 0600 would make the video private to its writer
        ch = _Chapter(number, final, Path(tmp), first_frame=self._n_frames)
        self._chapters.append(ch)
        container = av.open(str(ch.tmp), "w", format="mp4")
        ch.container = container
        created = self._creation_time_iso()
        if created is not None:
            container.metadata["creation_time"] = created
        gop = f"keyint={self.gop}:min-keyint={self.gop}:scenecut=0"
        if self.reproducible and self.codec == "h264":
            gop += ":no-mbtree=1"
        if self.codec == "h264":
            options = {"crf": str(self.crf), "preset": self.preset, "x264-params": gop}
            stream = container.add_stream("libx264", rate=self.fps, options=options)
        else:
            options = {
                "crf": str(self.crf),
                "preset": self.preset,
                "x265-params": gop + ":log-level=error",
            }
            stream = container.add_stream("libx265", rate=self.fps, options=options)
            stream.codec_context.codec_tag = "hvc1"  # what Apple players and GoPro use
        stream.width, stream.height = self.width, self.height
        stream.pix_fmt = "yuv420p"
        if self.gpmf:
            stream.metadata["handler_name"] = "GoPro AVC" if self.codec == "h264" else "GoPro H.265"
        ch.stream = stream
        return ch

    def add_frame(self, image_rgb: np.ndarray, *, shutter_s: float | None = None) -> int:
        """Encode the next frame; returns its index ``k`` (presented at exactly ``k / fps``).

        Parameters
        ----------
        image_rgb : ndarray, shape (height, width, 3), uint8
            The frame, RGB.
        shutter_s : float, optional
            Exposure time of this frame (GPMF ``SHUT``); default the writer's ``shutter_s``.
        """
        import av

        self._check_open()
        img = np.asarray(image_rgb)
        if img.shape != (self.height, self.width, 3) or img.dtype != np.uint8:
            raise InputError(
                f"frame must be ({self.height}, {self.width}, 3) uint8 RGB, "
                f"got {img.shape} {img.dtype}"
            )
        exp = self.shutter_s if shutter_s is None else float(shutter_s)
        if not (math.isfinite(exp) and exp > 0):
            raise InputError(f"shutter time must be positive seconds, got {shutter_s!r}")
        ch = self._chapters[-1] if self._chapters else None
        if ch is None or (
            self.frames_per_chapter is not None and ch.n_frames >= self.frames_per_chapter
        ):
            if ch is not None:
                self._finish_encoding(ch)
            ch = self._open_chapter()
        if self.rgb_to_yuv == "opencv":
            yuv = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2YUV_I420)
            frame = av.VideoFrame.from_ndarray(np.asarray(yuv, np.uint8), format="yuv420p")
        else:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
        frame.pts = ch.n_frames
        frame.time_base = 1 / self.fps
        for packet in ch.stream.encode(frame):
            ch.container.mux(packet)
        ch.n_frames += 1
        self._shutter.append(exp)
        index = self._n_frames
        self._n_frames += 1
        return index

    def _finish_encoding(self, ch: _Chapter) -> None:
        if ch.container is None:
            return
        for packet in ch.stream.encode(None):
            ch.container.mux(packet)
        ch.container.close()
        ch.container = None
        ch.stream = None

    # ---- telemetry -------------------------------------------------------------------------

    def _telemetry_wanted(self) -> bool:
        self._check_open()
        if not self.gpmf:
            if not self._ignored_telemetry:
                log.debug("plain MP4 (gpmf=False): telemetry samples are ignored")
                self._ignored_telemetry = True
            return False
        return True

    @staticmethod
    def _times(t_s: Any, name: str) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise InputError(f"{name} times must be finite seconds (scalar or 1-D array)")
        return t

    @staticmethod
    def _vectors(v: Any, n: int, name: str) -> np.ndarray:
        a = np.asarray(v, dtype=float)
        if a.ndim == 1 and n == 1:
            a = a.reshape(1, -1)
        if a.shape != (n, 3) or not np.all(np.isfinite(a)):
            raise InputError(f"{name} must be finite (x, y, z) per sample, shape ({n}, 3)")
        return a

    def add_gyro(self, t_s: Any, xyz_rad_s: Any) -> None:
        """Gyro samples: camera-clock time(s) ``t_s`` (s), rates (N, 3) about camera X, Y, Z (rad/s)."""
        if not self._telemetry_wanted():
            return
        t = self._times(t_s, "gyro")
        self._gyro.add(t, self._vectors(xyz_rad_s, len(t), "gyro rates"))

    def add_accl(self, t_s: Any, xyz_m_s2: Any) -> None:
        """Accelerometer samples: time(s) ``t_s`` (s), specific force (N, 3) on X, Y, Z (m/s²)."""
        if not self._telemetry_wanted():
            return
        t = self._times(t_s, "accelerometer")
        self._accl.add(t, self._vectors(xyz_m_s2, len(t), "accelerations"))

    def add_gps(
        self,
        t_s: Any,
        lat_deg: Any,
        lon_deg: Any,
        alt_m: Any,
        speed2d_m_s: Any,
        speed3d_m_s: Any,
        fix: Any = 3,
        dop: Any = 1.0,
        *,
        utc_s: Any = None,
    ) -> None:
        """GPS fixes (GPS5, ~18 Hz on a HERO8), scalars or equal-length arrays.

        ``fix``: 0 no lock, 2 = 2D, 3 = 3D. While ``fix < 2`` the file shows what real cameras
        write: the last locked position repeated, speeds 0, GPSP 9999. ``dop``: dilution of
        precision (GPSP = DOP x 100). ``utc_s``: UTC (Unix s) of each fix, default
        ``start_utc_s + t_s``; it feeds the per-payload GPSU stamp.
        """
        if not self._telemetry_wanted():
            return
        t = self._times(t_s, "GPS")
        n = len(t)
        cols = []
        for name, v in (
            ("latitude", lat_deg),
            ("longitude", lon_deg),
            ("altitude", alt_m),
            ("2D speed", speed2d_m_s),
            ("3D speed", speed3d_m_s),
            ("fix", fix),
            ("DOP", dop),
        ):
            a = np.broadcast_to(np.asarray(v, dtype=float), (n,)) if np.ndim(v) == 0 else v
            a = np.asarray(a, dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise InputError(f"GPS {name} must be finite, one value per sample ({n})")
            cols.append(a)
        lat, lon = cols[0], cols[1]
        if np.any(np.abs(lat) > 90) or np.any(np.abs(lon) > 180):
            raise InputError("GPS latitude/longitude out of range (|lat| <= 90, |lon| <= 180)")
        if np.any(~np.isin(cols[5], (0, 1, 2, 3))):
            raise InputError("GPS fix must be 0 (none), 2 (2D) or 3 (3D)")
        if utc_s is None:
            if self.start_utc_s is None:
                raise InputError("GPS samples need utc_s= or the writer's start_utc_s")
            utc = self.start_utc_s + t
        else:
            utc = np.asarray(np.broadcast_to(np.asarray(utc_s, dtype=float), (n,)), dtype=float)
            if not np.all(np.isfinite(utc)):
                raise InputError("GPS utc_s must be finite Unix seconds")
        cols.append(utc)
        self._gps.add(t, np.column_stack(cols))

    # ---- closing ---------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("GoProWriter is closed")

    def _creation_time_iso(self) -> str | None:
        if self.start_utc_s is None:
            return None
        shown = self.start_utc_s + (self.tz_offset_min * 60 if self.gpmf else 0)
        t = _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC) + _dt.timedelta(seconds=round(shown))
        return t.strftime("%Y-%m-%dT%H:%M:%S.000000Z")  # "Z" even when it is local time

    def abort(self) -> None:
        """Stop without output: close the encoders and delete every temporary file."""
        if self._closed:
            return
        self._closed = True
        for ch in self._chapters:
            with contextlib.suppress(Exception):
                if ch.container is not None:
                    ch.container.close()
            with contextlib.suppress(FileNotFoundError):
                ch.tmp.unlink()

    def close(self) -> list[Path]:
        """Finish encoding, add the GPMF track and header, rename into place; the chapter paths."""
        if self._closed:
            return list(self._paths)
        try:
            if self._n_frames == 0:
                raise InputError(f"{self.path}: no frames were written")
            for ch in self._chapters:
                self._finish_encoding(ch)
            payloads = self._build_payloads() if self.gpmf else None
            for ch in self._chapters:
                track = None
                udta: list[bytes] = []
                if self.gpmf:
                    assert payloads is not None
                    samples, durations = payloads[ch.number - 1]
                    track = mp4box.DataTrack(samples=samples, durations=durations)
                    udta = self._udta_boxes()
                mp4box.append_track(ch.tmp, track, udta_boxes=udta)
            if not self.overwrite:
                for ch in self._chapters:
                    if ch.final.exists():
                        raise OutputExistsError(f"{ch.final} exists (use --overwrite)")
        except BaseException:
            self.abort()
            raise
        self._closed = True
        for ch in self._chapters:
            os.replace(ch.tmp, ch.final)
        self._paths = [ch.final for ch in self._chapters]
        self._remove_stale_chapters()
        return list(self._paths)

    def _remove_stale_chapters(self) -> None:
        if GOPRO_NAME_RE.match(self.path.name) is None:
            return
        k = len(self._chapters) + 1
        while k <= 99:
            stale = chapter_path(self.path, k)
            if not stale.exists():
                break
            log.warning("removing %s: left over from an older recording with the same id", stale)
            stale.unlink()
            k += 1

    # ---- GPMF payloads ---------------------------------------------------------------------

    def _payload_us(self) -> int:
        # GoPro flushes a payload every round(fps) frames: 1001 ms at 29.97, 1000 ms at 25/30.
        frames = max(1, round(self.fps))
        return round(frames / self.fps * 1_000_000)

    def _udta_boxes(self) -> list[bytes]:
        def qt_string(tag: bytes, text: str) -> bytes:
            raw = text.encode("utf-8")
            return mp4box.box(tag, struct.pack(">HH", len(raw), 0x55C4), raw)

        header = klv_nest(
            b"DEVC",
            klv_values(b"DVID", "L", [1]),
            klv_string(b"DVNM", "Global Settings"),
            klv_string(b"FMWR", self.firmware),
            klv_string(b"CASN", self.serial),
            klv_string(b"MINF", self.camera_model),
            klv_string(b"VFOV", self.lens_mode),
            klv_string(b"EISE", "N"),
            klv_string(b"EISA", "N/A"),
            klv_values(b"SROT", "f", [self.readout_s * 1000.0]),
        )
        return [
            mp4box.box(b"FIRM", self.firmware.encode("ascii", "replace")),
            mp4box.box(b"LENS", b"LAJ8052515202514"),
            mp4box.box(b"CAME", self.serial.encode("ascii", "replace")[:16].ljust(16, b"\0")),
            qt_string(b"\xa9mak", "GoPro"),
            qt_string(b"\xa9mod", self.camera_model),
            mp4box.box(b"GPMF", header),
        ]

    def _gps_with_quirks(self) -> tuple[np.ndarray, np.ndarray]:
        t, g = self._gps.arrays(8)
        if len(t) == 0:
            return t, g
        g = g.copy()
        locked = g[:, 5] >= 2
        if not locked.all():
            idx = np.where(locked, np.arange(len(t)), -1)
            last = np.maximum.accumulate(idx)
            un = ~locked
            have = un & (last >= 0)
            g[have, 0:3] = g[last[have], 0:3]
            never = un & (last < 0)
            if never.any():
                first = np.flatnonzero(never)[0]
                pos = (
                    np.asarray(self.last_known_position, dtype=float)
                    if self.last_known_position is not None
                    else g[first, 0:3].copy()
                )
                g[never, 0:3] = pos
            g[un, 3:5] = 0.0
            g[un, 6] = GPSP_NO_FIX / 100.0
        return t, g

    def _build_payloads(self) -> list[tuple[list[bytes], list[int]]]:
        """GPMF payloads and durations (ms) of every chapter, on the camera clock."""
        p_us = self._payload_us()
        fps = self.fps
        gyro_t, gyro_v = self._gyro.arrays(3)
        accl_t, accl_v = self._accl.arrays(3)
        gps_t, gps_v = self._gps_with_quirks()
        shut = np.asarray(self._shutter, dtype=float)
        end_s = float(self._n_frames / fps)
        dropped = sum(int(np.sum((t < 0) | (t >= end_s))) for t in (gyro_t, accl_t, gps_t))
        if dropped:
            log.info(
                "%d telemetry samples outside the video (0 to %.3f s) not written", dropped, end_s
            )

        totals = {"ACCL": 0, "GYRO": 0, "SHUT": 0, "GPS5": 0}
        out: list[tuple[list[bytes], list[int]]] = []
        first_payload = True
        for ch in self._chapters:
            k0, k1 = ch.first_frame, ch.first_frame + ch.n_frames
            t0 = float(k0 / fps)
            t1 = float(k1 / fps)
            dur_ms = max(1, math.floor(ch.n_frames * 1000 / fps + Fraction(1, 2)))
            n_pay = max(1, math.ceil(dur_ms * 1000 / p_us))
            durations = [
                round((j + 1) * p_us / 1000) - round(j * p_us / 1000) for j in range(n_pay)
            ]
            durations[-1] = dur_ms - round((n_pay - 1) * p_us / 1000)

            hi = end_s if ch is self._chapters[-1] else t1
            gyro_b = _payload_bounds(gyro_t, t0, hi, p_us, n_pay)
            accl_b = _payload_bounds(accl_t, t0, hi, p_us, n_pay)
            gps_b = _payload_bounds(gps_t, t0, hi, p_us, n_pay)
            m = np.arange(ch.n_frames)
            # exact frame -> payload: floor(m / fps / P)
            shut_j = (m * 1_000_000 * fps.denominator) // (fps.numerator * p_us)
            shut_j = np.minimum(shut_j, n_pay - 1)

            samples: list[bytes] = []
            for j in range(n_pay):
                streams: list[bytes] = []
                sel = slice(accl_b[j], accl_b[j + 1])
                if accl_b[j + 1] > accl_b[j]:
                    totals["ACCL"] += int(accl_b[j + 1] - accl_b[j])
                    streams.append(
                        self._imu_stream(
                            b"ACCL", "Accelerometer", "m/s\xb2", ACCL_SCAL,
                            accl_t[sel], accl_v[sel], totals["ACCL"],
                        )
                    )  # fmt: skip
                sel = slice(gyro_b[j], gyro_b[j + 1])
                if gyro_b[j + 1] > gyro_b[j]:
                    totals["GYRO"] += int(gyro_b[j + 1] - gyro_b[j])
                    streams.append(
                        self._imu_stream(
                            b"GYRO", "Gyroscope", "rad/s", GYRO_SCAL,
                            gyro_t[sel], gyro_v[sel], totals["GYRO"],
                        )
                    )  # fmt: skip
                fsel = np.flatnonzero(shut_j == j)
                if fsel.size:
                    totals["SHUT"] += int(fsel.size)
                    t_first_us = round((k0 + int(fsel[0])) * 1_000_000 / fps)
                    streams.append(
                        klv_nest(
                            b"STRM",
                            klv_values(b"STMP", "J", [t_first_us]),
                            klv_values(b"TSMP", "L", [totals["SHUT"]]),
                            klv_string(b"STNM", "Exposure time (shutter speed)"),
                            klv_string(b"SIUN", "s"),
                            klv_values(b"SHUT", "f", shut[k0 + fsel]),
                        )
                    )
                sel = slice(gps_b[j], gps_b[j + 1])
                if gps_b[j + 1] > gps_b[j]:
                    totals["GPS5"] += int(gps_b[j + 1] - gps_b[j])
                    streams.append(
                        self._gps_stream(gps_t[sel], gps_v[sel], totals["GPS5"], first_payload)
                    )
                    first_payload = False
                devc = klv_nest(
                    b"DEVC",
                    klv_values(b"DVID", "L", [1]),
                    klv_string(b"DVNM", self.camera_model),
                    *streams,
                )
                samples.append(devc)
            out.append((samples, durations))
        return out

    def _imu_stream(
        self,
        key: bytes,
        name: str,
        unit: str,
        scal: int,
        t: np.ndarray,
        xyz: np.ndarray,
        total: int,
    ) -> bytes:
        stored = xyz[:, self._orin_idx] * self._orin_sign * scal
        raw = np.clip(np.rint(stored), -32768, 32767)
        if np.any(np.abs(stored) > 32767.5) and key not in self._saturated:
            self._saturated.add(key)
            log.warning("%s saturated: values beyond ±%.1f clipped", key.decode(), 32767 / scal)
        return klv_nest(
            b"STRM",
            klv_values(b"STMP", "J", [round(t[0] * 1e6)]),
            klv_values(b"TSMP", "L", [total]),
            klv_string(b"STNM", name),
            klv_string(b"ORIN", self.imu_orin),
            klv_string(b"ORIO", "ZXY"),  # GoPro's output order (HERO5's Z, X, Y), as a MAX writes
            klv_string(b"SIUN", unit),
            klv_values(b"SCAL", "s", [scal]),
            klv_values(b"TMPC", "f", [self.imu_temperature_c]),
            klv_values(key, "s", raw.astype(np.int16)),
        )

    def _gps_stream(self, t: np.ndarray, g: np.ndarray, total: int, stale: bool) -> bytes:
        fix = int(g[-1, 5])
        dop100 = GPSP_NO_FIX if fix < 2 else int(min(round(g[-1, 6] * 100), GPSP_NO_FIX))
        utc = g[0, 7] - (self.stale_first_gpsu_s if stale else 0.0)
        scal = np.asarray(GPS5_SCAL, dtype=float)
        raw = np.rint(g[:, 0:5] * scal)
        raw = np.clip(raw, -(2**31), 2**31 - 1).astype(np.int32)
        return klv_nest(
            b"STRM",
            klv_values(b"STMP", "J", [round(t[0] * 1e6)]),
            klv_values(b"TSMP", "L", [total]),
            klv_string(b"STNM", "GPS (Lat., Long., Alt., 2D speed, 3D speed)"),
            klv_values(b"GPSF", "L", [fix]),
            klv(b"GPSU", "U", 16, 1, gpsu_string(utc)),
            klv_values(b"GPSP", "S", [dop100]),
            klv_string(b"UNIT", ["deg", "deg", "m", "m/s", "m/s"]),
            klv_values(b"SCAL", "l", GPS5_SCAL),
            klv_values(b"GPS5", "l", raw),
        )
