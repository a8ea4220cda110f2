"""Survey renderer: truth on diseased pixels, decoded frames/timestamps, GPMF telemetry, clocks."""

from __future__ import annotations

import json
import logging
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import av
import cv2
import numpy as np
import pandas as pd
import pytest

from tarspot.errors import InputError, MissingDataError
from tarspot.geo.camera import Camera
from tarspot.geo.earth import Origin, geodetic_to_ned
from tarspot.geo.project import R_BC_NADIR, ground_to_pixels
from tarspot.sim.field import CLASS_DRY, CLASS_DRY_SPECK, Field, FieldConfig
from tarspot.sim.render import SurveyRenderer, Trajectory, _motion_kernel, render_survey

ORIGIN = Origin(38.6, -90.4, 150.0, "wgs84")


@dataclass
class FakeSim:
    """The attributes of the simulator's SimResult that render_survey uses."""

    truth: pd.DataFrame
    origin: Origin = ORIGIN
    utc_start_s: float = 1_760_000_000.0
    seed: int = 5
    config: dict = field(default_factory=dict)


def straight_pass(
    *,
    start_ne: tuple[float, float],
    heading_deg: float = 0.0,
    speed: float = 4.0,
    agl: float = 8.0,
    duration: float = 4.0,
    rate: float = 200.0,
    wobble: float = 0.04,
    yaw_rate: float = 0.0,
) -> FakeSim:
    t = np.arange(0.0, duration, 1.0 / rate)
    h = math.radians(heading_deg)
    roll = wobble * np.sin(2 * math.pi * 0.9 * t)
    pitch = -0.04 + wobble * np.sin(2 * math.pi * 0.5 * t + 1.0)
    yaw = h + yaw_rate * t
    df = pd.DataFrame(
        {
            "t_s": t,
            "north_m": start_ne[0] + speed * t * math.cos(h),
            "east_m": start_ne[1] + speed * t * math.sin(h),
            "down_m": np.full_like(t, -agl),
            "vn_m_s": np.full_like(t, speed * math.cos(h)),
            "ve_m_s": np.full_like(t, speed * math.sin(h)),
            "vd_m_s": np.zeros_like(t),
            "roll_rad": roll,
            "pitch_rad": pitch,
            "yaw_rad": (yaw + math.pi) % (2 * math.pi) - math.pi,
            "p_rad_s": np.gradient(roll, t),
            "q_rad_s": np.gradient(pitch, t),
            "r_rad_s": np.full_like(t, yaw_rate),
        }
    )
    return FakeSim(df)


@pytest.fixture(scope="module")
def small_field() -> Field:
    return Field("small")


def _over_patch(f: Field, **kw) -> FakeSim:
    d = f.diseased
    centre = d[["north_m", "east_m"]].median().to_numpy()
    return straight_pass(start_ne=(centre[0] - 6.0, centre[1]), **kw)


def test_truth_points_fall_on_rendered_diseased_pixels(small_field: Field, tmp_path: Path) -> None:
    sim = _over_patch(small_field, duration=3.0)
    summary = render_survey(
        sim,
        tmp_path / "v.mp4",
        field=small_field,
        resolution="540p",
        truth_path=tmp_path / "truth.geojson",
        clock_offset_s=0.2,
        duration_s=0.5,
        seed=1,
    )
    doc = json.loads((tmp_path / "truth.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    assert doc["tarspot"]["clock_offset_s"] == 0.2
    feats = doc["features"]
    assert len(feats) == len(small_field.diseased)
    cam = Camera.load("hero8-linear", resolution="540p")
    renderer = SurveyRenderer(
        Trajectory(sim.truth), small_field, cam, texel_m=summary.texel_m, rolling_shutter=True
    )
    t_sim = 1.5
    cls, pid = renderer.render_labels(t_sim)
    img, _ = renderer.render(t_sim)
    checked = centre_hits = 0
    for feat in feats:
        props = feat["properties"]
        if props["dry_area_m2"] < 0.002:
            continue
        lon, lat = feat["geometry"]["coordinates"]
        n, e, _ = geodetic_to_ned(lat, lon, ORIGIN.alt_m - props["height_m"], ORIGIN)
        # the lat/lon really is the local point (exact WGS 84, 7 decimals ~ 1 cm)
        assert float(n) == pytest.approx(props["north_m"], abs=0.02)
        assert float(e) == pytest.approx(props["east_m"], abs=0.02)
        # rolling shutter: the row is captured at t + (v / (H - 1) - 1/2) readout; iterate
        t_row = t_sim
        for _ in range(3):
            pose = renderer.pose(t_row)
            u, v, ok = ground_to_pixels(
                cam,
                float(n) - float(pose["north_m"]),
                float(e) - float(pose["east_m"]),
                roll_rad=float(pose["roll_rad"]),
                pitch_rad=float(pose["pitch_rad"]),
                yaw_rad=float(pose["yaw_rad"]),
                height_m=float(-pose["down_m"] - props["height_m"]),
                in_image=False,
            )
            t_row = t_sim + (v[0] / (cam.height - 1) - 0.5) * cam.readout_s
        if not ok[0] or not (8 < u[0] < cam.width - 8 and 8 < v[0] < cam.height - 8):
            continue
        iu, iv = int(round(u[0])), int(round(v[0]))
        win_cls = cls[iv - 1 : iv + 2, iu - 1 : iu + 2]
        win_pid = pid[iv - 1 : iv + 2, iu - 1 : iu + 2]
        hit = np.isin(win_cls, (CLASS_DRY, CLASS_DRY_SPECK)) & (win_pid == props["id"])
        assert hit.any(), f"plant {props['id']} at ({u[0]:.1f}, {v[0]:.1f})"
        centre_hits += bool(hit[1, 1])
        # and the rendered colour there is straw/tan, not green
        rgb = img[iv - 1 : iv + 2, iu - 1 : iu + 2].reshape(-1, 3).astype(float).mean(0)
        assert rgb[0] > rgb[1] * 0.95 and rgb[0] > rgb[2] * 1.1
        checked += 1
    assert checked >= 3 and centre_hits >= 0.8 * checked


def test_decoded_frames_timestamps_and_gpmf(small_field: Field, tmp_path: Path) -> None:
    sim = _over_patch(small_field, duration=4.0, yaw_rate=0.3)
    path = tmp_path / "GH010001.MP4"
    summary = render_survey(
        sim,
        path,
        field=small_field,
        resolution="180p",
        fps=29.97,
        clock_offset_s=0.35,
        clock_drift_ppm=40.0,
        truth_path=tmp_path / "t.geojson",
        duration_s=3.0,
        gps_lock_s=0.5,
    )
    n = summary.n_frames
    assert n == int(3.0 * 30000 / 1001) + 1
    with av.open(str(path)) as c:
        vs = c.streams.video[0]
        times = [float(fr.pts * fr.time_base) for fr in c.decode(vs)]
    assert len(times) == n
    np.testing.assert_allclose(times, np.arange(n) * 1001 / 30000, atol=1e-6)
    cap = cv2.VideoCapture(str(path))
    count = 0
    while cap.read()[0]:
        count += 1
    assert count == n
    # gpmd packets demux with timestamps; an independent KLV walk finds DEVC/STRM/GYRO
    with av.open(str(path)) as c:
        data = [s for s in c.streams if s.type == "data"]
        assert data
        packets = [p for p in c.demux(data[0]) if p.size]
    assert len(packets) >= 3 and packets[0].pts == 0
    seen: set[bytes] = set()

    def walk(buf: bytes) -> None:
        i = 0
        while i + 8 <= len(buf):
            key = buf[i : i + 4]
            typ = buf[i + 4]
            size, rep = buf[i + 5], struct.unpack(">H", buf[i + 6 : i + 8])[0]
            ln = size * rep
            seen.add(key)
            if typ == 0:
                walk(buf[i + 8 : i + 8 + ln])
            i += 8 + ((ln + 3) & ~3)

    walk(bytes(packets[1]))
    assert {b"DEVC", b"STRM", b"GYRO", b"ACCL", b"GPS5", b"SHUT"} <= seen
    # tarspot's reader: gyro is the body rate in camera axes, on the camera clock
    from tarspot.video.reader import open_video

    tel = open_video(path).telemetry
    assert tel is not None
    g = tel.gyro
    t_sim = 0.35 + g["t_s"].to_numpy() * (1 + 40e-6)
    traj = Trajectory(sim.truth)
    p, q, r = traj.at(t_sim, "p_rad_s", "q_rad_s", "r_rad_s")
    expect = np.stack([p, q, r], -1) @ R_BC_NADIR  # body -> camera axes
    got = g[["x_rad_s", "y_rad_s", "z_rad_s"]].to_numpy()
    assert np.median(np.abs(got - expect), axis=0).max() < 0.03
    assert 185 < len(g) / 3.0 < 202  # ~200 Hz nominal, a few percent slow
    gps = tel.gps[tel.gps["fix"] >= 3]
    gn, ge, _ = geodetic_to_ned(gps["lat_deg"], gps["lon_deg"], gps["alt_m"], ORIGIN)
    tn, te = traj.at(0.35 + gps["t_s"].to_numpy() * (1 + 40e-6), "north_m", "east_m")
    assert np.median(np.hypot(gn - tn, ge - te)) < 6.0
    # the frames table carries the true clock relation
    frames = pd.read_csv(tmp_path / "t_frames.csv")
    np.testing.assert_allclose(
        frames["t_sim_s"], 0.35 + frames["t_video_s"] * (1 + 40e-6), atol=1e-8
    )
    assert len(frames) == n


def test_trajectory_leaving_the_field_warns_and_renders_soil(
    small_field: Field, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    sim = straight_pass(start_ne=(200.0, 200.0), duration=1.0)
    with caplog.at_level(logging.WARNING, logger="tarspot.sim.render"):
        summary = render_survey(
            sim, tmp_path / "out.mp4", field=small_field, resolution="180p", gpmf=False
        )
    assert summary.warnings and "outside the field" in summary.warnings[0]
    assert any("outside the field" in r.message for r in caplog.records)
    assert summary.over_field_frac == 0.0
    with av.open(str(tmp_path / "out.mp4")) as c:
        frame = next(c.decode(video=0)).to_ndarray(format="rgb24").astype(float)
        assert not [s for s in c.streams if s.type == "data"]  # plain MP4
    r, g, b = frame.reshape(-1, 3).mean(0)
    assert r > g > b  # brown soil, not green canopy nor sky


def test_motion_blur_grows_with_speed(small_field: Field) -> None:
    cam = Camera.load("hero8-linear", resolution="360p")
    blur = []
    for speed in (0.5, 6.0, 12.0):
        sim = _over_patch(small_field, speed=speed, wobble=0.0)
        rend = SurveyRenderer(
            Trajectory(sim.truth), small_field, cam, texel_m=0.01, shutter_s=1 / 60
        )
        blur.append(rend.image_motion_px(1.0))
    lengths = [math.hypot(*b) for b in blur]
    assert lengths[0] < 0.5 < lengths[1] < lengths[2]
    # ground moves toward the image bottom when flying forward (image top = nose)
    assert blur[2][1] > 0 and abs(blur[2][0]) < 0.2 * blur[2][1]
    # pinhole estimate: v * shutter * f / h
    h = 8.0 - small_field.canopy_plane_m
    assert lengths[2] == pytest.approx(12.0 / 60 * cam.fy / h, rel=0.1)
    k = _motion_kernel(3.0, 4.0)
    assert k.sum() == pytest.approx(1.0) and k.shape[0] >= 5


def test_colour_thresholds_on_rendered_frames(small_field: Field) -> None:
    """After sun, clouds and white balance the paper's ranking still holds: Lab >> RGB."""
    from tarspot.color import paper_sets

    sets = {s.name: s for s in paper_sets()}
    sim = _over_patch(small_field, agl=5.0, speed=1.0)
    cam = Camera.load("hero8-linear", resolution="540p")
    rend = SurveyRenderer(Trajectory(sim.truth), small_field, cam, texel_m=0.006, noise_sigma=0.0)
    rates: dict[str, list[float]] = {k: [] for k in sets}
    for t in (1.0, 2.5, 3.5):
        img, _ = rend.render(t)
        cls, _ = rend.render_labels(t)
        dry = img[np.isin(cls, (CLASS_DRY,))]
        if len(dry) < 50:
            continue
        for k, s in sets.items():
            rates[k].append(float(s.mask(dry.reshape(-1, 1, 3)).mean()))
    lab = np.mean(rates["lab"])
    assert lab > 0.6 and lab > 2 * np.mean(rates["rgb"])


def test_bad_inputs(small_field: Field, tmp_path: Path) -> None:
    sim = straight_pass(start_ne=(0.0, 0.0), duration=1.0)
    with pytest.raises(MissingDataError, match="p_rad_s"):
        render_survey(
            FakeSim(sim.truth.drop(columns=["p_rad_s"])), tmp_path / "a.mp4", field=small_field
        )
    with pytest.raises(InputError, match="after the flight"):
        render_survey(sim, tmp_path / "b.mp4", field=small_field, clock_offset_s=5.0)
    with pytest.raises(InputError, match="SimResult"):
        render_survey(object(), tmp_path / "c.mp4")
    with pytest.raises(InputError, match="shutter"):
        render_survey(sim, tmp_path / "d.mp4", field=small_field, shutter_s=0.5)
    bad = tmp_path / "bad.toml"
    bad.write_text("[crop]\nleaf_width_m = 3.0\n")
    with pytest.raises(InputError, match="crop.leaf_width_m"):
        render_survey(sim, tmp_path / "e.mp4", field=bad)
    assert isinstance(FieldConfig.load("small"), FieldConfig)


def test_chapters_and_wide_lens(small_field: Field, tmp_path: Path) -> None:
    """GoPro chaptering through the writer; the reader joins chapters on one timeline."""
    from tarspot.video.reader import open_video

    sim = _over_patch(small_field, duration=3.0)
    first = tmp_path / "GH010007.MP4"
    s = render_survey(
        sim, first, field=small_field, camera="hero8-wide", resolution="180p", chapter_s=1.0,
        duration_s=2.5,
    )  # fmt: skip
    assert [p.name for p in s.video_paths] == ["GH010007.MP4", "GH020007.MP4", "GH030007.MP4"]
    video = open_video(first)
    times = [f.t_s for f in video.frames()]
    assert len(times) == s.n_frames
    np.testing.assert_allclose(np.diff(times), 1001 / 30000, atol=2e-3)
    assert s.camera == "hero8-wide"


def test_yaw_rate_blurs_tangentially(small_field: Field) -> None:
    """A pure yaw rate moves opposite image corners in opposite directions."""
    sim = _over_patch(small_field, speed=0.0, wobble=0.0, yaw_rate=1.5)
    cam = Camera.load("hero8-linear", resolution="360p")
    rend = SurveyRenderer(Trajectory(sim.truth), small_field, cam, texel_m=0.01, shutter_s=1 / 60)
    us = np.array([0.1, 0.9]) * cam.width
    vs = np.array([0.5, 0.5]) * cam.height
    du, dv = rend.image_motion_field(1.0, us, vs)
    assert dv[0] * dv[1] < 0 and abs(dv).min() > 1.0 and abs(du).max() < 0.5 * abs(dv).min()
    img, _ = rend.render(1.0)
    sharp = SurveyRenderer(
        Trajectory(sim.truth), small_field, cam, texel_m=0.01, shutter_s=1 / 60, motion_blur=False
    ).render(1.0)[0]

    def lap_var(x: np.ndarray) -> float:
        g = cv2.cvtColor(x, cv2.COLOR_RGB2GRAY)
        return float(cv2.Laplacian(g, cv2.CV_64F).var())

    w3, h3 = cam.width // 3, cam.height // 3
    mid = slice(h3, 2 * h3)
    left, right, centre = slice(0, w3), slice(2 * w3, 3 * w3), slice(w3, 2 * w3)
    ratio = {
        k: lap_var(img[mid, c]) / lap_var(sharp[mid, c])
        for k, c in (("left", left), ("right", right), ("centre", centre))
    }
    # the sides blurred, the centre (near the rotation axis) much less
    assert ratio["left"] < 0.8 and ratio["right"] < 0.8, ratio
    assert ratio["centre"] > ratio["left"] + 0.1 and ratio["centre"] > ratio["right"] + 0.1, ratio


def _decode_rgb(path: Path) -> np.ndarray:
    with av.open(str(path)) as c:
        return np.stack([fr.to_ndarray(format="rgb24") for fr in c.decode(c.streams.video[0])])


def test_tile_worker_process_gives_the_same_video(
    small_field: Field, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Tiles made ahead of the camera by the worker process = tiles made in the render loop."""
    sim = _over_patch(small_field, duration=3.5, speed=9.0)
    made_here: list[int] = []
    orig = Field.render_window

    def counting(self: Field, *a, **k):  # type: ignore[no-untyped-def]
        made_here.append(1)
        return orig(self, *a, **k)

    monkeypatch.setattr(Field, "render_window", counting)
    videos = []
    n_local = []
    for worker in (False, True):
        made_here.clear()
        path = tmp_path / f"w{int(worker)}.mp4"
        render_survey(
            sim,
            path,
            field=FieldConfig.load("small"),  # a fresh field (empty tile cache) each time
            resolution="180p",
            duration_s=2.0,
            gpmf=False,
            texel_m=0.012,
            tile_process=worker,
        )
        videos.append(_decode_rgb(path))
        n_local.append(len(made_here))
    assert n_local[1] < n_local[0]  # the worker made some of the tiles
    assert videos[0].shape == videos[1].shape
    assert np.array_equal(videos[0], videos[1])
