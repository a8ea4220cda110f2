"""Pieces of the analyze pipeline: checkpoint robustness, per-frame processing, helpers."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from test_detect_support import PinholeCam, pinhole_to_ground

from tarspot import detect as D
from tarspot import pipeline as P
from tarspot.color import LutSegmenter, paper_sets
from tarspot.errors import FormatError, InputError
from tarspot.geo.earth import Origin


def test_checkpoint_survives_a_torn_tail(tmp_path):
    ck = P.Checkpoint(tmp_path, "abc")
    ck.open([])
    for k in range(3):
        ck.append({"pos_end": k + 1, "frames": [{"i": k}]})
    ck.close()
    with open(ck.path, "ab") as fh:  # a crash mid-record
        fh.write(pickle.dumps({"key": "abc", "pos_end": 99})[:7])
    recs = P.Checkpoint(tmp_path, "abc").load()
    assert [r["pos_end"] for r in recs] == [1, 2, 3]
    # another fingerprint ignores (and on open replaces) the old file
    other = P.Checkpoint(tmp_path, "zzz")
    assert other.load() == []
    other.open([])
    other.close()
    assert not ck.path.exists()
    other.remove()
    assert not (tmp_path / P.CHECKPOINT_DIR).exists()


def test_fingerprint_ignores_output_only_options(tmp_path):
    v, lg = tmp_path / "v.mp4", tmp_path / "l.bin"
    v.write_bytes(b"x")
    lg.write_bytes(b"y")
    a = P.fingerprint(v, lg, P.AnalyzeOptions(out_dir="a", overwrite=True))
    b = P.fingerprint(v, lg, P.AnalyzeOptions(out_dir="b", workers=1))
    c = P.fingerprint(v, lg, P.AnalyzeOptions(cell_m=3.0))
    assert a == b != c


def _ctx(cam, **kw):
    seg = LutSegmenter(paper_sets())
    base = dict(camera=cam, origin=Origin(40, -88, 200), budget=D.ErrorBudget(), grid=D.GridSpec(),
                set_names=seg.names, map_set="lab", open_px=1, min_area_px=4, max_off_nadir_deg=60,
                project=pinhole_to_ground)
    base.update(kw)
    return seg, P.FrameContext(**base)


def test_process_frame_keeps_dry_leaves_in_canopy_not_on_soil():
    cam = PinholeCam()
    img = np.empty((360, 640, 3), np.uint8)
    img[:, :320] = (60, 120, 40)          # canopy on the left
    img[:, 320:] = (150, 120, 80)         # bare soil on the right
    img[100:110, 100:112] = (205, 172, 88)   # dry leaf inside the canopy
    img[200:210, 500:512] = (205, 172, 88)   # the same colour on soil (residue)
    seg, ctx = _ctx(cam)
    pose = D.ViewPose(frame_index=3, t_video_s=1.0, t_log_s=2.0, north_m=0, east_m=0, down_m=-10,
                      height_m=10)
    scores, det, cells, fp = P.process_frame(img, seg.bits(img), pose, ctx)
    # soil of this colour also passes the Lab box: only a strip beside the canopy edge may count
    assert (det.u_px < 340).all()
    leaf = det[(abs(det.u_px - 105.5) < 2) & (abs(det.v_px - 104.5) < 2)]
    assert len(leaf) == 1 and 110 <= leaf.iloc[0].area_px <= 120  # opening rounds the corners
    assert not ((det.u_px > 450) & (det.v_px > 150)).any()  # the residue far out on soil
    assert scores["veg_frac"] == pytest.approx(0.5, abs=0.01)
    assert fp.shape[1] == 2 and len(fp) >= 4
    # with the plant-neighbourhood rule off, the residue is a detection too
    seg, ctx0 = _ctx(cam, canopy_radius_m=0.0)
    _, det0, _, _ = P.process_frame(img, seg.bits(img), pose, ctx0)
    assert len(det0) >= 2


def test_thumbnail_is_a_jpeg():
    import cv2

    img = np.zeros((100, 200, 3), np.uint8)
    img[40:50, 90:110] = (255, 200, 0)
    jpg = P.crop_thumbnail(img, {"bbox_u0_px": 90, "bbox_v0_px": 40, "bbox_u1_px": 110, "bbox_v1_px": 50})
    dec = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert jpg[:2] == b"\xff\xd8" and dec.shape == (128, 128, 3)


def test_heading_from_track_and_set_choice():
    n = np.array([0.0, 1.0, 2.0, 2.0, 2.0])
    e = np.array([0.0, 0.0, 0.0, 1.0, 2.0])
    yaw = P._heading_from_track(n, e)
    assert yaw[0] == pytest.approx(0.0) and yaw[-1] == pytest.approx(math.pi / 2)
    sets = paper_sets()
    assert P._map_set_name(sets, "lab") == "lab" and P._map_set_name(sets, "YCbCr") == "ycbcr"
    with pytest.raises(InputError):
        P._map_set_name(sets, "xyz")


def test_default_out_dir():
    assert str(P.default_out_dir("/data/GH010042.MP4")) == "tarspot-out/GH010042"


def test_out_pointing_at_a_file_is_a_user_error(tmp_path) -> None:
    import subprocess
    import sys

    target = tmp_path / "not_a_dir.txt"
    target.write_text("x")
    r = subprocess.run(
        [sys.executable, "-m", "tarspot", "analyze", "sample_data/flight.mp4", "sample_data/flight.log",
         "--out", str(target)],
        capture_output=True, text=True, timeout=120,
        cwd=__import__("pathlib").Path(__file__).resolve().parents[1],
    )
    assert r.returncode == 2, r.stderr
    assert "is a file" in r.stderr and r.stderr.count("\n") == 1


def _small_video(path, n=40, w=160, h=96):
    import av

    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=20)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.options = {"g": "8"}
        for k in range(n):
            img = (rng.random((h, w, 3)) * (40 + 5 * k)).astype(np.uint8)  # sharpness varies
            fr = av.VideoFrame.from_ndarray(img, format="rgb24")
            fr.pts = k
            for pkt in s.encode(fr):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


def test_frame_source_threaded_equals_inline_and_stops_cleanly(tmp_path):
    import threading

    from tarspot.color.blur import variance_of_laplacian
    from tarspot.video import open_video

    video = open_video(_small_video(tmp_path / "v.mp4"))
    times = np.arange(0.0, 2.0, 0.15)

    def collect(threaded):
        src = P._FrameSource(video, times, False, threaded=threaded)
        src.start()
        out = []
        try:
            while (item := src.get()) is not None:
                out.append(item)
        finally:
            src.close()
        return out

    a, b = collect(True), collect(False)
    assert len(a) == len(times) and [f.index for f, _ in a] == [f.index for f, _ in b]
    assert all(np.array_equal(fa.image, fb.image) and va == vb for (fa, va), (fb, vb) in zip(a, b))
    assert all(v == variance_of_laplacian(f.image) for f, v in a)
    # stopping mid-stream (an interrupted run) ends both threads promptly
    src = P._FrameSource(video, times, False, threaded=True, max_bytes=1)
    src.start()
    assert src.get() is not None
    src.close()
    assert not [t for t in threading.enumerate() if t.name in ("tarspot-decode", "tarspot-screen")]
    # an error in the decode thread (here: the file vanished after opening) reaches the consumer
    import shutil

    gone = tmp_path / "gone.mp4"
    shutil.copy(tmp_path / "v.mp4", gone)
    bad = P._FrameSource(open_video(gone), times, False, threaded=True)
    gone.unlink()
    bad.start()
    try:
        with pytest.raises(FormatError) as e:
            while bad.get() is not None:
                pass
        assert "gone.mp4" in str(e.value)
    finally:
        bad.close()


def test_numpy_gather_equals_numba_gather():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (120, 200, 3), dtype=np.uint8)
    a = LutSegmenter(paper_sets(), kernel="numpy")
    b = LutSegmenter(paper_sets(), kernel="numba")
    assert np.array_equal(a.bits(img), b.bits(img))
    assert all(np.array_equal(a.masks(img)[n], b.masks(img)[n]) for n in a.names)
    with pytest.raises(ValueError):
        LutSegmenter(paper_sets(), kernel="gpu")


def test_numba_cache_falls_back_to_the_user_cache_on_a_read_only_install(tmp_path):
    """With tarspot's folder not writable, numba's kernel cache goes to <user cache>/tarspot/numba."""
    import os
    import subprocess
    import sys

    from tarspot.color.lut import default_cache_dir

    code = (
        "import numpy as np, tarspot.color.lut as L\n"
        "L._package_writable = lambda: False  # what os.access reports on a read-only install\n"
        f"seg = L.LutSegmenter(None, kernel='numba', cache_dir={str(default_cache_dir())!r})\n"
        "seg.bits(np.zeros((4, 4, 3), np.uint8))\n"
        "import numba, os; print(os.environ['NUMBA_CACHE_DIR'], numba.config.CACHE_DIR)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "TARSPOT_CACHE_DIR")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    want = tmp_path / "tarspot" / "numba"
    assert r.stdout.split() == [str(want), str(want)]
    assert list(want.rglob("*.nbi")) and list(want.rglob("*.nbc"))


def test_ray_cache_projects_exactly_like_pixels_to_ground():
    from tarspot.geo.camera import Camera
    from tarspot.geo.project import pixels_to_ground

    rc = P.RayCache(max_entries=2)
    rng = np.random.default_rng(5)
    for lens in ("hero8-linear", "hero8-wide"):
        cam = Camera.load(lens, width=1280, height=720)
        uu, vv = np.meshgrid(np.arange(0, 1281, 16.0), np.arange(0, 721, 16.0))
        for _ in range(3):  # the second and third use the cached rays
            att = dict(roll_rad=rng.normal(0, 0.2), pitch_rad=rng.normal(0, 0.2), yaw_rad=rng.uniform(-3, 3),
                       height_m=rng.uniform(3, 30))
            for u, v, mr in ((uu.ravel(), vv.ravel(), None), (uu.ravel(), vv.ravel(), 25.0),
                             (np.array([5.0, 600.2]), np.array([7.0, 300.9]), None)):
                got = rc(cam, u, v, max_range_m=mr, **att)
                want = pixels_to_ground(cam, u, v, max_range_m=mr, **att)
                for g, w in zip(got, want):
                    assert g.shape == w.shape and np.array_equal(g, w, equal_nan=g.dtype.kind == "f")
    assert len(rc._rays) <= 2
    assert pickle.loads(pickle.dumps(rc))._rays == {}


def test_report_decimation_keeps_each_buckets_first_min_and_max():
    from tarspot.report.plots import decimate_minmax

    def by_loop(y, n_buckets):  # the definition, bucket by bucket
        idx = np.linspace(0, len(y), n_buckets + 1).astype(int)
        keep = []
        for a, b in zip(idx[:-1], idx[1:]):
            seg = y[a:b]
            if seg.size and np.isfinite(seg).any():
                keep += sorted({a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))})
        return np.array(keep, dtype=np.int64)

    rng = np.random.default_rng(0)
    for trial in range(60):
        n = int(rng.integers(2001, 12000))
        y = rng.normal(size=n)
        if trial % 4 == 0:
            y = np.round(y, 1)  # ties: the first occurrence wins
        if trial % 5 == 0:
            y[rng.random(n) < 0.3] = np.nan
        if trial % 7 == 0:
            y[rng.integers(0, n, 5)] = np.inf
            y[rng.integers(0, n, 5)] = -np.inf
        if trial % 11 == 0:
            y[100:3000] = np.nan  # buckets with nothing finite
        if trial % 13 == 0:
            y[:] = 1.0
        assert np.array_equal(decimate_minmax(y, 1000), by_loop(y, 1000)), trial


def test_min_area_filter_equals_plain_32bit_labelling():
    """postprocess's min-area step (16-bit labels + cv2.LUT) keeps the same pixels as 32-bit labels."""
    import cv2

    from tarspot.color import postprocess

    def plain(m, min_px):
        if min_px <= 1:
            return m.copy()
        _, labels, stats, _ = cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= min_px
        keep[0] = False
        return keep[labels]

    rng = np.random.default_rng(2)
    for trial in range(12):
        h, w = int(rng.integers(20, 400)), int(rng.integers(20, 700))
        m = rng.random((h, w)) < rng.uniform(0.01, 0.6)
        for min_px in (0, 1, 2, 5, 17, 400):
            want = plain(m, min_px)
            got = postprocess(m, open_px=0, min_area_px=min_px)
            assert got.dtype == bool and np.array_equal(got, want), (trial, min_px)
    many = np.zeros((720, 1280), bool)
    many[::2, ::2] = True  # 230,400 one-pixel blobs: more than 16-bit labels hold
    assert np.array_equal(postprocess(many, open_px=0, min_area_px=2), plain(many, 2))
    assert postprocess(many, open_px=0, min_area_px=1).sum() == many.sum()
