"""GoProWriter: files decode with PyAV and OpenCV, the gpmd track demuxes with its timing, and an
independent KLV walk reads back every value, modifier and quirk that was written."""

from __future__ import annotations

import datetime as dt
import os
import struct
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from tarspot.errors import InputError, OutputExistsError
from tarspot.video import mp4box
from tarspot.video.gopro_write import GoProWriter, chapter_path, exact_fps, klv_string

W, H = 160, 90
FPS = Fraction(30000, 1001)
N_FRAMES = 75  # 2.5025 s -> payloads of 1001, 1001, 501 ms
START_UTC = 1_781_000_000.25  # 2026-06-09T10:13:20.25Z
TZ_MIN = -300
GYRO_HZ, ACCL_HZ, GPS_HZ = 197.3, 203.1, 18.17  # real cameras are a few % off nominal


# ---------------------------------------------------------------------------------------------
# A minimal, independent GPMF KLV walk (written from the format description, not from tarspot).

_DT = {"b": ">i1", "B": ">u1", "s": ">i2", "S": ">u2", "l": ">i4", "L": ">u4", "f": ">f4",
       "d": ">f8", "j": ">i8", "J": ">u8"}  # fmt: skip


def klv_walk(buf: bytes) -> list[tuple[str, str, int, int, object]]:
    """[(key, type, size, repeat, value)] where nested values are lists of the same."""
    out = []
    pos = 0
    while pos + 8 <= len(buf):
        key = buf[pos : pos + 4].decode("latin-1")
        tc = chr(buf[pos + 4])
        size = buf[pos + 5]
        (repeat,) = struct.unpack(">H", buf[pos + 6 : pos + 8])
        n = size * repeat
        data = buf[pos + 8 : pos + 8 + n]
        assert len(data) == n, f"{key} truncated"
        if tc == "\0":
            val: object = klv_walk(data)
        elif tc == "c":
            cells = [data[i * size : (i + 1) * size] for i in range(repeat)]
            val = [c.rstrip(b"\0").decode("latin-1") for c in cells]
            val = val[0] if repeat == 1 else val
        elif tc == "U":
            val = data.decode("ascii")
        else:
            dtp = np.dtype(_DT[tc])
            val = np.frombuffer(data, dtype=dtp).reshape(repeat, size // dtp.itemsize)
        out.append((key, tc, size, repeat, val))
        pos += 8 + n + (-n % 4)
    assert pos == len(buf), "payload not 32-bit aligned to its end"
    return out


def streams_of(payload: bytes) -> dict[str, dict[str, object]]:
    (devc,) = klv_walk(payload)
    assert devc[0] == "DEVC"
    out: dict[str, dict[str, object]] = {}
    for key, _tc, _size, _rep, val in devc[4]:  # type: ignore[misc]
        if key == "DVNM":
            out["_device"] = {"DVNM": val}
        if key == "STRM":
            d = {k: v for k, _t, _s, _r, v in val}
            data_key = next(k for k in ("ACCL", "GYRO", "SHUT", "GPS5") if k in d)
            out[data_key] = d
    return out


def gpsu_to_unix(s: str) -> float:
    t = dt.datetime.strptime(s[:12], "%y%m%d%H%M%S").replace(tzinfo=dt.UTC)
    return t.timestamp() + float(s[12:])


def gpmd_packets(path: Path) -> list[tuple[int, int, bytes]]:
    with av.open(str(path)) as c:
        data = [s for s in c.streams if "GoPro MET" in s.metadata.get("handler_name", "")]
        assert len(data) == 1
        assert data[0].type == "data"
        assert data[0].time_base == Fraction(1, 1000)
        return [(p.pts, p.duration, bytes(p)) for p in c.demux(data[0]) if p.size]


# ---------------------------------------------------------------------------------------------


def frame_image(k: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.empty((H, W, 3), np.uint8)
    img[..., 0] = (xx * 255 // W + 3 * k) % 256
    img[..., 1] = yy * 255 // H
    img[..., 2] = 128
    return img


def gyro_fn(t: np.ndarray) -> np.ndarray:
    return np.column_stack([0.5 * np.sin(2 * t), -0.3 * np.cos(t), 0.1 + 0.05 * t])


def accl_fn(t: np.ndarray) -> np.ndarray:
    return np.column_stack([0.2 * np.sin(t), -9.81 + 0 * t, 0.4 * np.cos(3 * t)])


def gps_fn(t: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "lat": 40.1 + 2e-5 * t,
        "lon": -88.2 - 1e-5 * t,
        "alt": 230.0 + 0.5 * t,
        "s2": 2.5 + 0 * t,
        "s3": 2.6 + 0 * t,
    }


def write_recording(path: Path, *, n_frames: int = N_FRAMES, **kw: object) -> list[Path]:
    t_gyro = np.arange(0.0, n_frames / FPS + 0.2, 1 / GYRO_HZ) + 0.0013
    t_accl = np.arange(0.0, n_frames / FPS + 0.2, 1 / ACCL_HZ) + 0.0007
    t_gps = np.arange(0.0, n_frames / FPS + 0.2, 1 / GPS_HZ) + 0.021
    g = gps_fn(t_gps)
    kw.setdefault("start_utc_s", START_UTC)
    kw.setdefault("tz_offset_min", TZ_MIN)
    with GoProWriter(path, width=W, height=H, fps=29.97, **kw) as w:  # type: ignore[arg-type]
        # telemetry before, during and after the frames: call order must not matter
        w.add_gyro(t_gyro[:50], gyro_fn(t_gyro[:50]))
        for k in range(n_frames):
            w.add_frame(frame_image(k), shutter_s=1 / (240 + k))
        w.add_gyro(t_gyro[50:], gyro_fn(t_gyro[50:]))
        for t, a in zip(t_accl, accl_fn(t_accl)):  # one sample at a time works too
            w.add_accl(t, a)
        w.add_gps(t_gps, g["lat"], g["lon"], g["alt"], g["s2"], g["s3"], 3, 0.87)
    return w.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("gopro") / "GH010042.MP4"
    assert write_recording(path) == [path]
    return path


# ---------------------------------------------------------------------------------------------


def test_exact_fps() -> None:
    assert exact_fps(29.97) == Fraction(30000, 1001)
    assert exact_fps(59.94) == Fraction(60000, 1001)
    assert exact_fps(23.976) == Fraction(24000, 1001)
    assert exact_fps(25) == 25
    assert exact_fps(30.0) == 30


def test_video_decodes_with_pyav_at_exact_pts(recording: Path) -> None:
    with av.open(str(recording)) as c:
        v = c.streams.video[0]
        assert v.codec_context.name == "h264"
        assert (v.width, v.height) == (W, H)
        assert v.average_rate == FPS
        frames = list(c.decode(v))
        times = [Fraction(f.pts) * v.time_base for f in frames]
        keys = [i for i, f in enumerate(frames) if f.key_frame]
        img = frames[10].to_ndarray(format="rgb24")
    assert len(frames) == N_FRAMES
    assert times == [k / FPS for k in range(N_FRAMES)]
    assert keys == [0, 30, 60]  # one-second GOP, no scene-cut keyframes
    err = np.abs(img.astype(int) - frame_image(10).astype(int))
    assert err.mean() < 3.0  # colours survive RGB -> yuv420p -> RGB


def test_video_decodes_with_opencv(recording: Path) -> None:
    cap = cv2.VideoCapture(str(recording))
    assert cap.isOpened()
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(29.97, abs=0.01)
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES
    n, first = 0, None
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        if first is None:
            first = bgr[..., ::-1]
        n += 1
    cap.release()
    assert n == N_FRAMES
    assert first is not None and np.abs(first.astype(int) - frame_image(0)).mean() < 3.0


def test_gpmd_packets_demux_with_timing(recording: Path) -> None:
    pk = gpmd_packets(recording)
    assert [p[0] for p in pk] == [0, 1001, 2002]
    assert [p[1] for p in pk] == [1001, 1001, 501]  # last payload shorter; sums to the video
    assert all(p[2][:4] == b"DEVC" for p in pk)
    assert sum(p[1] for p in pk) == 2503  # 2.5025 s, rounded half up


def test_payloads_walk_back_to_what_was_written(recording: Path) -> None:
    pk = gpmd_packets(recording)
    per = [streams_of(p[2]) for p in pk]
    end = float(N_FRAMES / FPS)
    t_gyro = np.arange(0.0, end + 0.2, 1 / GYRO_HZ) + 0.0013
    t_gyro = t_gyro[t_gyro < end]
    t_accl = np.arange(0.0, end + 0.2, 1 / ACCL_HZ) + 0.0007
    t_accl = t_accl[t_accl < end]
    t_gps = np.arange(0.0, end + 0.2, 1 / GPS_HZ) + 0.021
    t_gps = t_gps[t_gps < end]

    assert all(p["_device"]["DVNM"] == "HERO8 Black" for p in per)
    gyro = per[0]["GYRO"]
    assert gyro["ORIN"] == "ZXY" and gyro["SIUN"] == "rad/s" and gyro["STNM"] == "Gyroscope"
    assert int(gyro["SCAL"][0, 0]) == 939
    assert per[0]["ACCL"]["SIUN"] == "m/s\xb2" and int(per[0]["ACCL"]["SCAL"][0, 0]) == 418
    gps = per[0]["GPS5"]
    assert gps["SCAL"].ravel().tolist() == [10_000_000, 10_000_000, 1000, 1000, 100]
    assert gps["UNIT"] == ["deg", "deg", "m", "m/s", "m/s"]

    for key, t_all, fn, scal in (
        ("GYRO", t_gyro, gyro_fn, 939),
        ("ACCL", t_accl, accl_fn, 418),
    ):
        stored = np.concatenate([p[key][key] for p in per])
        assert per[0][key][key].dtype == np.dtype(">i2")  # type 's'
        assert len(stored) == len(t_all)
        # ORIN "ZXY": stored element i is camera axis ORIN[i]
        xyz = np.empty_like(stored, dtype=float)
        for i, axis in enumerate("ZXY"):
            xyz[:, "XYZ".index(axis)] = stored[:, i] / scal
        np.testing.assert_allclose(xyz, fn(t_all), atol=0.51 / scal)
        counts = [len(p[key][key]) for p in per]
        assert [int(p[key]["TSMP"][0, 0]) for p in per] == np.cumsum(counts).tolist()
        starts = np.cumsum([0, *counts[:-1]])
        stmp = [int(p[key]["STMP"][0, 0]) for p in per]
        assert stmp == [round(t_all[s] * 1e6) for s in starts]
        # each sample sits in the payload covering its time (payload j = [1.001 j, 1.001 (j+1)))
        assert all(1.001 * j <= t_all[s] < 1.001 * (j + 1) for j, s in enumerate(starts))

    shut = np.concatenate([p["SHUT"]["SHUT"] for p in per])[:, 0]
    np.testing.assert_allclose(shut, [1 / (240 + k) for k in range(N_FRAMES)], rtol=1e-6)
    assert [int(p["SHUT"]["STMP"][0, 0]) for p in per] == [0, 1_001_000, 2_002_000]
    assert [int(p["SHUT"]["TSMP"][0, 0]) for p in per] == [30, 60, 75]

    g5 = np.concatenate([p["GPS5"]["GPS5"] for p in per]) / np.array([1e7, 1e7, 1e3, 1e3, 1e2])
    ref = gps_fn(t_gps)
    np.testing.assert_allclose(g5[:, 0], ref["lat"], atol=6e-8)
    np.testing.assert_allclose(g5[:, 1], ref["lon"], atol=6e-8)
    np.testing.assert_allclose(g5[:, 2], ref["alt"], atol=6e-4)
    np.testing.assert_allclose(g5[:, 4], ref["s3"], atol=6e-3)
    assert all(int(p["GPS5"]["GPSF"][0, 0]) == 3 for p in per)
    assert all(int(p["GPS5"]["GPSP"][0, 0]) == 87 for p in per)
    assert all(p["GPS5"]["GPSP"].dtype == np.dtype(">u2") for p in per)

    # GPSU: UTC of the payload's first fix, except the first payload's, which is 1.4 s stale
    gpsu = [gpsu_to_unix(p["GPS5"]["GPSU"]) for p in per]
    first_fix_utc = [
        START_UTC + t_gps[t_gps >= 1.001 * j][0] for j in range(len(per))
    ]  # fmt: skip
    assert gpsu[0] == pytest.approx(first_fix_utc[0] - 1.4, abs=1e-3)
    for got, want in zip(gpsu[1:], first_fix_utc[1:]):
        assert got == pytest.approx(want, abs=1e-3)
    assert all(len(p["GPS5"]["GPSU"]) == 16 for p in per)


def test_header_metadata_and_local_creation_time(recording: Path) -> None:
    with av.open(str(recording)) as c:
        meta = dict(c.metadata)
        data = next(s for s in c.streams if s.type == "data")
        video_handler = c.streams.video[0].metadata["handler_name"]
        handler = data.metadata["handler_name"]
    local = dt.datetime.fromtimestamp(round(START_UTC + TZ_MIN * 60), dt.UTC)
    # local wall-clock time, labelled "Z" (UTC) as GoPro cameras do
    assert meta["creation_time"] == local.strftime("%Y-%m-%dT%H:%M:%S.000000Z")
    assert meta["firmware"] == "HD8.01.02.50.00"
    assert meta["model"] == "HERO8 Black"
    assert handler == "\tGoPro MET"  # Pascal string, length byte included, like real files
    assert video_handler == "GoPro AVC"
    moov = mp4box.read_moov(recording)
    gpmf = moov.find("udta/GPMF")
    assert gpmf is not None
    header = {k: v for k, _t, _s, _r, v in klv_walk(gpmf.payload)[0][4]}  # type: ignore[misc]
    assert header["MINF"] == "HERO8 Black" and header["FMWR"] == "HD8.01.02.50.00"
    assert header["VFOV"] == "L"
    assert float(header["SROT"][0, 0]) == pytest.approx(17.0)
    mvhd = mp4box.parse_mvhd(moov.find("mvhd").payload)  # type: ignore[union-attr]
    assert mvhd.next_track_id == 3 and mp4box.track_ids(moov) == [1, 2]
    stsd = moov.find_all("trak/mdia/minf/stbl/stsd")[1].payload
    assert stsd[12:16] == b"gpmd"
    with open(recording, "rb") as fh:
        tops = [b.type for b in mp4box.read_top_level(fh)]
    assert tops == [b"ftyp", b"free", b"mdat", b"moov"]  # one mdat, like a GoPro file
    assert [c.type for c in moov.children][:2] == [b"mvhd", b"udta"]


def test_video_packets_unchanged_by_the_added_track(tmp_path: Path) -> None:
    """The gpmd track is appended without moving a byte of video: same packets as plain MP4."""

    def packets(path: Path) -> list[bytes]:
        with av.open(str(path)) as c:
            return [bytes(p) for p in c.demux(c.streams.video[0]) if p.size]

    # reproducible: without it libx264 (mbtree) may encode identical frames differently run to run
    a = write_recording(tmp_path / "GH010001.MP4", n_frames=20, reproducible=True)[0]
    b = write_recording(tmp_path / "plain.mp4", n_frames=20, gpmf=False, reproducible=True)[0]
    assert packets(a) == packets(b)


def test_chapters_split_video_and_telemetry(tmp_path: Path) -> None:
    first = tmp_path / "GH010007.MP4"
    paths = write_recording(first, chapter_s=1.0)
    assert [p.name for p in paths] == ["GH010007.MP4", "GH020007.MP4", "GH030007.MP4"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [p.name for p in paths]
    created, n_frames, all_gyro, stmps, tsmps = set(), [], [], [], []
    for p in paths:
        with av.open(str(p)) as c:
            created.add(c.metadata["creation_time"])
            v = c.streams.video[0]
            pts = [f.pts for f in c.decode(v)]
            assert pts == [k * 1001 for k in range(len(pts))]  # each chapter starts at 0
            n_frames.append(len(pts))
        pk = gpmd_packets(p)
        assert pk[0][0] == 0
        assert sum(d for _, d, _ in pk) == int(len(pts) * 1001 / 30 + 0.5)
        for _, _, raw in pk:
            s = streams_of(raw)
            all_gyro.append(s["GYRO"]["GYRO"])
            stmps.append(int(s["GYRO"]["STMP"][0, 0]))
            tsmps.append(int(s["GYRO"]["TSMP"][0, 0]))
    assert n_frames == [30, 30, 15]
    assert len(created) == 1  # same creation_time in every chapter
    end = float(N_FRAMES / FPS)
    t_gyro = np.arange(0.0, end + 0.2, 1 / GYRO_HZ) + 0.0013
    assert sum(len(g) for g in all_gyro) == int(np.sum(t_gyro < end))  # nothing lost or doubled
    assert stmps == sorted(stmps) and stmps[1] >= 1_001_000  # camera clock runs on
    assert tsmps == np.cumsum([len(g) for g in all_gyro]).tolist()
    with pytest.raises(InputError, match="GoPro file name"):
        GoProWriter(tmp_path / "flight.mp4", width=W, height=H, chapter_s=1.0)


def test_chapter_names_follow_gopro_rule() -> None:
    assert chapter_path("/x/GH010042.MP4", 2) == Path("/x/GH020042.MP4")
    assert chapter_path("GX010003.mp4", 12) == Path("GX120003.mp4")
    with pytest.raises(InputError):
        chapter_path("GOPR0042.MP4", 2)


def test_plain_mp4_without_telemetry(tmp_path: Path) -> None:
    path = tmp_path / "other_camera.mp4"
    paths = write_recording(path, n_frames=12, gpmf=False)
    assert paths == [path]
    with av.open(str(path)) as c:
        assert [s.type for s in c.streams] == ["video"]
        assert len(list(c.decode(video=0))) == 12
        assert "firmware" not in c.metadata
        utc = dt.datetime.fromtimestamp(round(START_UTC), dt.UTC)
        assert c.metadata["creation_time"] == utc.strftime("%Y-%m-%dT%H:%M:%S.000000Z")


def test_unlocked_gps_repeats_last_position(tmp_path: Path) -> None:
    path = tmp_path / "GH010009.MP4"
    t = np.arange(0.0, 3.0, 1 / 18.0)
    fix = np.where((t >= 1.001) & (t < 2.002), 0, 3)  # lock lost in the middle payload
    lat = 40.0 + 1e-4 * t
    with GoProWriter(path, width=W, height=H, start_utc_s=START_UTC) as w:
        for k in range(90):
            w.add_frame(frame_image(k))
        w.add_gps(t, lat, -88.0, 200.0 + t, 3.0, 3.1, fix, 1.2)
    per = [streams_of(p[2])["GPS5"] for p in gpmd_packets(path)]
    assert [int(p["GPSF"][0, 0]) for p in per] == [3, 0, 3]
    assert [int(p["GPSP"][0, 0]) for p in per] == [120, 9999, 120]
    mid = per[1]["GPS5"]
    last_locked = per[0]["GPS5"][-1]
    assert (mid[:, 0:3] == last_locked[0:3]).all()  # position frozen at the last fix
    assert (mid[:, 3:5] == 0).all()  # speeds zero
    assert int(per[2]["GPS5"][0, 0]) == round(lat[t >= 2.002][0] * 1e7)
    # GPSU keeps advancing while unlocked
    u = [gpsu_to_unix(p["GPSU"]) for p in per]
    assert u[1] == pytest.approx(START_UTC + t[t >= 1.001][0], abs=1e-3)


def test_never_locked_camera_uses_remembered_position(tmp_path: Path) -> None:
    path = tmp_path / "GH010010.MP4"
    with GoProWriter(
        path, width=W, height=H, start_utc_s=START_UTC, last_known_position=(51.5, -0.12, 20.0)
    ) as w:
        for k in range(10):
            w.add_frame(frame_image(k))
        w.add_gps([0.05, 0.1], [40.0, 40.0], [-88.0, -88.0], [200.0, 200.0], 1.0, 1.0, 0, 1.0)
    g = streams_of(gpmd_packets(path)[0][2])["GPS5"]
    assert g["GPS5"][:, 0].tolist() == [515_000_000, 515_000_000]
    assert int(g["GPSF"][0, 0]) == 0 and int(g["GPSP"][0, 0]) == 9999


def test_orin_with_negated_axes(tmp_path: Path) -> None:
    path = tmp_path / "GH010011.MP4"
    with GoProWriter(path, width=W, height=H, imu_orin="yXz") as w:
        for k in range(5):
            w.add_frame(frame_image(k))
        w.add_gyro([0.01, 0.02], [[1.0, 2.0, 3.0], [-0.5, 0.25, 0.125]])
    g = streams_of(gpmd_packets(path)[0][2])["GYRO"]
    assert g["ORIN"] == "yXz"
    # stored = (-Y, X, -Z) * 939
    assert g["GYRO"].tolist() == [[-1878, 939, -2817], [-235, -470, -117]]


def test_exception_leaves_nothing_behind(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom"):
        with GoProWriter(tmp_path / "GH010001.MP4", width=W, height=H, chapter_s=0.2) as w:
            for k in range(20):
                w.add_frame(frame_image(k))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_existing_output_kept_on_failure_and_without_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "GH010001.MP4"
    path.write_bytes(b"old")
    with pytest.raises(InputError, match="no frames"):
        with GoProWriter(path, width=W, height=H):
            pass
    assert path.read_bytes() == b"old"
    with pytest.raises(OutputExistsError):
        GoProWriter(path, width=W, height=H, overwrite=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["GH010001.MP4"]


def test_rewriting_a_recording_removes_its_stale_chapters(tmp_path: Path) -> None:
    first = tmp_path / "GH010005.MP4"
    write_recording(first, n_frames=40, chapter_s=0.5)
    assert len(list(tmp_path.glob("GH??0005.MP4"))) == 3
    write_recording(first, n_frames=20, chapter_s=0.5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["GH010005.MP4", "GH020005.MP4"]


def test_bad_input_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="even"):
        GoProWriter(tmp_path / "a.mp4", width=161, height=90)
    with pytest.raises(InputError, match="codec"):
        GoProWriter(tmp_path / "a.mp4", width=W, height=H, codec="vp9")
    with pytest.raises(InputError, match="ORIN"):
        GoProWriter(tmp_path / "a.mp4", width=W, height=H, imu_orin="XXY")
    with pytest.raises(InputError, match="GX"):
        GoProWriter(tmp_path / "GH010001.MP4", width=W, height=H, codec="hevc", chapter_s=5)
    with GoProWriter(tmp_path / "b.mp4", width=W, height=H) as w:
        with pytest.raises(InputError, match="uint8 RGB"):
            w.add_frame(np.zeros((H, W), np.uint8))
        with pytest.raises(InputError, match="GPS samples need"):
            w.add_gps(0.0, 40.0, -88.0, 200.0, 0.0, 0.0)
        with pytest.raises(InputError, match="finite"):
            w.add_gyro([0.0, np.nan], np.zeros((2, 3)))
        with pytest.raises(InputError, match="fix"):
            w.add_gps(0.0, 40.0, -88.0, 200.0, 0.0, 0.0, 5, utc_s=START_UTC)
        w.add_frame(frame_image(0))
    assert (tmp_path / "b.mp4").exists()


def test_hevc_chapters_decode(tmp_path: Path) -> None:
    paths = write_recording(tmp_path / "GX010002.MP4", n_frames=12, codec="hevc", chapter_s=0.2)
    assert [p.name for p in paths] == ["GX010002.MP4", "GX020002.MP4"]
    with av.open(str(paths[1])) as c:
        assert c.streams.video[0].codec_context.name == "hevc"
        assert len(list(c.decode(video=0))) == 6
    assert gpmd_packets(paths[1])[0][0] == 0


def test_append_track_to_faststart_mp4(tmp_path: Path) -> None:
    """When moov precedes mdat it is blanked to 'free' and a new one is written at the end."""
    path = tmp_path / "fast.mp4"
    with av.open(str(path), "w", format="mp4", options={"movflags": "faststart"}) as c:
        s = c.add_stream("libx264", rate=25)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        for k in range(10):
            f = av.VideoFrame.from_ndarray(frame_image(k), format="rgb24")
            f.pts = k
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    with open(path, "rb") as fh:
        before = [b.type for b in mp4box.read_top_level(fh)]
    assert before.index(b"moov") < before.index(b"mdat")
    payloads = [klv_string(b"TEST", "hello"), klv_string(b"TEST", "world!")]
    mp4box.append_track(path, mp4box.DataTrack(samples=payloads, durations=[300, 100]))
    with open(path, "rb") as fh:
        tops = [b.type for b in mp4box.read_top_level(fh)]
    # old moov blanked, the last mdat extended in place (one mdat, as GoPro), new moov at the end
    assert tops == [b"free" if t == b"moov" else t for t in before] + [b"moov"]
    pk = gpmd_packets(path)
    assert [(p[0], p[1], p[2]) for p in pk] == [(0, 300, payloads[0]), (300, 100, payloads[1])]
    with av.open(str(path)) as c:
        assert len(list(c.decode(video=0))) == 10


def test_second_mdat_when_the_media_does_not_end_the_file(tmp_path: Path) -> None:
    path = tmp_path / "tail.mp4"
    write_recording(path, n_frames=8, gpmf=False)
    with open(path, "ab") as fh:
        fh.write(mp4box.box(b"free", b"\0" * 20))  # something after moov
    payloads = [klv_string(b"TEST", "abc")]
    mp4box.append_track(path, mp4box.DataTrack(samples=payloads, durations=[267]))
    with open(path, "rb") as fh:
        tops = [b.type for b in mp4box.read_top_level(fh)]
    assert tops == [b"ftyp", b"free", b"mdat", b"free", b"free", b"mdat", b"moov"]
    assert [p[2] for p in gpmd_packets(path)] == payloads
    with av.open(str(path)) as c:
        assert len(list(c.decode(video=0))) == 8


def test_mdat_header_grows_to_64_bit_in_place(tmp_path: Path) -> None:
    """Past 4 GiB the mdat takes over FFmpeg's 8-byte 'free' to get a 64-bit size (sparse file)."""
    path = tmp_path / "big.bin"
    size32 = 0xFFFFFFFF - 40
    with open(path, "wb") as fh:
        fh.write(mp4box.box(b"ftyp", b"isom\0\0\0\0"))
        fh.write(mp4box.box(b"free"))
        fh.write(struct.pack(">I4s", size32, b"mdat"))
        fh.truncate(16 + 8 + size32)
    with open(path, "r+b") as fh:
        before = mp4box.read_top_level(fh)
        assert mp4box._grow_mdat(fh, before, 100)
        fh.seek(0, 2)
        fh.write(b"\0" * 100)
        after = mp4box.read_top_level(fh)
    assert [b.type for b in after] == [b"ftyp", b"mdat"]
    assert after[1].header_size == 16 and after[1].size == 8 + size32 + 100
    assert after[1].payload_offset == before[2].payload_offset  # no sample moved


def test_co64_used_beyond_4_gib() -> None:
    mvhd = mp4box.MovieHeader(0, 0, 0, 1000, 1000, 2)
    track = mp4box.DataTrack(samples=[b"abcd", b"efgh"], durations=[500, 500])
    trak = mp4box.parse_tree(
        mp4box.build_data_trak(track, track_id=2, offsets=[2**32 + 8, 2**32 + 12], mvhd=mvhd)
    ).children[0]
    co64 = trak.find("mdia/minf/stbl/co64")
    assert co64 is not None and trak.find("mdia/minf/stbl/stco") is None
    assert struct.unpack(">IIQQ", co64.payload) == (0, 2, 2**32 + 8, 2**32 + 12)


def test_tarspot_reader_reads_the_writer_output(recording: Path, tmp_path: Path) -> None:
    """Cross-check with the project's own reader (tarspot.video.reader / gpmf)."""
    from tarspot.video.reader import open_video

    end = float(N_FRAMES / FPS)
    t_gyro = np.arange(0.0, end + 0.2, 1 / GYRO_HZ) + 0.0013
    t_gyro = t_gyro[t_gyro < end]
    t_gps = np.arange(0.0, end + 0.2, 1 / GPS_HZ) + 0.021
    t_gps = t_gps[t_gps < end]
    frame_t = [float(k / FPS) for k in range(N_FRAMES)]

    video = open_video(recording)
    assert video.header["model"] == "HERO8 Black"
    assert video.header["firmware"] == "HD8.01.02.50.00"
    tel = video.telemetry
    assert tel is not None and tel.model == "HERO8 Black"
    np.testing.assert_allclose(tel.gyro["t_s"], t_gyro, atol=1e-3)
    got = tel.gyro[["x_rad_s", "y_rad_s", "z_rad_s"]].to_numpy()
    np.testing.assert_allclose(got, gyro_fn(t_gyro), atol=0.51 / 939)
    np.testing.assert_allclose(tel.gps["lat_deg"], gps_fn(t_gps)["lat"], atol=6e-8)
    np.testing.assert_allclose(tel.gps["t_s"], t_gps, atol=5e-3)
    np.testing.assert_allclose(tel.shutter["t_s"], frame_t, atol=1e-4)
    # GPSU: UTC - camera time is constant except for the stale first stamp
    off = (tel.gpsu["utc_s"] - tel.gpsu["t_s"]).to_numpy()
    assert off[0] == pytest.approx(START_UTC - 1.4, abs=2e-3)
    np.testing.assert_allclose(off[1:], START_UTC, atol=2e-3)

    from tarspot.video.info import describe_video

    info = describe_video(recording)
    assert info["camera"]["model"] == "HERO8 Black"
    assert info["camera"]["firmware"] == "HD8.01.02.50.00"
    assert info["frames"] == N_FRAMES

    first = tmp_path / "GH010003.MP4"
    write_recording(first, chapter_s=1.0)
    video = open_video(first)
    assert len(video.chapters) == 3
    np.testing.assert_allclose([f.t_s for f in video.frames()], frame_t, atol=1e-6)
    tel = video.telemetry
    assert tel is not None
    assert len(tel.gyro) == len(t_gyro) and len(tel.shutter) == N_FRAMES
    # one-payload chapters leave the reader only a per-payload rate: a few ms of slack
    np.testing.assert_allclose(tel.gyro["t_s"], t_gyro, atol=4e-3)
    got = tel.gyro[["x_rad_s", "y_rad_s", "z_rad_s"]].to_numpy()
    np.testing.assert_allclose(got, gyro_fn(t_gyro), atol=0.51 / 939)


@pytest.mark.parametrize("chapter_s", [0.35, 0.5, 1.7, 10.0])
def test_any_chaptering_keeps_every_sample_once(tmp_path: Path, chapter_s: float) -> None:
    paths = write_recording(tmp_path / "GH010077.MP4", n_frames=61, chapter_s=chapter_s)
    per_frames = round(chapter_s * 30000 / 1001)
    assert len(paths) == -(-61 // per_frames)
    gyro_t, shut, frames = [], 0, 0
    for p in paths:
        with av.open(str(p)) as c:
            frames += sum(1 for _ in c.decode(video=0))
        for _, _, raw in gpmd_packets(p):
            s = streams_of(raw)
            shut += len(s["SHUT"]["SHUT"])
            stmp = int(s["GYRO"]["STMP"][0, 0])
            gyro_t.append(stmp)
    end = 61 * 1001 / 30000
    t_gyro = np.arange(0.0, end + 0.2, 1 / GYRO_HZ) + 0.0013
    assert frames == 61 and shut == 61
    assert gyro_t == sorted(gyro_t) and len(set(gyro_t)) == len(gyro_t)
    total = sum(
        int(streams_of(raw)["GYRO"]["TSMP"][0, 0]) for raw in [gpmd_packets(paths[-1])[-1][2]]
    )
    assert total == int(np.sum(t_gyro < end))


def test_saturated_imu_is_clipped_like_a_sensor(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "GH010012.MP4"
    with GoProWriter(path, width=W, height=H) as w:
        for k in range(5):
            w.add_frame(frame_image(k))
        w.add_gyro([0.01, 0.02], [[50.0, 0.0, 0.0], [-50.0, 0.0, 0.0]])
    g = streams_of(gpmd_packets(path)[0][2])["GYRO"]["GYRO"]
    assert g[:, 1].tolist() == [32767, -32768]  # X is stored second with ORIN "ZXY"
    assert "saturated" in caplog.text


def test_written_video_has_normal_permissions(tmp_path: Path) -> None:
    """The MP4 is shared like any file (0666 minus the umask), not left 0600 by mkstemp."""
    old = os.umask(0o022)
    try:
        (p,) = write_recording(tmp_path / "GH010003.MP4", n_frames=3)
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o644
