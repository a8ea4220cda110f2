"""Time alignment on synthetic signals with a known clock offset and drift (Flight built in memory)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from tarspot.errors import InputError, MissingDataError, NoOverlapError, SyncError
from tarspot.flight import Flight
from tarspot.geo.earth import Origin
from tarspot.sync import (
    Alignment,
    align_gps,
    align_gyro,
    align_manual,
    align_trigger,
    check_overlap,
    frame_poses,
    select_frames,
    sync_plot,
)
from tarspot.video.gpmf import Telemetry

A_TRUE = 1.0 + 42e-6  # camera clock slow by 42 ppm against the log
B_TRUE = 83.4567  # log time of video time 0
UTC0 = 1_723_000_000.0  # UTC at log time 0
FPS = 30000 / 1001

# camera -> body: camera x = body y, camera y = -body z, camera z = -body x (a tilted mount)
R_CB = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def body_rates(t: np.ndarray, seed: int = 7) -> np.ndarray:
    """Smooth, non-periodic body rates (rad/s), (N, 3): a flight's attitude corrections."""
    rng = np.random.default_rng(seed)
    w = np.zeros((len(t), 3))
    for k in range(3):
        for _ in range(25):
            f = rng.uniform(0.05, 2.5)
            w[:, k] += rng.normal(0, 0.25) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return w


def imu_flight(
    t_end: float = 300.0,
    rate: float = 250.0,
    *,
    noise: float = 0.0,
    seed: int = 1,
    rates_only: bool = False,
) -> Flight:
    t = np.arange(0.0, t_end, 1.0 / rate)
    w = body_rates(t)
    rng = np.random.default_rng(seed)
    if noise:
        w = w + rng.normal(0, noise, w.shape) + 0.25 * np.sin(2 * np.pi * 83.0 * t + 0.4)[:, None]
    if rates_only:
        return Flight.build(
            rates=pd.DataFrame(
                {"t_s": t, "p_rad_s": w[:, 0], "q_rad_s": w[:, 1], "r_rad_s": w[:, 2]}
            )
        )
    imu = pd.DataFrame({"t_s": t, "gx_rad_s": w[:, 0], "gy_rad_s": w[:, 1], "gz_rad_s": w[:, 2],
                        "ax_m_s2": 0.0, "ay_m_s2": 0.0, "az_m_s2": -9.81})  # fmt: skip
    return Flight.build(imu=imu)


def camera_gyro(
    t_video_end: float = 180.0, *, rate: float = 197.455, noise: float = 0.0, seed: int = 2
) -> Telemetry:
    """What the camera measures: body rates at the log time of each sample, in camera axes."""
    tv = np.arange(0.0, t_video_end, 1.0 / rate)
    wb = body_rates(A_TRUE * tv + B_TRUE)
    wc = wb @ R_CB  # R_CB.T @ w per row
    if noise:
        rng = np.random.default_rng(seed)
        wc = wc + rng.normal(0, noise, wc.shape) + 0.25 * np.sin(2 * np.pi * 83.0 * tv)[:, None]
        wc = np.round(wc * 939) / 939  # int16 / SCAL 939 quantisation as on a HERO8
    df = pd.DataFrame({"t_s": tv, "x_rad_s": wc[:, 0], "y_rad_s": wc[:, 1], "z_rad_s": wc[:, 2]})
    return Telemetry.from_frames(gyro=df, device="HERO8 Black", model="HERO8 Black")


# ----------------------------------------------------------------------------- gyro
def test_gyro_clean_recovers_offset_drift_and_mount() -> None:
    al = align_gyro(camera_gyro(), imu_flight())
    assert abs(al.b - B_TRUE) < 1e-3
    assert abs(al.drift_ppm - 42.0) < 3.0
    assert al.method == "gyro" and al.confidence > 0.9
    assert al.residual_s < 1e-3
    np.testing.assert_allclose(np.array(al.details["camera_to_body"]), R_CB, atol=0.02)
    assert len(al.details["windows"]) >= 3
    # every frame of a 180 s video lands within 1 ms of its true log time
    tv = np.arange(0, 180, 1 / FPS)
    assert np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE))) < 1e-3


def test_gyro_realistic_within_a_frame_period() -> None:
    # noise, 83 Hz vibration, int16 quantisation, 197 Hz camera vs 250 Hz log
    al = align_gyro(camera_gyro(noise=0.05), imu_flight(noise=0.05))
    tv = np.arange(0, 180, 1 / FPS)
    err = np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE)))
    assert err < 1.0 / FPS
    assert err < 5e-3  # in practice a few ms at most
    assert al.confidence > 0.7


def test_gyro_from_body_rates_at_low_rate() -> None:
    al = align_gyro(camera_gyro(), imu_flight(rate=50.0, rates_only=True))
    assert abs(al.b - B_TRUE) < 2e-3
    assert any("body rates" in n for n in al.notes)


def test_gyro_seeded_search_window() -> None:
    seed = align_manual(B_TRUE + 0.8)
    al = align_gyro(camera_gyro(60.0), imu_flight(), seed=seed, search_s=2.0)
    assert abs(al.b + (al.a - 1) * 30 - (B_TRUE + (A_TRUE - 1) * 30)) < 1e-3
    # a search window that excludes the truth cannot find it: confidence or offset reveal it
    far = align_manual(B_TRUE + 30.0)
    try:
        bad = align_gyro(camera_gyro(60.0), imu_flight(), seed=far, search_s=2.0)
    except SyncError:
        return
    assert abs(bad.b - B_TRUE) > 1.0 and bad.confidence < 0.5


def test_gyro_errors() -> None:
    with pytest.raises(SyncError, match="no gyro"):
        align_gyro(None, imu_flight())
    no_imu = Flight.build(
        position=pd.DataFrame({"t_s": [0.0, 1.0], "north_m": 0.0, "east_m": 0.0, "down_m": 0.0})
    )
    with pytest.raises(MissingDataError, match="IMU gyro, body rates or attitude"):
        align_gyro(camera_gyro(), no_imu)
    still = Telemetry.from_frames(
        gyro=pd.DataFrame(
            {"t_s": np.arange(0, 60, 0.005), "x_rad_s": 0.0, "y_rad_s": 0.0, "z_rad_s": 0.0}
        )
    )
    with pytest.raises(SyncError, match="not enough rotation"):
        align_gyro(still, imu_flight())


# ----------------------------------------------------------------------------- gps
def gps_flight(t_end: float = 900.0, *, log_drift_ppm: float = 0.0) -> Flight:
    t = np.arange(0.0, t_end, 0.2)
    gps = pd.DataFrame({"t_s": t, "lat_deg": 38.6, "lon_deg": -90.4, "alt_m": 200.0, "fix_type": 3,
                        "satellites": 14, "hdop": 0.7, "speed_m_s": 5.0,
                        "utc_s": UTC0 + t * (1 + log_drift_ppm * 1e-6)})  # fmt: skip
    return Flight.build(gps=gps)


def gpsu_telemetry(
    duration: float = 600.0, *, fix: int = 3, stale_s: float = 1.4, seed: int = 0
) -> Telemetry:
    """One GPSU per 1.001 s payload, quantised to 18 Hz GPS epochs; the first one stale."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.001) + 0.02
    true_utc = UTC0 + A_TRUE * t + B_TRUE
    epoch = 1 / 18
    utc = np.floor(true_utc / epoch) * epoch + rng.uniform(0, epoch, len(t)) * 0.0
    utc = np.round(true_utc + rng.uniform(-epoch / 2, epoch / 2, len(t)), 3)
    utc[0] -= stale_s
    g = pd.DataFrame({"t_s": t, "utc_s": utc, "fix": float(fix)})
    return Telemetry.from_frames(gpsu=g)


def test_gps_recovers_offset_and_skips_stale_first() -> None:
    al = align_gps(gpsu_telemetry(), gps_flight())
    mid = 300.0
    assert abs(al.to_log(mid) - (A_TRUE * mid + B_TRUE)) < 0.01
    assert al.method == "gps" and al.confidence > 0.5
    assert any("stale" in n for n in al.notes)
    assert al.details["gpsu_used"] < al.details["gpsu_total"]
    assert abs(al.drift_ppm - 42.0) < 25.0  # drift visible over a 10-minute recording


def test_gps_log_drift_against_utc_is_used() -> None:
    # the log's clock runs 80 ppm fast against UTC: t_log = (utc - UTC0) / (1 + 80e-6)
    fl = gps_flight(log_drift_ppm=80.0)
    al = align_gps(gpsu_telemetry(), fl)
    t = 500.0
    true_log = (A_TRUE * t + B_TRUE) / (1 + 80e-6)
    assert abs(al.to_log(t) - true_log) < 0.015


def test_gps_refuses_unlocked_camera_and_log_without_utc() -> None:
    with pytest.raises(SyncError, match="never locked"):
        align_gps(gpsu_telemetry(fix=0), gps_flight())
    with pytest.raises(SyncError, match="no GPMF"):
        align_gps(None, gps_flight())
    no_utc = imu_flight(10.0)
    with pytest.raises(MissingDataError, match="UTC"):
        align_gps(gpsu_telemetry(), no_utc)


def test_gps_no_overlap_states_both_spans() -> None:
    late = gps_flight(60.0)  # log covers UTC0 .. UTC0 + 60 s; the video starts at UTC0 + 83 s
    with pytest.raises(NoOverlapError) as e:
        align_gps(gpsu_telemetry(30.0), late)
    msg = str(e.value)
    assert "camera GPS" in msg and "log" in msg and msg.count("UTC") >= 2
    assert "2024-08-07T03:08" in msg  # UTC0 + 83 s, ISO


def test_overlap_check_on_log_clock() -> None:
    fl = imu_flight(100.0)
    with pytest.raises(
        NoOverlapError, match=r"video covers log time 500\.000 to 560\.000 s.*log covers 0\.000 to"
    ):
        check_overlap(align_manual(500.0), (0.0, 60.0), fl)
    check_overlap(align_manual(-30.0), (0.0, 60.0), fl)  # partial overlap is fine


def test_manual() -> None:
    al = align_manual(12.5)
    assert al.to_log(1.0) == pytest.approx(13.5)
    assert al.to_video(13.5) == pytest.approx(1.0)
    with pytest.raises(InputError):
        align_manual(float("nan"))


# ----------------------------------------------------------------------------- trigger
def test_trigger_every_nth_frame_recovers_offset_and_drift() -> None:
    ft = np.arange(0, 120, 1 / FPS)
    k = np.arange(7, len(ft), 15)  # a trigger on every 15th frame from frame 7
    tt = A_TRUE * ft[k] + B_TRUE
    fl = Flight.build(triggers=pd.DataFrame({"t_s": tt, "seq": np.arange(len(k)), "lat_deg": np.nan,
                                             "lon_deg": np.nan, "alt_m": np.nan, "utc_s": np.nan}))  # fmt: skip
    # A seed within half a frame period picks the right frames; the fit then gets the drift.
    seed = align_manual(B_TRUE + 0.012)
    al = align_trigger(ft, fl, seed=seed)
    err = np.max(np.abs(al.to_log(ft) - (A_TRUE * ft + B_TRUE)))
    assert err < 1e-4
    assert abs(al.drift_ppm - 42.0) < 1.0
    assert al.details["matched"] == len(k)
    # unseeded: the first trigger is the first frame
    fl0 = Flight.build(triggers=pd.DataFrame({"t_s": A_TRUE * ft[::15] + B_TRUE, "seq": 0.0, "lat_deg": np.nan,
                                              "lon_deg": np.nan, "alt_m": np.nan, "utc_s": np.nan}))  # fmt: skip
    al0 = align_trigger(ft, fl0)
    assert np.max(np.abs(al0.to_log(ft) - (A_TRUE * ft + B_TRUE))) < 1 / FPS
    with pytest.raises(MissingDataError, match="trigger"):
        align_trigger(ft, imu_flight(10.0))


# ----------------------------------------------------------------------------- poses
def survey_flight() -> Flight:
    t = np.arange(0.0, 200.0, 0.1)
    pos = pd.DataFrame({"t_s": t, "north_m": 5.0 * t, "east_m": 2.0, "down_m": -12.0})
    vel = pd.DataFrame({"t_s": t, "vn_m_s": 5.0, "ve_m_s": 0.0, "vd_m_s": 0.0})
    att = pd.DataFrame({"t_s": t, "roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": 0.0})
    rates = pd.DataFrame({"t_s": t, "p_rad_s": 0.01, "q_rad_s": 0.02, "r_rad_s": 0.03})
    return Flight.build(position=pos, velocity=vel, attitude=att, rates=rates,
                        origin=Origin(38.6, -90.4, 180.0, "wgs84"))  # fmt: skip


def test_frame_poses_interpolate_at_aligned_times() -> None:
    fl = survey_flight()
    al = Alignment(a=1.0, b=50.0, method="manual")
    p = frame_poses(fl, al, [0.0, 1.23, 400.0])
    assert list(p.columns)[:3] == ["t_video_s", "t_log_s", "north_m"]
    assert p["t_log_s"].tolist() == [50.0, 51.23, 450.0]
    assert p["north_m"].iloc[1] == pytest.approx(5 * 51.23)
    assert p["agl_m"].iloc[0] == pytest.approx(12.0)
    assert p["speed_m_s"].iloc[0] == pytest.approx(5.0)
    assert p["q_rad_s"].iloc[0] == pytest.approx(0.02)
    assert p["dt_nearest_s"].iloc[1] == pytest.approx(0.03, abs=1e-9)
    assert p["lat_deg"].iloc[0] > 38.6 and p["alt_m"].iloc[0] == pytest.approx(192.0, abs=0.01)
    assert math.isnan(p["north_m"].iloc[2])  # outside the log
    q = frame_poses(fl, al, [0.0], ground_alt_m=170.0)
    assert q["agl_m"].iloc[0] == pytest.approx(22.0, abs=0.01)


def test_select_frames_every_distance_overlap() -> None:
    fl = survey_flight()
    al = Alignment(a=1.0, b=50.0, method="manual")
    ft = np.arange(0, 100, 1 / FPS)
    ev = select_frames(ft, fl, al, every_s=2.0)
    assert len(ev) == 50 and np.allclose(np.diff(ev), 2.0, atol=1 / FPS)
    dist = select_frames(ft, fl, al, distance_m=3.0)
    steps = np.diff(5.0 * dist)
    assert steps.min() >= 3.0 - 1e-9 and steps.max() < 3.0 + 5.0 / FPS
    # overlap: consecutive kept frames advance (1 - overlap) x the along-track footprint
    ov = select_frames(ft, fl, al, overlap=0.75)
    adv = np.diff(5.0 * ov)
    from tarspot.geo.camera import Camera
    from tarspot.geo.project import footprint

    cam = Camera.load("hero8-linear", width=1920, height=1080)
    fp = footprint(cam, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, height_m=12.0, n_per_edge=8)
    length = float(np.ptp(fp[:, 0]))
    ov2 = select_frames(ft, fl, al, overlap=0.75, camera=cam)
    adv2 = np.diff(5.0 * ov2)
    assert adv2.min() >= 0.25 * length - 1e-6 and adv2.max() < 0.25 * length + 5.0 / FPS
    assert len(adv) > 5
    with pytest.raises(InputError):
        select_frames(ft, fl, al, every_s=1.0, distance_m=2.0)
    with pytest.raises(NoOverlapError):
        select_frames(ft, fl, Alignment(b=1000.0), every_s=1.0)


def test_plot_is_an_image() -> None:
    al = align_gyro(camera_gyro(40.0), imu_flight(100.0))
    img = sync_plot(al, width=800, height=600)
    assert img.shape == (600, 800, 3) and img.dtype == np.uint8
    assert (img < 250).any()  # something was drawn


def test_trigger_events_unrelated_to_frames_get_no_confidence() -> None:
    ft = np.arange(0, 60, 1 / FPS)
    rng = np.random.default_rng(4)
    tt = B_TRUE + np.sort(rng.uniform(0, 60, 40))  # e.g. photo triggers on a timer
    tt[0] = B_TRUE
    fl = Flight.build(triggers=pd.DataFrame({"t_s": tt, "seq": 0.0, "lat_deg": np.nan, "lon_deg": np.nan,
                                             "alt_m": np.nan, "utc_s": np.nan}))  # fmt: skip
    al = align_trigger(ft, fl)
    assert al.confidence < 0.2
    assert any("not captures of this camera" in n for n in al.notes)


def test_gyro_against_rates_derived_from_attitude() -> None:
    """A log with attitude only (no IMU, no rates): body rates come from the Euler angles."""
    from scipy.spatial.transform import Rotation

    t = np.arange(0.0, 150.0, 1 / 50.0)
    w = body_rates(t)
    # integrate the body rates into an attitude (quaternion product per step)
    rot = [Rotation.identity()]
    for k in range(len(t) - 1):
        rot.append(rot[-1] * Rotation.from_rotvec(0.5 * (w[k] + w[k + 1]) / 50.0))
    ypr = Rotation.concatenate(rot).as_euler("ZYX")
    att = pd.DataFrame(
        {"t_s": t, "roll_rad": ypr[:, 2], "pitch_rad": ypr[:, 1], "yaw_rad": ypr[:, 0]}
    )
    fl = Flight.build(attitude=att)
    al = align_gyro(camera_gyro(60.0), fl)
    assert abs(al.b - B_TRUE) < 0.01  # one 50 Hz attitude sample is 20 ms
    assert any("derived from attitude" in n for n in al.notes)
