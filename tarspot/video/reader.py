"""Video reading with PyAV: frames on presentation time, keyframe-only mode, seeking, GoPro chapters.

Times are presentation timestamps (``pts * time_base``) exactly as FFmpeg's MP4 demuxer delivers
them, so an edit list (a trimmed start, an initial delay) is included and variable frame rate is
honoured; a frame's time is never ``index / fps``. GoPro chapters (``GH01xxxx.MP4``,
``GH02xxxx.MP4`` ...; ``GX`` = HEVC) are joined on one timeline:
``t_global = sum of the previous chapters' durations + t_local``, where a chapter's duration is the
end of its last frame (so consecutive chapters join without a gap or an overlap).
"""

from __future__ import annotations

import logging
import math
import re
import struct
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from tarspot.errors import FormatError, InputError
from tarspot.video.gpmf import Payload, Telemetry, merge_telemetry, parse_payload, parse_telemetry

log = logging.getLogger(__name__)

__all__ = [
    "Chapter",
    "Frame",
    "Video",
    "find_chapters",
    "open_video",
    "read_mp4_header",
    "sample_table_times",
]

#: GoPro file names: G + (H|X|P|OPR) + 2-digit chapter + 4-digit recording id.
CHAPTER_RE = re.compile(r"^G(H|X|P|OPR|L)(\d{2})(\d{4})\.(MP4|mp4|MOV|mov)$")


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    index : int
        Presentation-order index on the joined timeline (0 = first frame of the first chapter).
    t_s : float
        Presentation time (s) on the joined video clock.
    image : numpy.ndarray
        (H, W, 3) uint8 RGB.
    keyframe : bool
        True for an intra (key) frame.
    """

    index: int
    t_s: float
    image: np.ndarray
    keyframe: bool


@dataclass(frozen=True)
class Chapter:
    """One file of a (possibly chaptered) recording.

    ``offset_s`` is where the chapter starts on the joined timeline; ``start_s`` its first
    frame's local pts; ``duration_s`` the local end of its last frame; ``first_index`` the
    joined index of its first frame.
    """

    path: Path
    offset_s: float
    start_s: float
    duration_s: float
    n_frames: int
    first_index: int
    codec: str
    width: int
    height: int
    fps: float


def find_chapters(path: str | Path) -> list[Path]:
    """The chapter files of the recording ``path`` belongs to, from ``path`` onward.

    ``GH01xxxx.MP4`` -> ``[GH01xxxx.MP4, GH02xxxx.MP4, ...]`` while consecutive files exist;
    a name that is not a GoPro chapter name gives ``[path]``.
    """
    p = Path(path)
    m = CHAPTER_RE.match(p.name)
    if not m:
        return [p]
    kind, chap, rec, ext = m.groups()
    out = [p]
    n = int(chap)
    if n > 1 and (p.parent / f"G{kind}{1:02d}{rec}.{ext}").exists():
        log.info("%s is chapter %d; earlier chapters exist and are not included", p.name, n)
    while n < 99:
        n += 1
        nxt = p.parent / f"G{kind}{n:02d}{rec}.{ext}"
        if not nxt.exists():
            # GoPro uses upper-case MP4; accept either case for the next chapters.
            alt = [
                q
                for q in p.parent.glob(f"G{kind}{n:02d}{rec}.*")
                if q.suffix.lower() == ext.lower()
            ]
            if not alt:
                break
            nxt = alt[0]
        out.append(nxt)
    return out


def _av() -> Any:
    import av

    return av


def _handler(stream: Any) -> str:
    name = str(stream.metadata.get("handler_name", ""))
    # MP4 handler names may start with a Pascal length byte ("\tGoPro MET").
    return re.sub(r"^[\x00-\x1f]+", "", name).strip()


def _discard_others(container: Any, keep: Any) -> None:
    """Make the demuxer skip the data of every stream but ``keep`` (PyAV does not by default:
    demuxing the ~1 kB/s GPMF track of a 4 GB chapter would otherwise read all 4 GB)."""
    import av.stream

    for st in container.streams:
        if st.index != keep.index:
            try:
                st.discard = av.stream.Discard.all
            except (AttributeError, TypeError, ValueError):  # older PyAV: no per-stream discard
                return


def _is_gpmd(stream: Any) -> bool:
    if stream.type not in ("data", "unknown", "subtitle"):
        return False
    tag = str(getattr(stream, "codec_tag", "") or "")
    return "GoPro MET" in _handler(stream) or tag == "gpmd"


class Video:
    """A video (one file or a chapter sequence) on one timeline. Use :func:`open_video`.

    Attributes
    ----------
    path : Path
        The first chapter.
    chapters : tuple of Chapter
    duration_s : float
        Joined duration (end of the last frame).
    fps : float
        Average frame rate of the first chapter (informative only; times come from pts).
    width, height : int
    codec : str
        Decoder name (``"h264"``, ``"hevc"`` ...).
    n_frames_estimate : int
        Frames in all chapters per the container index.
    creation_time : str or None
        The container's ``creation_time`` as written. GoPro writes *local* time labelled UTC;
        use GPSU (``telemetry.gpsu``) for absolute time.
    decode_errors : int
        Packets that failed to decode so far (corrupt data).
    missing_frames : int
        Frames the container index lists beyond the end of a truncated file.
    warnings : list of str
        What was noticed while opening (truncation ...).
    decode_threads : int or None
        Threads FFmpeg's decoder may use (``None`` = FFmpeg's choice, one per core; 1 = decode in
        the calling thread only). Settable; applies to decoding started afterwards.
    """

    def __init__(self, paths: Sequence[Path]) -> None:
        av = _av()
        chapters: list[Chapter] = []
        offset = 0.0
        first_index = 0
        self.creation_time: str | None = None
        self._gop_s: float | None = None
        self.warnings: list[str] = []
        self.missing_frames = 0
        for p in paths:
            try:
                c = av.open(str(p))
            except (av.error.FFmpegError, OSError) as exc:
                raise FormatError(f"{p}: not a readable video ({_why_not_video(p, exc)})") from exc
            with c:
                fmt_name = str(getattr(c.format, "name", "") or "")
                if fmt_name == "image2" or fmt_name.endswith("_pipe"):
                    raise FormatError(f"{p}: is a still image, not a video")
                if not c.streams.video:
                    raise FormatError(f"{p}: has no video stream")
                s = c.streams.video[0]
                if self.creation_time is None:
                    self.creation_time = c.metadata.get("creation_time") or s.metadata.get(
                        "creation_time"
                    )
                tb = s.time_base or Fraction(1, 90000)
                entries = list(s.index_entries)
                kept = [e for e in entries if not e.is_discard]
                n_frames = len(kept) or int(s.frames or 0)
                rate = s.average_rate or s.guessed_rate or s.base_rate
                fps = float(rate) if rate else 0.0
                start = float(s.start_time * tb) if s.start_time is not None else 0.0
                if s.duration is not None and s.duration > 0:
                    dur = float((s.start_time or 0) * tb + s.duration * tb)
                elif c.duration:
                    dur = c.duration / 1e6
                else:
                    dur = start + (n_frames / fps if fps else 0.0)
                size = p.stat().st_size
                lost = [e for e in kept if e.pos >= 0 and e.pos + e.size > size]
                if lost:
                    t_cut = float(min(e.timestamp for e in lost) * tb)
                    self.missing_frames += len(lost)
                    msg = (
                        f"{p.name} is truncated: {len(lost)} of {n_frames} frames missing "
                        f"from {t_cut:.3f} s (decoding what is there)"
                    )
                    self.warnings.append(msg)
                    log.warning(msg)
                key_ts = [float(e.timestamp * tb) for e in kept if e.is_keyframe]
                if self._gop_s is None and len(key_ts) >= 2:
                    self._gop_s = float(np.max(np.diff(key_ts)))
                elif self._gop_s is None and len(key_ts) == 1 and n_frames > 1:
                    self._gop_s = dur  # a single keyframe: keyframe-only would give one frame
                chapters.append(
                    Chapter(
                        path=p,
                        offset_s=offset,
                        start_s=start,
                        duration_s=dur,
                        n_frames=n_frames,
                        first_index=first_index,
                        codec=s.codec_context.name,
                        width=int(s.codec_context.width),
                        height=int(s.codec_context.height),
                        fps=fps,
                    )
                )
                offset += dur
                first_index += n_frames
        self.path = Path(paths[0])
        self.chapters: tuple[Chapter, ...] = tuple(chapters)
        ch0 = chapters[0]
        self.duration_s: float = offset
        self.fps: float = ch0.fps
        self.width: int = ch0.width
        self.height: int = ch0.height
        self.codec: str = ch0.codec
        self.n_frames_estimate: int = first_index
        self.decode_errors: int = 0
        self._index: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._telemetry: Telemetry | None = None
        self._telemetry_read = False
        self._header: dict[str, Any] | None = None
        self.decode_threads: int | None = None

    # ------------------------------------------------------------------ metadata
    def __repr__(self) -> str:
        return (
            f"Video({str(self.path)!r}, {len(self.chapters)} chapter(s), {self.duration_s:.3f} s, "
            f"{self.width}x{self.height} {self.codec} {self.fps:.3f} fps)"
        )

    @property
    def start_s(self) -> float:
        """Time of the first frame on the joined clock."""
        return self.chapters[0].start_s

    @property
    def keyframe_interval_s(self) -> float | None:
        """Largest interval between keyframes seen in the first chapter's index (s)."""
        return self._gop_s

    @property
    def header(self) -> dict[str, Any]:
        """GoPro header facts from the first chapter's ``udta`` (see :func:`read_mp4_header`)."""
        if self._header is None:
            try:
                self._header = read_mp4_header(self.path)
            except (OSError, FormatError) as exc:
                log.debug("udta not read: %s", exc)
                self._header = {}
        return self._header

    @property
    def telemetry(self) -> Telemetry | None:
        """GPMF telemetry of all chapters on the joined clock (None when the video has none)."""
        if not self._telemetry_read:
            self._telemetry = self._read_telemetry()
            self._telemetry_read = True
        return self._telemetry

    def _read_telemetry(self) -> Telemetry | None:
        av = _av()
        parts: list[Telemetry] = []
        model = str(self.header.get("model", ""))
        for ch in self.chapters:
            payloads: list[Payload] = []
            with av.open(str(ch.path)) as c:
                data = [s for s in c.streams if _is_gpmd(s)]
                if not data:
                    continue
                s = data[0]
                _discard_others(c, s)  # else FFmpeg reads (and drops) every video packet too
                tb = s.time_base or Fraction(1, 1000)
                try:
                    for pkt in c.demux(s):
                        if pkt.pts is None or pkt.size == 0:
                            continue
                        t_in = float(pkt.pts * tb)
                        dur = float((pkt.duration or 0) * tb)
                        payloads.append(
                            Payload(bytes(pkt), ch.offset_s + t_in, ch.offset_s + t_in + dur)
                        )
                except av.error.FFmpegError as exc:
                    log.warning(
                        "%s: GPMF track truncated after %d payloads (%s)",
                        ch.path.name,
                        len(payloads),
                        exc,
                    )
            # Payloads without a duration (last one in a cut file): close them at the next start.
            fixed = []
            for i, p in enumerate(payloads):
                t_out = p.t_out_s
                if t_out <= p.t_in_s:
                    t_out = payloads[i + 1].t_in_s if i + 1 < len(payloads) else p.t_in_s + 1.001
                fixed.append(Payload(p.data, p.t_in_s, t_out))
            tel = parse_telemetry(fixed, model=model)
            if tel is not None:
                parts.append(tel)
        return merge_telemetry(parts)

    # ------------------------------------------------------------------ index
    def _chapter_index(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(sorted local pts (s), keyframe flags) of every presented frame of chapter ``i``."""
        if i not in self._index:
            ch = self.chapters[i]
            table = None
            try:
                table = sample_table_times(ch.path)
            except (OSError, struct.error, ValueError) as exc:
                log.debug("%s: sample tables unreadable (%s)", ch.path.name, exc)
            if table is not None and self._table_agrees(i, table[0]):
                self._index[i] = table
            else:
                self._index[i] = self._demux_index(i)
        return self._index[i]

    def _demux_pts(self, i: int, limit: int | None = None) -> tuple[list[float], list[bool]]:
        av = _av()
        ch = self.chapters[i]
        pts: list[float] = []
        key: list[bool] = []
        with av.open(str(ch.path)) as c:
            s = c.streams.video[0]
            _discard_others(c, s)
            tb = s.time_base
            try:
                for pkt in c.demux(s):
                    if pkt.pts is None or pkt.is_discard:
                        continue
                    pts.append(float(pkt.pts * tb))
                    key.append(bool(pkt.is_keyframe))
                    if limit is not None and len(pts) >= limit:
                        break
            except av.error.FFmpegError as exc:
                log.warning("%s: index truncated (%s)", ch.path.name, exc)
        return pts, key

    def _demux_index(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        pts, key = self._demux_pts(i)
        order = np.argsort(pts, kind="stable")
        return np.asarray(pts)[order], np.asarray(key, dtype=bool)[order]

    def _table_agrees(self, i: int, table_pts: np.ndarray) -> bool:
        """Check the sample-table times against the demuxer's on the first packets."""
        ch = self.chapters[i]
        if self.missing_frames or len(table_pts) != ch.n_frames:
            return False
        pts, _ = self._demux_pts(i, limit=48)
        if not pts:
            return False
        head = np.sort(np.asarray(pts))
        # B-frames: the first packets in decode order are not the first in presentation order,
        # but every one of them must be a table time.
        j = np.clip(np.searchsorted(table_pts, head), 1, len(table_pts) - 1)
        near = np.minimum(np.abs(table_pts[j] - head), np.abs(table_pts[j - 1] - head))
        return bool(np.all(near < 1e-6)) and abs(float(table_pts[0]) - float(head[0])) < 1e-6

    def frame_times(self) -> np.ndarray:
        """Presentation time (s, joined clock) of every frame, from the demuxed packets."""
        parts = [self._chapter_index(i)[0] + ch.offset_s for i, ch in enumerate(self.chapters)]
        return np.concatenate(parts) if parts else np.zeros(0)

    def keyframe_times(self) -> np.ndarray:
        """Presentation time (s, joined clock) of every keyframe."""
        parts = []
        for i, ch in enumerate(self.chapters):
            t, k = self._chapter_index(i)
            parts.append(t[k] + ch.offset_s)
        return np.concatenate(parts) if parts else np.zeros(0)

    def _chapter_of(self, t: float) -> int:
        for i in range(len(self.chapters) - 1, -1, -1):
            if t >= self.chapters[i].offset_s:
                return i
        return 0

    def _index_of(self, ci: int, t_local: float) -> int:
        pts, _ = self._chapter_index(ci)
        j = int(np.searchsorted(pts, t_local - 1e-6))
        return self.chapters[ci].first_index + min(j, max(len(pts) - 1, 0))

    # ------------------------------------------------------------------ decoding
    def _decode(
        self,
        ci: int,
        *,
        seek_s: float | None = None,
        keyframes_only: bool = False,
        width: int | None = None,
    ) -> Generator[tuple[float, bool, Any], None, None]:
        """Decode chapter ``ci`` from the start (or from the keyframe before ``seek_s`` local)."""
        av = _av()
        ch = self.chapters[ci]
        try:
            container = av.open(str(ch.path))
        except (av.error.FFmpegError, OSError) as exc:
            raise FormatError(
                f"{ch.path}: not a readable video ({_why_not_video(ch.path, exc)})"
            ) from exc
        with container:
            s = container.streams.video[0]
            if self.decode_threads is not None:
                s.codec_context.thread_count = max(1, int(self.decode_threads))
            s.thread_type = "AUTO"
            if keyframes_only:
                s.codec_context.skip_frame = "NONKEY"
            tb = s.time_base
            if seek_s is not None and seek_s > ch.start_s:
                container.seek(int(seek_s / tb), stream=s, backward=True, any_frame=False)
            it = container.demux(s)
            while True:
                try:
                    pkt = next(it)
                except StopIteration:
                    break
                except av.error.FFmpegError as exc:
                    self.decode_errors += 1
                    log.warning("%s: demux stopped: %s", ch.path.name, exc)
                    break
                try:
                    frames = pkt.decode()
                except av.error.FFmpegError as exc:
                    self.decode_errors += 1
                    log.debug("%s: decode error at pts %s: %s", ch.path.name, pkt.pts, exc)
                    continue
                for f in frames:
                    if f.pts is None:
                        continue
                    yield float(f.pts * tb), bool(f.key_frame), f

    def _to_image(self, f: Any, width: int | None) -> np.ndarray:
        # swscale starts its own thread pool unless told otherwise: the budget covers it too
        kw: dict[str, Any] = {} if self.decode_threads is None else {"threads": max(1, int(self.decode_threads))}
        if width and width != f.width:
            h = max(2, int(round(f.height * width / f.width / 2)) * 2)
            f = f.reformat(width=width, height=h, **kw)
        img: np.ndarray = f.to_ndarray(format="rgb24", **kw)
        return img

    def frames(
        self,
        *,
        every_s: float | None = None,
        times_s: Sequence[float] | np.ndarray | None = None,
        indices: Sequence[int] | np.ndarray | None = None,
        keyframes_only: bool | None = None,
        width: int | None = None,
    ) -> Iterator[Frame]:
        """Decoded frames in time order; at most a few frames are held in memory.

        Parameters
        ----------
        every_s : float, optional
            One frame per ``every_s`` seconds (the frame nearest each grid time from the first
            frame on). With ``keyframes_only`` (automatic when ``every_s`` is at least the
            keyframe interval) only keyframes are decoded: the nearest keyframe to each grid time.
        times_s : sequence of float, optional
            The frame nearest each time (joined clock, s); seeks when the next time is far ahead.
            Times outside the video are skipped. Duplicates are yielded once.
        indices : sequence of int, optional
            Frames by joined presentation index.
        keyframes_only : bool, optional
            Decode keyframes only (``skip_frame="NONKEY"``): much cheaper, but only keyframe times
            are available. ``None`` = automatic (see ``every_s``).
        width : int, optional
            Scale frames to this width (height keeps the aspect) during colour conversion.

        With no sampling argument every frame is yielded.

        Raises
        ------
        FormatError
            When not a single frame could be decoded.
        ValueError
            When more than one sampling argument is given.
        """
        given = sum(x is not None for x in (every_s, times_s, indices))
        if given > 1:
            raise ValueError("give at most one of every_s, times_s, indices")
        if every_s is not None and not (every_s > 0):
            raise InputError(f"sampling interval must be > 0 s (got {every_s})")
        n_out = 0
        errors0 = self.decode_errors
        if indices is not None:
            times, idx_req = self._times_of_indices(indices)
            gen: Iterator[Frame] = self._frames_at(
                times, keyframes_only=bool(keyframes_only), width=width
            )
            want = set(idx_req)
            for fr in gen:
                if fr.index in want:
                    n_out += 1
                    yield fr
        elif times_s is not None:
            for fr in self._frames_at(
                np.asarray(times_s, dtype=np.float64),
                keyframes_only=bool(keyframes_only),
                width=width,
            ):
                n_out += 1
                yield fr
        elif every_s is not None:
            gop = self._gop_s
            ko = keyframes_only
            if ko is None:
                ko = gop is not None and every_s >= gop
            if not ko and gop is not None and every_s > max(3.0 * gop, 2.0):
                # Sparse sampling with short GOPs: seeking beats decoding everything.
                grid = np.arange(self.start_s, self.duration_s, every_s)
                gen = self._frames_at(grid, keyframes_only=False, width=width)
            else:
                gen = self._frames_every(every_s, keyframes_only=ko, width=width)
            for fr in gen:
                n_out += 1
                yield fr
        else:
            for fr in self._frames_all(keyframes_only=bool(keyframes_only), width=width):
                n_out += 1
                yield fr
        if n_out == 0 and (self.decode_errors > errors0 or given == 0 or every_s is not None):
            raise FormatError(
                f"{self.path}: no frame could be decoded "
                f"({self.decode_errors - errors0} decode errors)"
            )

    def _times_of_indices(
        self, indices: Sequence[int] | np.ndarray
    ) -> tuple[np.ndarray, list[int]]:
        idx = sorted({int(i) for i in indices})
        times = []
        kept = []
        for i in idx:
            for ci, ch in enumerate(self.chapters):
                pts, _ = self._chapter_index(ci)
                j = i - ch.first_index
                if 0 <= j < len(pts):
                    times.append(ch.offset_s + pts[j])
                    kept.append(i)
                    break
        return np.asarray(times), kept

    def _frames_all(self, *, keyframes_only: bool, width: int | None) -> Iterator[Frame]:
        for ci, ch in enumerate(self.chapters):
            for t, key, f in self._decode(ci, keyframes_only=keyframes_only):
                yield Frame(self._index_of(ci, t), ch.offset_s + t, self._to_image(f, width), key)

    def _frames_every(
        self, every_s: float, *, keyframes_only: bool, width: int | None
    ) -> Iterator[Frame]:
        """Nearest frame to each grid time, streaming (holds the previous frame only)."""
        grid_t = self.start_s
        last_idx = -1
        prev: tuple[int, float, bool, Any] | None = None
        for ci, ch in enumerate(self.chapters):
            for t_loc, key, f in self._decode(ci, keyframes_only=keyframes_only):
                t = ch.offset_s + t_loc
                cur = (self._index_of(ci, t_loc), t, key, f)
                while t >= grid_t:
                    best = cur
                    if prev is not None and abs(prev[1] - grid_t) <= abs(t - grid_t):
                        best = prev
                    if best[0] != last_idx:
                        last_idx = best[0]
                        yield Frame(best[0], best[1], self._to_image(best[3], width), best[2])
                    grid_t += every_s
                prev = cur
        # A grid time before the middle of the last frame still has that frame as its nearest.
        half = 0.5 / self.fps if self.fps else 0.0
        if prev is not None and grid_t < self.duration_s - half and prev[0] != last_idx:
            yield Frame(prev[0], prev[1], self._to_image(prev[3], width), prev[2])

    def _frames_at(
        self, times: np.ndarray, *, keyframes_only: bool, width: int | None
    ) -> Iterator[Frame]:
        """Nearest frame to each requested time (sorted), seeking when a target is far ahead."""
        targets = np.unique(times[np.isfinite(times)])
        lo, hi = self.start_s, self.duration_s
        targets = targets[(targets >= lo - 1e-6) & (targets <= hi + 1e-6)]
        if len(targets) == 0:
            return
        gop = self._gop_s or 2.0
        seek_gap = max(2.0 * gop, 1.0)
        last_idx = -1
        k = 0
        forced: int | None = None
        while k < len(targets):
            ci = self._chapter_of(float(targets[k])) if forced is None else forced
            forced = None
            ch = self.chapters[ci]
            t_loc0 = float(targets[k]) - ch.offset_s
            gen = self._decode(ci, seek_s=t_loc0, keyframes_only=keyframes_only)
            prev: tuple[int, float, bool, Any] | None = None
            restart = False
            for t_loc, key, f in gen:
                t = ch.offset_s + t_loc
                cur = (self._index_of(ci, t_loc), t, key, f)
                while k < len(targets) and t >= targets[k]:
                    best = cur
                    if prev is not None and abs(prev[1] - targets[k]) <= abs(t - targets[k]):
                        best = prev
                    if best[0] != last_idx:
                        last_idx = best[0]
                        yield Frame(best[0], best[1], self._to_image(best[3], width), best[2])
                    k += 1
                prev = cur
                if k >= len(targets):
                    break
                nxt = float(targets[k])
                if self._chapter_of(nxt) != ci or nxt - t > seek_gap:
                    restart = True
                    break
            gen.close()
            if restart or k >= len(targets):
                continue
            # The chapter ended before targets[k]: its last frame or the next chapter's first
            # frame is the nearest.
            nxt_first = math.inf
            if ci + 1 < len(self.chapters):
                nc = self.chapters[ci + 1]
                nxt_first = nc.offset_s + nc.start_s
            while k < len(targets) and self._chapter_of(float(targets[k])) == ci:
                tk = float(targets[k])
                if prev is None or abs(nxt_first - tk) < abs(prev[1] - tk):
                    break
                if prev[0] != last_idx:
                    last_idx = prev[0]
                    yield Frame(prev[0], prev[1], self._to_image(prev[3], width), prev[2])
                k += 1
            if k < len(targets) and self._chapter_of(float(targets[k])) == ci:
                if ci + 1 < len(self.chapters):
                    forced = ci + 1
                else:
                    k += 1  # nothing decodable there


def open_video(
    path: str | Path | Sequence[str | Path], *, chapters: bool = True, threads: int | None = None
) -> Video:
    """Open a video file; a GoPro first chapter pulls in the following chapters.

    Parameters
    ----------
    path : path or sequence of paths
        One file (``GH01xxxx.MP4`` finds ``GH02xxxx.MP4`` ... beside it), or an explicit list of
        chapter files in order.
    chapters : bool
        Join GoPro chapters found beside ``path`` (default True).
    threads : int, optional
        Decoder threads (:attr:`Video.decode_threads`; None = FFmpeg's default, one per core).
    """
    if isinstance(path, (str, Path)):
        p = Path(path)
        if not p.exists():
            raise InputError(f"{p}: no such file")
        if p.is_dir():
            raise InputError(f"{p}: is a directory, expected a video file")
        if p.stat().st_size == 0:
            raise InputError(f"{p}: file is empty")
        paths = find_chapters(p) if chapters else [p]
    else:
        paths = [Path(x) for x in path]
        if not paths:
            raise InputError("no video files given")
        for q in paths:
            if not q.exists():
                raise InputError(f"{q}: no such file")
    if threads is not None and threads < 1:
        raise InputError(f"decoder threads must be >= 1 (got {threads})")
    video = Video(paths)
    video.decode_threads = threads
    return video


# ---------------------------------------------------------------------- MP4 header (udta)
_CONTAINERS = {b"moov", b"udta", b"trak", b"mdia", b"minf", b"stbl", b"edts"}


def _boxes(buf: bytes, pos: int, end: int) -> Iterator[tuple[bytes, int, int]]:
    while pos + 8 <= end:
        size, kind = struct.unpack(">I4s", buf[pos : pos + 8])
        hdr = 8
        if size == 1 and pos + 16 <= end:
            size = struct.unpack(">Q", buf[pos + 8 : pos + 16])[0]
            hdr = 16
        elif size == 0:
            size = end - pos
        if size < hdr or pos + size > end:
            return
        yield kind, pos + hdr, pos + size
        pos += size


def _top_level_boxes(path: Path) -> list[tuple[bytes, int, int]] | None:
    """(kind, offset, size) of an ISO-BMFF file's top-level boxes; None if it is not one.

    A box running past the end of the file is listed with its declared size (a cut file).
    """
    out: list[tuple[bytes, int, int]] = []
    size_total = path.stat().st_size
    with open(path, "rb") as fh:
        pos = 0
        while pos + 8 <= size_total and len(out) < 10000:
            fh.seek(pos)
            hdr = fh.read(16)
            size, kind = struct.unpack(">I4s", hdr[:8])
            if size == 1 and len(hdr) >= 16:
                size = struct.unpack(">Q", hdr[8:16])[0]
            elif size == 0:
                size = size_total - pos
            if size < 8 or not kind.isalnum() and kind not in (b"free", b"skip"):
                break
            out.append((kind, pos, size))
            pos += size
    if not out or out[0][0] not in (b"ftyp", b"free", b"skip", b"mdat", b"moov", b"wide"):
        return None
    return out


def _why_not_video(path: Path, exc: BaseException) -> str:
    """A user-facing reason why FFmpeg could not open ``path`` (what the file is instead)."""
    path = Path(path)
    try:
        boxes = _top_level_boxes(path)
        if boxes is not None:
            kinds = [k for k, _, _ in boxes]
            if b"moov" not in kinds:
                return (
                    "MP4 without its index (no 'moov' box): the recording was cut before the "
                    "camera finished writing it"
                )
            return "damaged MP4"
        from tarspot.logs import detect_format

        fmt = detect_format(path)
        return f"it is a flight log ({fmt}): give the video first, then the log"
    except (OSError, struct.error, InputError, FormatError):
        pass
    reason = getattr(exc, "strerror", None)
    return str(reason) if reason else type(exc).__name__


def _read_moov(path: str | Path) -> bytes | None:
    """The ``moov`` box (header included) of an MP4, read by seeking over the other boxes."""
    p = Path(path)
    with open(p, "rb") as fh:
        size_total = p.stat().st_size
        pos = 0
        while pos + 8 <= size_total:
            fh.seek(pos)
            hdr = fh.read(16)
            if len(hdr) < 8:
                return None
            size, kind = struct.unpack(">I4s", hdr[:8])
            if size == 1 and len(hdr) >= 16:
                size = struct.unpack(">Q", hdr[8:16])[0]
            elif size == 0:
                size = size_total - pos
            if size < 8:
                return None
            if kind == b"moov":
                if size > 512 * 1024 * 1024 or pos + size > size_total:
                    return None
                fh.seek(pos)
                return fh.read(size)
            pos += size
    return None


def _child(buf: bytes, s: int, e: int, kind: bytes) -> tuple[int, int] | None:
    for k, s2, e2 in _boxes(buf, s, e):
        if k == kind:
            return s2, e2
    return None


def _path(buf: bytes, s: int, e: int, *kinds: bytes) -> tuple[int, int] | None:
    span: tuple[int, int] | None = (s, e)
    for k in kinds:
        if span is None:
            return None
        span = _child(buf, span[0], span[1], k)
    return span


def sample_table_times(path: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Presentation times (s, sorted) and keyframe flags of the first video track, computed from
    the MP4 sample tables (``stts``, ``ctts``, ``stss``, ``elst``) without reading media data.

    Follows FFmpeg's edit-list handling for the common layouts (optional leading empty edits,
    then one media edit): ``pts = (dts + ctts - media_time) / timescale + empty_edits``, samples
    outside the edit dropped. Returns None for anything else (fragmented files, several media
    edits, missing tables) so the caller can fall back to demuxing.
    """
    moov = _read_moov(path)
    if moov is None:
        return None
    mvhd = _child(moov, 8, len(moov), b"mvhd")
    if mvhd is None:
        return None
    v = moov[mvhd[0]]
    movie_ts = struct.unpack(
        ">I", moov[mvhd[0] + (20 if v == 1 else 12) : mvhd[0] + (24 if v == 1 else 16)]
    )[0]
    for kind, ts, te in _boxes(moov, 8, len(moov)):
        if kind != b"trak":
            continue
        hdlr = _path(moov, ts, te, b"mdia", b"hdlr")
        if hdlr is None or moov[hdlr[0] + 8 : hdlr[0] + 12] != b"vide":
            continue
        mdhd = _path(moov, ts, te, b"mdia", b"mdhd")
        stbl = _path(moov, ts, te, b"mdia", b"minf", b"stbl")
        if mdhd is None or stbl is None or movie_ts == 0:
            return None
        v = moov[mdhd[0]]
        o = mdhd[0] + (20 if v == 1 else 12)
        media_ts = struct.unpack(">I", moov[o : o + 4])[0]
        stts = _child(moov, stbl[0], stbl[1], b"stts")
        if stts is None or media_ts == 0:
            return None
        n_ent = struct.unpack(">I", moov[stts[0] + 4 : stts[0] + 8])[0]
        ent = np.frombuffer(moov, dtype=">u4", count=2 * n_ent, offset=stts[0] + 8).reshape(-1, 2)
        deltas = np.repeat(ent[:, 1].astype(np.int64), ent[:, 0].astype(np.int64))
        n = len(deltas)
        if n == 0:
            return None
        dts = np.concatenate([[0], np.cumsum(deltas)[:-1]])
        cts = dts.copy()
        ctts = _child(moov, stbl[0], stbl[1], b"ctts")
        if ctts is not None:
            n_ent = struct.unpack(">I", moov[ctts[0] + 4 : ctts[0] + 8])[0]
            ent = np.frombuffer(moov, dtype=">i4", count=2 * n_ent, offset=ctts[0] + 8).reshape(
                -1, 2
            )
            off = np.repeat(ent[:, 1].astype(np.int64), ent[:, 0].astype(np.int64))
            if len(off) != n:
                return None
            cts = dts + off
        key = np.ones(n, dtype=bool)
        stss = _child(moov, stbl[0], stbl[1], b"stss")
        if stss is not None:
            n_ent = struct.unpack(">I", moov[stss[0] + 4 : stss[0] + 8])[0]
            nums = np.frombuffer(moov, dtype=">u4", count=n_ent, offset=stss[0] + 8).astype(
                np.int64
            )
            key[:] = False
            key[nums[(nums >= 1) & (nums <= n)] - 1] = True
        shift_s = 0.0
        media_time = 0
        media_dur: int | None = None
        elst = _path(moov, ts, te, b"edts", b"elst")
        if elst is not None:
            v = moov[elst[0]]
            n_ent = struct.unpack(">I", moov[elst[0] + 4 : elst[0] + 8])[0]
            fmt, size = (">QqI", 20) if v == 1 else (">IiI", 12)
            media_edits = 0
            for j in range(n_ent):
                o = elst[0] + 8 + j * size
                seg, mt, _rate = struct.unpack(fmt, moov[o : o + size])
                if mt == -1:
                    if media_edits:
                        return None
                    shift_s += seg / movie_ts
                    continue
                media_edits += 1
                media_time = mt
                media_dur = int(round(seg / movie_ts * media_ts)) if seg else None
            if media_edits > 1:
                return None
        keep = cts >= media_time
        if media_dur is not None:
            keep &= cts < media_time + media_dur
        t = (cts[keep] - media_time) / media_ts + shift_s
        order = np.argsort(t, kind="stable")
        return t[order], key[keep][order]
    return None


def read_mp4_header(path: str | Path) -> dict[str, Any]:
    """GoPro facts from an MP4's ``moov/udta`` without reading the media data.

    Returns a dict with any of ``firmware`` (``FIRM``), ``lens`` (``LENS``), ``camera_serial``,
    ``model`` (``MINF`` in the ``udta/GPMF`` KLV), and the raw ``udta_gpmf`` keys found
    (``VFOV``, ``ZFOV``, ``EISA``...). Empty when the file has no such boxes.
    """
    out: dict[str, Any] = {}
    moov = _read_moov(path)
    if moov is None:
        return out
    for kind, s, e in _boxes(moov, 8, len(moov)):
        if kind != b"udta":
            continue
        for k2, s2, e2 in _boxes(moov, s, e):
            body = moov[s2:e2]
            if k2 == b"FIRM":
                out["firmware"] = body.decode("latin-1").strip("\0 ")
            elif k2 == b"LENS":
                out["lens"] = body.decode("latin-1").strip("\0 ")
            elif k2 == b"CAME":
                out["camera_serial"] = body.hex()
            elif k2 == b"GPMF":
                try:
                    klvs = parse_payload(body, strict=False)
                except FormatError:
                    continue
                vals: dict[str, Any] = {}
                for k in klvs:
                    for kk in [k, *k.children] if k.nested else [k]:
                        if kk.nested:
                            continue
                        try:
                            v = kk.values()
                        except FormatError:
                            continue
                        if isinstance(v, list):
                            vals[kk.key] = v[0] if len(v) == 1 else v
                        elif isinstance(v, np.ndarray):
                            flat = v.reshape(-1).tolist()
                            vals[kk.key] = flat[0] if len(flat) == 1 else flat
                out["udta_gpmf"] = vals
                if "MINF" in vals:
                    out["model"] = str(vals["MINF"])
                if "FMWR" in vals and "firmware" not in out:
                    out["firmware"] = str(vals["FMWR"])
                if "CASN" in vals:
                    out["camera_serial"] = str(vals["CASN"])
    return out
