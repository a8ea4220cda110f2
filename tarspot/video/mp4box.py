"""ISO-BMFF (MP4) box reading and writing, and appending a timed-metadata track to a finished MP4.

PyAV (FFmpeg's mov muxer) cannot mux a data stream into MP4, so :func:`append_track` adds one
after the file is closed: it appends an ``mdat`` holding the new samples and a rewritten ``moov``
(the old ``moov`` is cut off or blanked to ``free``), so every existing chunk offset stays valid.

Only what that needs is here: box headers (32- and 64-bit sizes), a container walk, builders for
plain and full boxes, and the ``trak`` of a QuickTime/ISO timed-metadata track (``gpmd`` for GoPro).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from tarspot.errors import FormatError

CONTAINERS = frozenset(
    {b"moov", b"trak", b"mdia", b"minf", b"stbl", b"edts", b"dinf", b"udta", b"gmhd", b"mvex"}
)
"""Box types whose payload is a plain sequence of child boxes."""

_U32_MAX = 0xFFFFFFFF
UNITY_MATRIX = struct.pack(">9I", 0x10000, 0, 0, 0, 0x10000, 0, 0, 0, 0x40000000)


@dataclass(frozen=True)
class BoxHeader:
    """One box: its four-character ``type``, file ``offset``, total ``size`` and header length."""

    type: bytes
    offset: int
    size: int
    header_size: int

    @property
    def payload_offset(self) -> int:
        return self.offset + self.header_size

    @property
    def end(self) -> int:
        return self.offset + self.size


def _parse_header(buf: bytes, pos: int, end: int) -> BoxHeader:
    if end - pos < 8:
        raise FormatError(f"truncated MP4 box header at byte {pos}")
    size, btype = struct.unpack_from(">I4s", buf, pos)
    hdr = 8
    if size == 1:
        if end - pos < 16:
            raise FormatError(f"truncated 64-bit MP4 box header at byte {pos}")
        (size,) = struct.unpack_from(">Q", buf, pos + 8)
        hdr = 16
    elif size == 0:
        size = end - pos
    if size < hdr or pos + size > end:
        raise FormatError(f"MP4 box {btype!r} at byte {pos} has an impossible size {size}")
    return BoxHeader(btype, pos, size, hdr)


def iter_boxes(buf: bytes, start: int = 0, end: int | None = None) -> Iterator[BoxHeader]:
    """Yield the boxes laid end to end in ``buf[start:end]`` (offsets are into ``buf``)."""
    stop = len(buf) if end is None else end
    pos = start
    while pos < stop:
        if stop - pos < 8 and not any(buf[pos:stop]):
            return  # QuickTime lists may end with a zero terminator
        h = _parse_header(buf, pos, stop)
        yield h
        pos = h.end


def read_top_level(fh: BinaryIO) -> list[BoxHeader]:
    """Top-level boxes of an open MP4 file, read by seeking (the ``mdat`` is never loaded)."""
    fh.seek(0, os.SEEK_END)
    file_size = fh.tell()
    boxes: list[BoxHeader] = []
    pos = 0
    while pos < file_size:
        fh.seek(pos)
        head = fh.read(16)
        if len(head) < 8:
            if not any(head):
                break
            raise FormatError(f"truncated MP4 box header at byte {pos}")
        size, btype = struct.unpack_from(">I4s", head, 0)
        hdr = 8
        if size == 1:
            if len(head) < 16:
                raise FormatError(f"truncated 64-bit MP4 box header at byte {pos}")
            (size,) = struct.unpack_from(">Q", head, 8)
            hdr = 16
        elif size == 0:  # "extends to the end of the file"
            size = file_size - pos
        if size < hdr or pos + size > file_size:
            raise FormatError(f"MP4 box {btype!r} at byte {pos} runs past the end of the file")
        boxes.append(BoxHeader(btype, pos, size, hdr))
        pos += size
    return boxes


@dataclass
class Node:
    """A parsed box: raw payload for leaves, ``children`` for containers (``payload`` empty)."""

    type: bytes
    payload: bytes = b""
    children: list[Node] = field(default_factory=list)

    def find(self, path: str) -> Node | None:
        """First descendant along ``path`` like ``"trak/mdia/hdlr"``."""
        found = self.find_all(path)
        return found[0] if found else None

    def find_all(self, path: str) -> list[Node]:
        parts = [p.encode("latin-1") for p in path.split("/") if p]
        nodes = [self]
        for part in parts:
            nodes = [c for n in nodes for c in n.children if c.type == part]
        return nodes

    def to_bytes(self) -> bytes:
        if self.type in CONTAINERS:
            return box(self.type, *(c.to_bytes() for c in self.children))
        return box(self.type, self.payload)


def parse_tree(buf: bytes, btype: bytes = b"root") -> Node:
    """Parse ``buf`` (a box's payload) into a :class:`Node`, descending into :data:`CONTAINERS`."""
    node = Node(btype)
    for h in iter_boxes(buf):
        body = buf[h.payload_offset : h.end]
        if h.type in CONTAINERS:
            node.children.append(parse_tree(body, h.type))
        else:
            node.children.append(Node(h.type, body))
    return node


def read_moov(path: str | os.PathLike[str]) -> Node:
    """Parse the ``moov`` box of an MP4 file into a :class:`Node` tree."""
    with open(path, "rb") as fh:
        tops = read_top_level(fh)
        moov = [b for b in tops if b.type == b"moov"]
        if not moov:
            raise FormatError(f"{path}: no 'moov' box (not a finished MP4)")
        fh.seek(moov[-1].payload_offset)
        return parse_tree(fh.read(moov[-1].size - moov[-1].header_size), b"moov")


def box(btype: bytes, *payloads: bytes) -> bytes:
    """A box with a 32-bit size (64-bit ``largesize`` when needed)."""
    body = b"".join(payloads)
    if len(body) + 8 <= _U32_MAX:
        return struct.pack(">I4s", len(body) + 8, btype) + body
    return struct.pack(">I4sQ", 1, btype, len(body) + 16) + body


def full_box(btype: bytes, version: int, flags: int, *payloads: bytes) -> bytes:
    """A "full box": version byte and 24-bit flags before the payload."""
    return box(btype, struct.pack(">I", (version << 24) | (flags & 0xFFFFFF)), *payloads)


@dataclass(frozen=True)
class MovieHeader:
    """The fields of ``mvhd`` that a new track needs."""

    version: int
    creation_time: int
    modification_time: int
    timescale: int
    duration: int
    next_track_id: int


def parse_mvhd(payload: bytes) -> MovieHeader:
    version = payload[0]
    if version == 1:
        ct, mt, ts, dur = struct.unpack_from(">QQIQ", payload, 4)
    else:
        ct, mt, ts, dur = struct.unpack_from(">IIII", payload, 4)
    (next_id,) = struct.unpack_from(">I", payload, len(payload) - 4)
    return MovieHeader(version, ct, mt, ts, dur, next_id)


def patch_mvhd(payload: bytes, *, duration: int, next_track_id: int) -> bytes:
    """``mvhd`` payload with a new duration and ``next_track_ID`` (version kept, or raised to 1)."""
    b = bytearray(payload)
    if b[0] == 1:
        struct.pack_into(">Q", b, 4 + 8 + 8 + 4, duration)
    elif duration <= _U32_MAX:
        struct.pack_into(">I", b, 4 + 4 + 4 + 4, duration)
    else:
        ct, mt, ts = struct.unpack_from(">III", b, 4)
        b = bytearray(b"\x01\0\0\0" + struct.pack(">QQIQ", ct, mt, ts, duration) + bytes(b[20:]))
    struct.pack_into(">I", b, len(b) - 4, next_track_id)
    return bytes(b)


def track_ids(moov: Node) -> list[int]:
    ids = []
    for tkhd in moov.find_all("trak/tkhd"):
        off = 4 + (16 if tkhd.payload[0] == 1 else 8)
        ids.append(struct.unpack_from(">I", tkhd.payload, off)[0])
    return ids


def stts_entries(durations: Sequence[int]) -> list[tuple[int, int]]:
    """Run-length (count, delta) pairs of a sequence of sample durations."""
    runs: list[tuple[int, int]] = []
    for d in durations:
        if runs and runs[-1][1] == d:
            runs[-1] = (runs[-1][0] + 1, d)
        else:
            runs.append((1, d))
    return runs


@dataclass(frozen=True)
class DataTrack:
    """A timed-metadata track to append: one chunk per sample, no edit list, starting at 0.

    ``durations`` are in ``timescale`` units (GoPro uses 1000); ``hdlr_name`` is written as given
    (GoPro writes a Pascal string, its first byte the length); ``sample_entry_extra`` follows the
    8-byte SampleEntry header of format ``fourcc``.
    """

    samples: Sequence[bytes]
    durations: Sequence[int]
    timescale: int = 1000
    fourcc: bytes = b"gpmd"
    handler_type: bytes = b"meta"
    component_type: bytes = b"mhlr"
    hdlr_name: bytes = b"\x09GoPro MET"
    language: str = "eng"
    sample_entry_extra: bytes = b"\0" * 4


def _language_code(lang: str) -> int:
    if len(lang) != 3 or not lang.isalpha() or not lang.islower():
        return 0x55C4  # 'und'
    return ((ord(lang[0]) - 0x60) << 10) | ((ord(lang[1]) - 0x60) << 5) | (ord(lang[2]) - 0x60)


def build_data_trak(
    track: DataTrack, *, track_id: int, offsets: Sequence[int], mvhd: MovieHeader
) -> bytes:
    """The ``trak`` of a timed-metadata track whose samples sit at file ``offsets``."""
    n = len(track.samples)
    media_duration = int(sum(track.durations))
    movie_duration = round(media_duration * mvhd.timescale / track.timescale)
    ct, mt = mvhd.creation_time, mvhd.modification_time
    v1 = max(ct, mt, movie_duration, media_duration) > _U32_MAX
    if v1:
        tkhd_times = struct.pack(">QQII", ct, mt, track_id, 0) + struct.pack(">Q", movie_duration)
        mdhd_times = struct.pack(">QQIQ", ct, mt, track.timescale, media_duration)
    else:
        tkhd_times = struct.pack(">IIIII", ct, mt, track_id, 0, movie_duration)
        mdhd_times = struct.pack(">IIII", ct, mt, track.timescale, media_duration)
    # flags 1 = enabled (FFmpeg reports the stream as "default", like GoPro's own MET track)
    tkhd = full_box(
        b"tkhd",
        int(v1),
        0x1,
        tkhd_times,
        struct.pack(">IIhhhH", 0, 0, 0, 0, 0, 0),
        UNITY_MATRIX,
        struct.pack(">II", 0, 0),
    )
    mdhd = full_box(
        b"mdhd", int(v1), 0, mdhd_times, struct.pack(">HH", _language_code(track.language), 0)
    )
    hdlr = full_box(
        b"hdlr", 0, 0, track.component_type, track.handler_type, b"\0" * 12, track.hdlr_name
    )
    # QuickTime base media header, as GoPro writes it for its metadata tracks.
    gmin = full_box(b"gmin", 0, 0, struct.pack(">HHHHhH", 0x40, 0x8000, 0x8000, 0x8000, 0, 0))
    gmhd = box(b"gmhd", gmin)
    dinf = box(b"dinf", full_box(b"dref", 0, 0, struct.pack(">I", 1), full_box(b"url ", 0, 1)))
    entry = box(track.fourcc, b"\0" * 6, struct.pack(">H", 1), track.sample_entry_extra)
    stsd = full_box(b"stsd", 0, 0, struct.pack(">I", 1), entry)
    runs = stts_entries([int(d) for d in track.durations])
    stts = full_box(
        b"stts", 0, 0, struct.pack(">I", len(runs)), b"".join(struct.pack(">II", *r) for r in runs)
    )
    stsc = full_box(b"stsc", 0, 0, struct.pack(">IIII", 1, 1, 1, 1))
    sizes = b"".join(struct.pack(">I", len(s)) for s in track.samples)
    stsz = full_box(b"stsz", 0, 0, struct.pack(">II", 0, n), sizes)
    if offsets and max(offsets) > _U32_MAX:
        stco = full_box(b"co64", 0, 0, struct.pack(">I", n), struct.pack(f">{n}Q", *offsets))
    else:
        stco = full_box(b"stco", 0, 0, struct.pack(">I", n), struct.pack(f">{n}I", *offsets))
    stbl = box(b"stbl", stsd, stts, stsc, stsz, stco)
    minf = box(b"minf", gmhd, dinf, stbl)
    return box(b"trak", tkhd, box(b"mdia", mdhd, hdlr, minf))


def _mdat_header(payload_len: int) -> bytes:
    if payload_len + 8 <= _U32_MAX:
        return struct.pack(">I4s", payload_len + 8, b"mdat")
    return struct.pack(">I4sQ", 1, b"mdat", payload_len + 16)


def _grow_mdat(fh: BinaryIO, boxes: Sequence[BoxHeader], extra: int) -> bool:
    """Make the last box (an ``mdat`` ending at the write position) ``extra`` bytes longer.

    A 32-bit header that would overflow becomes a 64-bit one by taking over the 8-byte ``free``
    box FFmpeg leaves in front of ``mdat`` for exactly this; the payload does not move. False when
    that is impossible (the caller then appends a second ``mdat``).
    """
    mdat = boxes[-1]
    new_size = mdat.size + extra
    if mdat.header_size == 16:
        fh.seek(mdat.offset + 8)
        fh.write(struct.pack(">Q", new_size))
        return True
    if new_size <= _U32_MAX:
        fh.seek(mdat.offset)
        fh.write(struct.pack(">I", new_size))
        return True
    prev = boxes[-2] if len(boxes) >= 2 else None
    if prev is not None and prev.type in (b"free", b"skip") and prev.size == 8:
        fh.seek(prev.offset)
        fh.write(struct.pack(">I4sQ", 1, b"mdat", new_size + 8))
        return True
    return False


def append_track(
    path: str | os.PathLike[str],
    track: DataTrack | None,
    *,
    udta_boxes: Sequence[bytes] = (),
) -> None:
    """Add ``track`` (and/or ``udta`` boxes) to the finished MP4 at ``path``, in place.

    The old ``moov`` is cut off when it is the last box, otherwise blanked to ``free``. The new
    samples are appended to the media: the last ``mdat`` is extended when it ends there (as in
    every PyAV/FFmpeg file, keeping GoPro's one-``mdat`` layout that gpmf-parser requires),
    otherwise a new ``mdat`` is added. The new ``moov`` follows. No byte of existing media moves,
    so the other tracks' ``stco``/``co64`` offsets stay correct. ``udta_boxes`` replace same-type
    boxes already in ``moov/udta`` and come first; ``udta`` is moved right after ``mvhd``.
    """
    p = Path(path)
    with open(p, "r+b") as fh:
        tops = read_top_level(fh)
        moovs = [b for b in tops if b.type == b"moov"]
        if len(moovs) != 1:
            raise FormatError(f"{p}: expected one 'moov' box, found {len(moovs)}")
        mh = moovs[0]
        fh.seek(mh.payload_offset)
        moov = parse_tree(fh.read(mh.size - mh.header_size), b"moov")
        for b in tops:  # a box "to end of file" would swallow what we append: give it its size
            fh.seek(b.offset)
            if struct.unpack(">I", fh.read(4))[0] == 0:
                if b.size > _U32_MAX:
                    raise FormatError(f"{p}: open-ended 64-bit box {b.type!r} cannot be fixed")
                fh.seek(b.offset)
                fh.write(struct.pack(">I", b.size))
        if mh is tops[-1]:
            end = mh.offset
            fh.truncate(end)
            rest = tops[:-1]
        else:
            fh.seek(mh.offset + 4)
            fh.write(b"free")
            end = tops[-1].end
            rest = tops

        mvhd_node = moov.find("mvhd")
        if mvhd_node is None:
            raise FormatError(f"{p}: 'moov' has no 'mvhd'")
        mvhd = parse_mvhd(mvhd_node.payload)
        blob = b""
        new_trak: bytes | None = None
        next_id = mvhd.next_track_id
        duration = mvhd.duration
        if track is not None:
            if len(track.samples) != len(track.durations):
                raise ValueError("one duration per sample is needed")
            blob = b"".join(track.samples)
            last = rest[-1] if rest else None
            if (
                last is not None
                and last.type == b"mdat"
                and last.end == end
                and _grow_mdat(fh, rest, len(blob))
            ):
                head = b""  # GoPro files have one mdat; GoPro's own parser rejects a second
            else:
                head = _mdat_header(len(blob))
            offsets, pos = [], end + len(head)
            for s in track.samples:
                offsets.append(pos)
                pos += len(s)
            track_id = max([mvhd.next_track_id, *[i + 1 for i in track_ids(moov)]])
            new_trak = build_data_trak(track, track_id=track_id, offsets=offsets, mvhd=mvhd)
            next_id = track_id + 1
            media = int(sum(track.durations))
            duration = max(duration, round(media * mvhd.timescale / track.timescale))
            blob = head + blob
        mvhd_node.payload = patch_mvhd(mvhd_node.payload, duration=duration, next_track_id=next_id)
        if new_trak is not None:
            at = max(i for i, c in enumerate(moov.children) if c.type in (b"trak", b"mvhd"))
            moov.children.insert(at + 1, parse_tree(new_trak).children[0])
        if udta_boxes:
            # GoPro keeps udta right after mvhd, its own boxes first. (telemetry-parser also
            # misreads a udta/GPMF box that ends at the very end of the file.)
            udta = moov.find("udta") or Node(b"udta")
            moov.children = [c for c in moov.children if c is not udta]
            moov.children.insert(1 if moov.children[0].type == b"mvhd" else 0, udta)
            ours = [parse_tree(raw).children[0] for raw in udta_boxes]
            kinds = {n.type for n in ours}
            udta.children = ours + [c for c in udta.children if c.type not in kinds]
        fh.seek(end)
        fh.write(blob)
        fh.write(moov.to_bytes())
        fh.truncate()
