"""End to end on the project's GoPro-like writer: GPMF parses back, chapters join without a gap,
``tarspot info`` describes it, and sync recovers the clock offset/drift the writer was given."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from tarspot.errors import SyncError
from tarspot.flight import Flight
from tarspot.geo.earth import Origin
from tarspot.sync import align, align_gps
from tarspot.video import open_video
from tarspot.video.gopro_write import GoProWriter
from tarspot.video.info import describe_video

FPS = 30000 / 1001
A_TRUE = 1.0 - 35e-6
B_TRUE = 21.75
UTC0 = 1_700_000_000.0
GYRO_HZ = 202.3
R_CB = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # camera -> body
LAT0, LON0 = 38.6, -90.4


def body_rates(t: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(11)
    w = np.zeros((len(t), 3))
    for k in range(3):
        for _ in range(20):
            f = rng.uniform(0.05, 2.0)
            w[:, k] += rng.normal(0, 0.3) * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3))
    return w


def write_recording(path: Path, duration_s: float, *, fix: int = 3, chapter_s: float | None = None,
                    codec: str = "h264", utc_bias_s: float = 0.0) -> list[Path]:  # fmt: skip
    n = int(round(duration_s * FPS))
    with GoProWriter(path, width=128, height=96, fps=29.97, chapter_s=chapter_s, codec=codec,
                     preset="ultrafast", start_utc_s=UTC0 + B_TRUE, tz_offset_min=-300) as w:  # fmt: skip
        rng = np.random.default_rng(0)
        base = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
        for k in range(n):
            w.add_frame(np.roll(base, k, axis=1))
        tv = np.arange(0.0, n / FPS, 1.0 / GYRO_HZ)
        w.add_gyro(tv, body_rates(A_TRUE * tv + B_TRUE) @ R_CB)
        tg = np.arange(0.0, n / FPS, 1.0 / 18.0)
        tl = A_TRUE * tg + B_TRUE
        w.add_gps(tg, LAT0 + 5.0 * tl / 111_000, LON0, 200.0, 5.0, 5.0, fix=fix, dop=0.9,
                  utc_s=UTC0 + tl + utc_bias_s)  # fmt: skip
        paths = w.close()
    return paths


def flight(t_end: float = 120.0) -> Flight:
    t = np.arange(0.0, t_end, 1 / 250.0)
    w = body_rates(t)
    imu = pd.DataFrame({"t_s": t, "gx_rad_s": w[:, 0], "gy_rad_s": w[:, 1], "gz_rad_s": w[:, 2],
                        "ax_m_s2": 0.0, "ay_m_s2": 0.0, "az_m_s2": -9.81})  # fmt: skip
    tp = np.arange(0.0, t_end, 0.1)
    pos = pd.DataFrame({"t_s": tp, "north_m": 5.0 * tp, "east_m": 0.0, "down_m": -10.0})
    vel = pd.DataFrame({"t_s": tp, "vn_m_s": 5.0, "ve_m_s": 0.0, "vd_m_s": 0.0})
    att = pd.DataFrame({"t_s": tp, "roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": 0.0})
    rates = pd.DataFrame(
        {"t_s": t[::5], "p_rad_s": w[::5, 0], "q_rad_s": w[::5, 1], "r_rad_s": w[::5, 2]}
    )
    tg = np.arange(0.0, t_end, 0.2)
    gps = pd.DataFrame({"t_s": tg, "lat_deg": LAT0, "lon_deg": LON0, "alt_m": 200.0, "fix_type": 3,
                        "satellites": 12, "hdop": 0.8, "speed_m_s": 5.0, "utc_s": UTC0 + tg})  # fmt: skip
    return Flight.build(imu=imu, position=pos, velocity=vel, attitude=att, rates=rates, gps=gps,
                        origin=Origin(LAT0, LON0, 190.0, "px4"))  # fmt: skip


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("gopro")
    paths = write_recording(d / "GH010042.MP4", 36.0, chapter_s=15.0)
    assert [p.name for p in paths] == ["GH010042.MP4", "GH020042.MP4", "GH030042.MP4"]
    return paths[0]


@pytest.fixture(scope="module")
def unlocked(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("unlocked")
    return write_recording(d / "GH010007.MP4", 25.0, fix=0)[0]


def test_gpmf_track_parses_with_written_values_and_times(rec: Path) -> None:
    v = open_video(rec)
    tel = v.telemetry
    assert tel is not None and tel.model == "HERO8 Black" and tel.bad_payloads == 0
    g = tel.gyro
    n = int(round(36.0 * FPS))
    tv = np.arange(0.0, n / FPS, 1.0 / GYRO_HZ)
    assert len(g) == len(tv)
    # STMP timing: every sample within a microsecond of when it was written
    assert np.max(np.abs(g["t_s"].to_numpy() - tv)) < 2e-6
    want = body_rates(A_TRUE * tv + B_TRUE) @ R_CB
    got = g[["x_rad_s", "y_rad_s", "z_rad_s"]].to_numpy()
    assert np.max(np.abs(got - want)) <= 0.5 / 939 + 1e-9  # int16 / SCAL quantisation, ORIN undone
    assert tel.streams[f"{tel.device}/GYRO"].rate_hz == pytest.approx(GYRO_HZ, rel=1e-4)
    # SHUT: one per frame, at the frame times
    np.testing.assert_allclose(tel.shutter["t_s"].to_numpy(), v.frame_times(), atol=2e-6)
    # GPS5 and GPSU: the first stamp stale by the writer's 1.4 s, the rest exact
    assert tel.gps["lat_deg"].iloc[0] == pytest.approx(LAT0 + 5.0 * B_TRUE / 111_000, abs=2e-7)
    u = tel.gpsu
    d = (u["utc_s"] - UTC0 - (A_TRUE * u["t_s"] + B_TRUE)).to_numpy()
    assert d[0] == pytest.approx(-1.4, abs=0.002)
    assert np.max(np.abs(d[1:])) < 0.002


def test_chapters_joined_without_gap(rec: Path) -> None:
    v = open_video(rec)
    assert len(v.chapters) == 3
    ft = v.frame_times()
    assert len(ft) == int(round(36.0 * FPS))
    np.testing.assert_allclose(np.diff(ft), 1 / FPS, atol=1.5e-3)  # 1 ms pts rounding
    c1 = v.chapters[1]
    assert c1.offset_s == pytest.approx(v.chapters[0].duration_s)
    assert c1.first_index == v.chapters[0].n_frames
    # telemetry continues across the boundaries on the same clock
    t = v.telemetry.gyro["t_s"].to_numpy()
    assert np.max(np.diff(t)) < 1.5 / GYRO_HZ
    frames = list(v.frames(times_s=[c1.offset_s - 0.02, c1.offset_s + 0.01]))
    assert [f.index for f in frames] == [c1.first_index - 1, c1.first_index]
    # a time at the end of chapter 1 whose nearest frame is chapter 2's first
    nxt = list(v.frames(times_s=[c1.offset_s - 0.005]))
    assert [f.index for f in nxt] == [c1.first_index]


def test_describe_video(rec: Path) -> None:
    info = describe_video(rec)
    assert info["codec"] == "h264" and info["resolution"] == "128x96"
    assert list(info["chapters"]) == ["GH010042.MP4", "GH020042.MP4", "GH030042.MP4"]
    assert info["camera"]["model"] == "HERO8 Black" and info["camera"]["firmware"].startswith("HD8")
    assert info["streams"]["GYRO"]["rate_hz"] == pytest.approx(GYRO_HZ, rel=1e-3)
    assert info["streams"]["GPS5"]["rate_hz"] == pytest.approx(18.0, rel=1e-3)
    assert info["gps"]["lock_fraction"] == 1.0
    start = pd.Timestamp(info["gps"]["utc_start"]).timestamp()
    assert start == pytest.approx(UTC0 + B_TRUE, abs=0.01)  # the stale first GPSU did not leak in
    assert info["duration_s"] == pytest.approx(36.0, abs=0.05)
    assert "local time" in info["creation_time_note"]


def test_sync_recovers_written_clock(rec: Path) -> None:
    v = open_video(rec)
    fl = flight()
    al = align(v, fl)
    assert al.method == "gps+gyro"
    tv = v.frame_times()
    assert np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE))) < 1e-3
    gps = align(v, fl, method="gps")
    assert np.max(np.abs(gps.to_log(tv) - (A_TRUE * tv + B_TRUE))) < 0.01


def test_unlocked_camera_gps_refused_and_auto_falls_back(unlocked: Path) -> None:
    v = open_video(unlocked)
    assert v.telemetry.gps_lock_fraction == 0.0
    fl = flight()
    with pytest.raises(SyncError, match="never locked"):
        align_gps(v.telemetry, fl)
    al = align(v, fl)
    assert al.method == "gyro"
    assert any("gps unavailable" in n and "never locked" in n for n in al.notes)
    tv = v.frame_times()
    assert np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE))) < 1e-3


def test_auto_survives_a_camera_gps_clock_off_by_leap_seconds(tmp_path: Path) -> None:
    """GPSU 18 s off (a camera without the GPS-UTC leap count): gyro over all lags wins."""
    p = write_recording(tmp_path / "GH010003.MP4", 25.0, utc_bias_s=18.0)[0]
    v = open_video(p)
    fl = flight()
    assert align(v, fl, method="gps").b == pytest.approx(B_TRUE + 18.0, abs=0.01)
    al = align(v, fl)
    assert al.method == "gyro"
    warn = [n for n in al.notes if "seed is off by" in n]
    assert warn and "leap seconds" in warn[0]
    assert float(re.search(r"off by ([-+0-9.]+) s", warn[0]).group(1)) == pytest.approx(
        -18.0, abs=0.01
    )
    tv = v.frame_times()
    assert np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE))) < 1e-3


def test_hevc_gopro_file(tmp_path: Path) -> None:
    p = write_recording(tmp_path / "GX010001.MP4", 4.0, codec="hevc")[0]
    v = open_video(p)
    assert v.codec == "hevc"
    assert len(list(v.frames(every_s=1.0))) == 4
    assert v.telemetry is not None and len(v.telemetry.gyro) > 700


class Result:
    def __init__(self, code: int, out: str, err: str) -> None:
        self.returncode, self.stdout, self.stderr = code, out, err


def run(capsys: pytest.CaptureFixture[str], *args: str) -> Result:
    """The real entry point (exit codes, one-line errors), in-process to save interpreter starts."""
    from tarspot.cli.main import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(list(args))
    cap = capsys.readouterr()
    return Result(int(e.value.code or 0), cap.out, cap.err)


def test_cli_sync_end_to_end(
    rec: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from tarspot.logs import read_flight, write_flight

    log = tmp_path / "flight.ulg"
    write_flight(flight(), log)
    assert read_flight(log).has("imu")
    monkeypatch.chdir(tmp_path)
    r = run(
        capsys, "-q", "sync", str(rec), str(log), "--distance", "5", "--plot", "sync.png", "--json"
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["method"] == "gps+gyro"
    assert abs(out["offset_s"] - B_TRUE) < 2e-3
    assert abs(out["drift_ppm"] + 35.0) < 5.0
    df = pd.read_csv(tmp_path / "frames.csv")
    assert len(df) == out["frames"] > 20
    assert {
        "frame_index",
        "t_video_s",
        "t_log_s",
        "utc",
        "lat_deg",
        "agl_m",
        "dt_nearest_s",
    } <= set(df.columns)
    steps = np.diff(df["north_m"].to_numpy())
    assert steps.min() >= 5.0 - 1e-6 and steps.max() < 5.0 + 5.0 / FPS + 0.01
    np.testing.assert_allclose(df["t_log_s"], A_TRUE * df["t_video_s"] + B_TRUE, atol=2e-3)
    img = cv2.imread(str(tmp_path / "sync.png"))
    assert img is not None and img.shape[0] > 300
    # outputs are never overwritten silently
    r2 = run(capsys, "sync", str(rec), str(log))
    assert r2.returncode == 2 and "exists" in r2.stderr and r2.stderr.count("\n") == 1
    r3 = run(
        capsys,
        "sync",
        str(rec),
        str(log),
        "--method",
        "manual",
        "--time-offset",
        "500",
        "--overwrite",
    )
    assert r3.returncode == 2 and "do not overlap" in r3.stderr and "Traceback" not in r3.stderr
    r4 = run(capsys, "info", str(rec), "--json")
    assert r4.returncode == 0 and json.loads(r4.stdout)["camera"]["model"] == "HERO8 Black"
