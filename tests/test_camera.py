"""Camera model: lens maths checked against OpenCV as an independent oracle, loading, errors."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from tarspot.errors import FormatError, InputError, TarspotError
from tarspot.geo.camera import BUILTIN_PROFILES, Camera, parse_resolution


@pytest.fixture(params=["hero8-linear", "hero8-wide"])
def profile(request: pytest.FixtureRequest) -> str:
    return str(request.param)


def _random_rays(n: int, max_theta_deg: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    theta = np.radians(rng.uniform(0.0, max_theta_deg, n))
    phi = rng.uniform(-math.pi, math.pi, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def test_notes_intrinsics_and_scaling() -> None:
    cam = Camera.load("hero8-linear")
    assert (cam.width, cam.height) == (3840, 2160)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (1834.4, 1838.7, 1923.6, 1081.3)
    assert cam.dist == (0.3264, 0.1578, 0.0024, 0.0764)
    small = Camera.load("hero8-linear", width=1280, height=720)
    assert small.fx == pytest.approx(1834.4 / 3) and small.cy == pytest.approx(1081.3 / 3)
    assert small.dist == cam.dist and small.calib_width == 3840
    assert Camera.load("linear", resolution="1080p").K[0, 0] == pytest.approx(1834.4 / 2)
    assert Camera.load("hero8-wide", width=1920).height == 1080
    for name in BUILTIN_PROFILES:
        assert Camera.load(name).readout_s == pytest.approx(0.017)


@pytest.mark.parametrize(
    ("name", "hfov", "vfov", "dfov"),
    [("hero8-wide", 117.9, 68.9, 132.4), ("hero8-linear", 92.6, 60.9, 100.3)],
)
def test_fov_matches_notes(name: str, hfov: float, vfov: float, dfov: float) -> None:
    h, v, d = Camera.load(name).fov_deg()
    assert h == pytest.approx(hfov, abs=0.15)
    assert v == pytest.approx(vfov, abs=0.15)
    assert d == pytest.approx(dfov, abs=0.15)


@pytest.mark.parametrize("res", ["4k", "1080p", "720p", "180p"])
def test_rays_to_pixels_matches_cv2_fisheye(profile: str, res: str) -> None:
    cam = Camera.load(profile, resolution=res)
    rays = _random_rays(500, 75.0) * np.random.default_rng(1).uniform(0.5, 30.0, (500, 1))
    u, v, _ = cam.rays_to_pixels(rays, in_image=False)
    ref, _ = cv2.fisheye.projectPoints(
        rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D
    )
    ref = ref.reshape(-1, 2)
    np.testing.assert_allclose(u, ref[:, 0], atol=1e-6)
    np.testing.assert_allclose(v, ref[:, 1], atol=1e-6)


def test_pixels_to_rays_matches_cv2_undistort(profile: str) -> None:
    cam = Camera.load(profile, resolution="720p")
    rng = np.random.default_rng(2)
    u = rng.uniform(0, cam.width - 1, 400)
    v = rng.uniform(0, cam.height - 1, 400)
    rays = cam.pixels_to_rays(u, v)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    und = cv2.fisheye.undistortPoints(
        np.stack([u, v], -1).reshape(-1, 1, 2), cam.K, cam.D, criteria=crit
    ).reshape(-1, 2)
    np.testing.assert_allclose(rays[:, 0] / rays[:, 2], und[:, 0], atol=2e-6)
    np.testing.assert_allclose(rays[:, 1] / rays[:, 2], und[:, 1], atol=2e-6)


def test_round_trip_every_edge_pixel(profile: str) -> None:
    cam = Camera.load(profile, resolution="1080p")
    uu, vv = np.meshgrid(
        np.linspace(-0.5, cam.width - 0.5, 97), np.linspace(-0.5, cam.height - 0.5, 55)
    )
    rays = cam.pixels_to_rays(uu.ravel(), vv.ravel())
    assert np.isfinite(rays).all() and (rays[:, 2] > 0).all()
    u2, v2, valid = cam.rays_to_pixels(rays, in_image=False)
    assert valid.all()
    np.testing.assert_allclose(u2, uu.ravel(), atol=1e-7)
    np.testing.assert_allclose(v2, vv.ravel(), atol=1e-7)


def test_pinhole_brown_matches_cv2_project_points(tmp_path) -> None:
    f = tmp_path / "cam.toml"
    f.write_text(
        'model = "pinhole"\ncalib_width = 1280\ncalib_height = 720\nfx = 900.0\nfy = 905.0\n'
        "cx = 641.0\ncy = 355.0\ndist = [-0.12, 0.03, 0.001, -0.0005, 0.002]\n"
    )
    cam = Camera.load(f)
    assert cam.name == "cam" and cam.model == "pinhole"
    rays = _random_rays(300, 35.0, seed=3) * 7.0
    u, v, _ = cam.rays_to_pixels(rays, in_image=False)
    ref, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
    np.testing.assert_allclose(np.stack([u, v], -1), ref.reshape(-1, 2), atol=1e-6)
    back = cam.pixels_to_rays(u, v)
    np.testing.assert_allclose(back, rays / np.linalg.norm(rays, axis=1, keepdims=True), atol=1e-9)


def test_hand_computed_pixel_for_ideal_pinhole(tmp_path) -> None:
    f = tmp_path / "ideal.json"
    f.write_text(
        json.dumps(
            {
                "model": "pinhole",
                "width": 1280,
                "height": 720,
                "fx": 1000,
                "fy": 1000,
                "cx": 640,
                "cy": 360,
                "dist": [],
            }
        )
    )
    cam = Camera.load(f)
    u, v, valid = cam.rays_to_pixels(np.array([[-3.0, -2.0, 10.0], [0.0, 0.0, -1.0]]))
    assert (u[0], v[0]) == pytest.approx((340.0, 160.0))
    assert valid.tolist() == [True, False]


def test_gyroflow_json_profile(tmp_path) -> None:
    prof = {
        "camera_brand": "GoPro",
        "camera_model": "HERO8 Black",
        "lens_model": "Linear",
        "camera_setting": "NO-EIS 16:9",
        "calib_dimension": {"w": 3840, "h": 2160},
        "use_opencv_fisheye": True,
        "fisheye_params": {
            "RMS_error": 0.4,
            "camera_matrix": [[1834.4, 0.0, 1923.6], [0.0, 1838.7, 1081.3], [0.0, 0.0, 1.0]],
            "distortion_coeffs": [0.3264, 0.1578, 0.0024, 0.0764],
        },
        "frame_readout_time": 15.2,
    }
    f = tmp_path / "GoPro_HERO8 Black_Linear.json"
    f.write_text(json.dumps(prof))
    cam = Camera.load(f, width=1920, height=1080)
    ref = Camera.load("hero8-linear", resolution="1080p")
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.dist) == (ref.fx, ref.fy, ref.cx, ref.cy, ref.dist)
    assert cam.readout_s == pytest.approx(0.0152)
    assert "HERO8" in cam.description


def test_round_trip_through_own_file(tmp_path) -> None:
    import tomli_w

    cam = Camera.load("hero8-wide", resolution="720p", mount_rpy_deg=(1.0, -2.0, 0.5))
    f = tmp_path / "mine.toml"
    f.write_text(tomli_w.dumps(cam.to_dict()))
    again = Camera.load(f)
    assert again == cam


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (
            'model = "fisheye"\ncalib_width = 100\ncalib_height = 50\nfy = 10.0\ndist = [0,0,0,0]\n',
            "'fx'",
        ),
        ('calib_width = 100\ncalib_height = 50\nfx = "big"\nfy = 10.0\n', "'fx'"),
        ("calib_width = 100\ncalib_height = 50\nfx = 10.0\nfy = 10.0\ndist = [0.1]\n", "'dist'"),
        (
            "calib_width = 100\ncalib_height = 50\nfx = 10.0\nfy = 10.0\nmount_rpy_deg = [1, 2]\n",
            "'mount_rpy_deg'",
        ),
        (
            'calib_width = 100\ncalib_height = 50\nfx = 10.0\nfy = 10.0\nmodel = "orthographic"\n',
            "'model'",
        ),
        ("calib_width = 100\ncalib_height = 50\nfx = 10.0\nfy = 10.0\nfocal = 3\n", "'focal'"),
        ("fx = 10.0\nfy = 10.0\n", "'calib_width'"),
        ("calib_width = 100.5\ncalib_height = 50\nfx = 10.0\nfy = 10.0\n", "'calib_width'"),
        ("calib_width = [\n", "TOML"),
    ],
)
def test_malformed_camera_file_names_the_key(tmp_path, text: str, key: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(FormatError, match=key):
        Camera.load(f)


def test_bad_specs() -> None:
    with pytest.raises(InputError, match="built-in"):
        Camera.load("hero9-superview")
    with pytest.raises(InputError, match="aspect"):
        Camera.load("hero8-linear", width=1440, height=1080)
    with pytest.raises(InputError):
        parse_resolution("huge")
    assert parse_resolution("1280x720") == (1280, 720) == parse_resolution("720P")
    assert issubclass(FormatError, TarspotError)


def test_camera_is_frozen_and_hashable() -> None:
    cam = Camera.load("hero8-linear", resolution="720p")
    with pytest.raises(AttributeError):
        cam.fx = 1.0  # type: ignore[misc]
    assert hash(cam) == hash(Camera.load("hero8-linear", resolution="720p"))
