"""The PyAV reader on small MP4s made here: pts times (edit lists, VFR), sampling modes, chapters,
HEVC, damaged files. Frame content encodes the frame number so we can check *which* frame came."""

from __future__ import annotations

import os
import struct
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tarspot.errors import FormatError, InputError
from tarspot.video import Frame, find_chapters, open_video

W, H = 96, 64


def _image(i: int) -> np.ndarray:
    """The frame number as an 8-bit barcode of black/white blocks (survives lossy coding)."""
    img = np.zeros((H, W, 3), np.uint8)
    for b in range(8):
        if (i >> b) & 1:
            img[:, b * (W // 8) : (b + 1) * (W // 8)] = 255
    return img


def _level(frame: Frame) -> int:
    """5 x the frame number read back from the barcode (so tests compare with 5 * index)."""
    w = W // 8
    bits = [frame.image[:, b * w + 2 : (b + 1) * w - 2].mean() > 128 for b in range(8)]
    return 5 * sum(1 << b for b, on in enumerate(bits) if on)


def encode(path: Path, pts_ms, *, codec: str = "libx264", gop: int = 10, bframes: int = 2) -> Path:
    """An MP4 whose frame i has presentation time pts_ms[i] (ms) and red level 5*i."""
    c = av.open(str(path), "w")
    s = c.add_stream(codec, rate=30)
    s.width, s.height, s.pix_fmt = W, H, "yuv420p"
    s.time_base = Fraction(1, 1000)
    s.codec_context.time_base = Fraction(1, 1000)
    s.codec_context.gop_size = gop
    opts = {"bf": str(bframes), "sc_threshold": "0"} if codec == "libx264" else {}
    if codec == "libx265":
        opts = {"x265-params": f"log-level=error:keyint={gop}:min-keyint={gop}:scenecut=0"}
    s.options = opts
    for i, p in enumerate(pts_ms):
        f = av.VideoFrame.from_ndarray(_image(i), format="rgb24")
        f.pts = int(p)
        f.time_base = Fraction(1, 1000)
        for pk in s.encode(f):
            c.mux(pk)
    for pk in s.encode():
        c.mux(pk)
    c.close()
    return path


@pytest.fixture(scope="module")
def cfr(tmp_path_factory) -> Path:
    """3 s at 30 fps (exactly 1/30 s steps in ms rounding), keyframe every 10 frames."""
    d = tmp_path_factory.mktemp("cfr")
    return encode(d / "cfr.mp4", np.round(np.arange(90) * 1000 / 30))


def test_frames_times_are_pts_and_content_matches(cfr: Path) -> None:
    v = open_video(cfr)
    assert (v.width, v.height, v.codec) == (W, H, "h264")
    frames = list(v.frames())
    assert len(frames) == 90 == v.n_frames_estimate
    np.testing.assert_allclose([f.t_s for f in frames], np.round(np.arange(90) * 1000 / 30) / 1000)
    assert [f.index for f in frames] == list(range(90))
    assert all(f.image.shape == (H, W, 3) and f.image.dtype == np.uint8 for f in frames)
    assert [abs(_level(f) - 5 * f.index) == 0 for f in frames] == [True] * 90
    assert [f.keyframe for f in frames] == [i % 10 == 0 for i in range(90)]
    assert v.keyframe_interval_s == pytest.approx(1 / 3, abs=0.002)


def test_every_picks_nearest_frames(cfr: Path) -> None:
    v = open_video(cfr)
    got = list(v.frames(every_s=0.25, keyframes_only=False))
    want = np.arange(0, 3.0, 0.25)
    assert len(got) == len(want)
    for f, t in zip(got, want):
        assert abs(f.t_s - t) <= 1 / 60 + 0.001  # pts are whole ms
        assert abs(_level(f) - 5 * f.index) == 0


def test_keyframe_only_auto_when_interval_allows(cfr: Path) -> None:
    v = open_video(cfr)
    got = list(v.frames(every_s=0.4))  # >= the 1/3 s keyframe interval: keyframes only
    assert got and all(f.keyframe for f in got)
    assert all(f.index % 10 == 0 for f in got)
    for f in got:
        assert abs(_level(f) - 5 * f.index) == 0
    # nearest keyframe to each 0.4 s grid time
    assert [f.index for f in got] == [0, 10, 20, 40, 50, 60, 70, 80]
    assert [f.index for f in v.frames(keyframes_only=True)] == list(range(0, 90, 10))


def test_times_seek_and_indices(cfr: Path) -> None:
    v = open_video(cfr)
    got = list(v.frames(times_s=[2.9, 0.02, 1.51, 1.51, 7.0]))  # unsorted, duplicate, outside
    assert [f.index for f in got] == [1, 45, 87]
    assert all(abs(_level(f) - 5 * f.index) == 0 for f in got)
    got = list(v.frames(indices=[89, 0, 33, 500]))
    assert [f.index for f in got] == [0, 33, 89]
    assert got[1].t_s == pytest.approx(1.1)
    assert abs(_level(got[2]) - 5 * 89) == 0


def test_width_scaling(cfr: Path) -> None:
    f = next(open_video(cfr).frames(width=48))
    assert f.image.shape == (32, 48, 3)


def test_edit_list_start_and_variable_frame_rate(tmp_path: Path) -> None:
    steps = [33, 33, 50, 33, 100, 20, 33] * 4
    pts = 500 + np.concatenate([[0], np.cumsum(steps)])
    p = encode(tmp_path / "vfr.mp4", pts)
    raw = p.read_bytes()
    assert b"elst" in raw  # the 0.5 s start is an edit list (empty edit), not a pts offset
    v = open_video(p)
    assert v.start_s == pytest.approx(0.5)
    frames = list(v.frames())
    assert [round(f.t_s * 1000) for f in frames] == pts.tolist()
    assert [abs(_level(f) - 5 * i) == 0 for i, f in enumerate(frames)] == [True] * len(pts)
    # nearest-frame lookups honour the irregular spacing
    f = next(v.frames(times_s=[0.5 + (33 + 33 + 50 + 33 + 60) / 1000]))
    assert round(f.t_s * 1000) == 500 + 33 + 33 + 50 + 33 + 100
    np.testing.assert_allclose(v.frame_times(), pts / 1000)
    # OpenCV reads the same number of frames
    cap = cv2.VideoCapture(str(p))
    n = 0
    while cap.grab():
        n += 1
    assert n == len(pts)


def test_hevc(tmp_path: Path) -> None:
    p = encode(tmp_path / "hevc.mp4", np.arange(30) * 40, codec="libx265")
    v = open_video(p)
    assert v.codec == "hevc"
    frames = list(v.frames())
    assert len(frames) == 30
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(30) * 0.04)
    assert all(abs(_level(f) - 5 * f.index) == 0 for f in frames)


def test_chapters_found_and_joined_without_gap(tmp_path: Path) -> None:
    n = [30, 30, 12]
    first = 0
    for k, m in enumerate(n, start=1):
        pts = np.round(np.arange(m) * 1000 / 30)
        encode(tmp_path / f"GH{k:02d}0042.MP4", pts)
        first += m
    (tmp_path / "GH050042.MP4").write_bytes(b"not consecutive")  # chapter 4 missing: stop at 3
    chs = find_chapters(tmp_path / "GH010042.MP4")
    assert [c.name for c in chs] == ["GH010042.MP4", "GH020042.MP4", "GH030042.MP4"]
    assert find_chapters(tmp_path / "clip.mp4") == [tmp_path / "clip.mp4"]
    v = open_video(tmp_path / "GH010042.MP4")
    assert len(v.chapters) == 3
    frames = list(v.frames())
    assert [f.index for f in frames] == list(range(72))
    t = np.array([f.t_s for f in frames])
    dt = np.diff(t)
    # the boundary step equals a normal frame step: no gap, no overlap
    assert dt.max() - dt.min() < 0.0015
    assert v.chapters[1].offset_s == pytest.approx(v.chapters[0].duration_s)
    assert v.duration_s == pytest.approx(72 / 30, abs=0.003)
    got = list(v.frames(times_s=[1.0, 2.05]))  # seeks into chapters 2 and 3
    assert [f.index for f in got] == [30, 61]
    assert _level(got[1]) == 5 * 1  # chapter-local frame 1 of chapter 3
    single = open_video(tmp_path / "GH010042.MP4", chapters=False)
    assert len(single.chapters) == 1


def test_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        open_video(tmp_path / "nope.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        open_video(tmp_path / "empty.mp4")
    (tmp_path / "junk.mp4").write_bytes(b"\x00\x01junk" * 100)
    with pytest.raises(FormatError):
        open_video(tmp_path / "junk.mp4")
    with pytest.raises(InputError):
        list(open_video(encode(tmp_path / "a.mp4", [0, 33, 66])).frames(every_s=0))


def _mdat_span(data: bytes) -> tuple[int, int]:
    pos = 0
    while pos + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if kind == b"mdat":
            return pos + 8, pos + size
        pos += size
    raise AssertionError("no mdat")


def test_corrupt_media_decodes_what_it_can(tmp_path: Path) -> None:
    p = encode(tmp_path / "c.mp4", np.round(np.arange(90) * 1000 / 30))
    data = bytearray(p.read_bytes())
    s, e = _mdat_span(bytes(data))
    rng = np.random.default_rng(0)
    mid = s + (e - s) // 2
    data[mid : mid + 400] = rng.integers(0, 256, 400, dtype=np.uint8).tobytes()
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(bytes(data))
    v = open_video(bad)
    frames = list(v.frames())
    assert 10 <= len(frames) <= 90
    # everything garbage: a clear error, not an empty iterator
    data[s:e] = rng.integers(0, 256, e - s, dtype=np.uint8).tobytes()
    worse = tmp_path / "worse.mp4"
    worse.write_bytes(bytes(data))
    v2 = open_video(worse)
    with pytest.raises(FormatError, match="no frame could be decoded"):
        list(v2.frames())
    assert v2.decode_errors > 0


def test_truncated_file_decodes_the_prefix_and_says_so(tmp_path: Path) -> None:
    c = av.open(str(tmp_path / "fs.mp4"), "w", options={"movflags": "faststart"})  # moov first
    s = c.add_stream("libx264", rate=30)
    s.width, s.height, s.pix_fmt = W, H, "yuv420p"
    s.options = {"sc_threshold": "0"}
    for i in range(90):
        for p in s.encode(av.VideoFrame.from_ndarray(_image(i), format="rgb24")):
            c.mux(p)
    for p in s.encode():
        c.mux(p)
    c.close()
    data = (tmp_path / "fs.mp4").read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    v = open_video(cut)
    assert v.missing_frames > 0 and "truncated" in v.warnings[0]
    frames = list(v.frames())
    assert 0 < len(frames) <= 90 - v.missing_frames
    assert all(_level(f) == 5 * f.index for f in frames)
    from tarspot.video.info import describe_video

    assert any("truncated" in w for w in describe_video(cut)["warnings"])


@pytest.mark.parametrize(
    ("codec", "bframes", "start_ms", "steps"),
    [
        ("libx264", 0, 0, [33]),
        ("libx264", 3, 0, [33]),
        ("libx264", 2, 700, [33, 50, 20, 100, 33]),  # empty edit + VFR + B-frames
        ("libx265", 0, 0, [40]),
    ],
)
def test_sample_table_times_match_the_demuxer(
    tmp_path: Path, codec, bframes, start_ms, steps
) -> None:
    """The index read from stts/ctts/stss/elst (no media read) equals FFmpeg's packet pts."""
    from tarspot.video.reader import sample_table_times

    pts = start_ms + np.concatenate([[0], np.cumsum((steps * 12)[:47])])
    p = encode(tmp_path / "t.mp4", pts, codec=codec, bframes=bframes)
    table = sample_table_times(p)
    assert table is not None
    v = open_video(p)
    demux_t, demux_key = v._demux_index(0)
    np.testing.assert_allclose(table[0], demux_t, atol=1e-9)
    np.testing.assert_array_equal(table[1], demux_key)
    np.testing.assert_allclose(v.frame_times(), pts / 1000, atol=1e-9)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(targets=st.lists(st.floats(-0.5, 3.5, allow_nan=False), min_size=1, max_size=6))
def test_times_always_give_the_nearest_frame(cfr: Path, targets: list[float]) -> None:
    v = open_video(cfr)
    ft = v.frame_times()
    got = list(v.frames(times_s=targets))
    times = [f.t_s for f in got]
    assert times == sorted(set(times))
    assert all(_level(f) == 5 * f.index and ft[f.index] == pytest.approx(f.t_s) for f in got)
    for t in targets:
        if not (v.start_s <= t <= v.duration_s):
            continue
        best = np.min(np.abs(ft - t))
        assert min(abs(x - t) for x in times) == pytest.approx(best, abs=1e-9)


def _n_threads() -> int:
    return len(list(Path("/proc/self/task").iterdir()))


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads via Linux /proc")
def test_decode_threads_budget(cfr: Path) -> None:
    """threads=1 decodes in the calling thread (no FFmpeg worker threads), with the same frames."""
    def decode(threads: int | None) -> tuple[int, list[tuple[int, float, int]]]:
        v = open_video(cfr, threads=threads)
        assert v.decode_threads == threads
        base, peak, got = _n_threads(), 0, []
        for fr in v.frames():
            peak = max(peak, _n_threads() - base)
            got.append((fr.index, fr.t_s, _level(fr)))
        return peak, got

    extra_1, frames_1 = decode(1)
    extra_auto, frames_auto = decode(None)
    assert extra_1 == 0
    assert frames_1 == frames_auto and len(frames_1) == 90
    if len(os.sched_getaffinity(0)) > 1:
        assert extra_auto > 0  # FFmpeg's default: a thread pool per decoder
    with pytest.raises(InputError):
        open_video(cfr, threads=0)
