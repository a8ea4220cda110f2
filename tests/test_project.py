"""Ray-ground projection, checked by hand-computed geometry and OpenCV's fisheye projection."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tarspot.geo.camera import Camera
from tarspot.geo.project import (
    R_BC_NADIR,
    R_bc,
    R_nb,
    euler_from_R,
    footprint,
    ground_to_pixels,
    gsd_m,
    pixels_to_ground,
    polygon_area_m2,
)

ZERO = {"roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": 0.0}


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_R_nb_is_zyx_and_invertible() -> None:
    rng = np.random.default_rng(0)
    for r, p, y in rng.uniform(-1.2, 1.2, (20, 3)):
        np.testing.assert_allclose(R_nb(r, p, y), _rz(y) @ _ry(p) @ _rx(r), atol=1e-12)
        np.testing.assert_allclose(euler_from_R(R_nb(r, p, y)), (r, p, y), atol=1e-12)
    batch = R_nb(np.zeros(5), np.zeros(5), np.linspace(0, 1, 5))
    assert batch.shape == (5, 3, 3)
    # image top (-y camera) is the nose (+x body); image right is the right wing
    np.testing.assert_allclose(R_BC_NADIR @ [0, -1, 0], [1, 0, 0])
    np.testing.assert_allclose(R_BC_NADIR @ [1, 0, 0], [0, 1, 0])


@pytest.mark.parametrize("name", ["hero8-linear", "hero8-wide"])
def test_surveyed_point_lands_on_opencv_pixel(name: str) -> None:
    """Camera 12 m above a marker; vehicle heading east, rolled and pitched a little."""
    cam = Camera.load(name, resolution="1080p")
    roll, pitch, yaw, h = math.radians(4.0), math.radians(-6.0), math.radians(90.0), 12.0
    marker_ne = np.array([3.0, 2.0])  # 3 m north, 2 m east of the point below the camera
    u, v, valid = ground_to_pixels(
        cam, marker_ne[0], marker_ne[1], roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, height_m=h
    )
    # independent: world point -> camera frame by explicit rotations, then cv2.fisheye
    r_cn = (_rz(yaw) @ _ry(pitch) @ _rx(roll) @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])).T
    p_cam = r_cn @ np.array([marker_ne[0], marker_ne[1], h])
    ref, _ = cv2.fisheye.projectPoints(
        p_cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D
    )
    assert valid[0]
    assert (u[0], v[0]) == pytest.approx(tuple(ref.ravel()), abs=1e-6)
    # heading east: north is to the left of the image centre, east (ahead) above it
    assert u[0] < cam.cx and v[0] < cam.cy
    n, e, ok = pixels_to_ground(cam, u, v, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, height_m=h)
    assert ok[0] and (n[0], e[0]) == pytest.approx((3.0, 2.0), abs=1e-6)


def test_ideal_pinhole_by_hand(tmp_path) -> None:
    f = tmp_path / "ideal.toml"
    f.write_text(
        'model = "pinhole"\nwidth = 1280\nheight = 720\nfx = 1000.0\nfy = 1000.0\ncx = 640.0\ncy = 360.0\ndist = []\n'
    )
    cam = Camera.load(f)
    # heading east: camera x (right) = south, camera y (down) = west
    u, v, ok = ground_to_pixels(
        cam, 3.0, 2.0, roll_rad=0, pitch_rad=0, yaw_rad=math.pi / 2, height_m=10
    )
    assert ok[0] and (u[0], v[0]) == pytest.approx((340.0, 160.0), abs=1e-9)
    # the principal ray of a vehicle rolled 10 deg right hits the ground 10 tan(10 deg) to the left
    n, e, ok = pixels_to_ground(
        cam, [640.0], [360.0], roll_rad=math.radians(10), pitch_rad=0, yaw_rad=0, height_m=10
    )
    assert (n[0], e[0]) == pytest.approx((0.0, -10 * math.tan(math.radians(10))), abs=1e-9)
    # pitched nose up 5 deg: the view moves forward (north)
    n, e, ok = pixels_to_ground(
        cam, [640.0], [360.0], roll_rad=0, pitch_rad=math.radians(5), yaw_rad=0, height_m=10
    )
    assert n[0] == pytest.approx(10 * math.tan(math.radians(5)))
    # a ray above the horizon misses the ground
    n, e, ok = pixels_to_ground(
        cam, [640.0], [0.0], roll_rad=0, pitch_rad=math.radians(80), yaw_rad=0, height_m=10
    )
    assert not ok[0] and math.isnan(n[0])


def test_mount_tilt_and_boresight() -> None:
    cam = Camera.load("hero8-linear", resolution="720p", mount_rpy_deg=(0.0, 30.0, 0.0))
    np.testing.assert_allclose(R_bc(cam) @ [0, 0, 1], [0.5, 0, math.sqrt(3) / 2], atol=1e-12)
    ray = cam.pixels_to_rays([cam.cx], [cam.cy])
    n, e, ok = pixels_to_ground(cam, [cam.cx], [cam.cy], **ZERO, height_m=10.0)
    assert n[0] == pytest.approx(10 * math.tan(math.radians(30)), abs=1e-9) and abs(e[0]) < 1e-9
    assert ray.shape == (1, 3)
    yawed = Camera.load("hero8-linear", resolution="720p", mount_rpy_deg=(0.0, 0.0, 90.0))
    # image top now points to the right wing (east when heading north)
    n, e, _ = pixels_to_ground(yawed, [yawed.cx], [0.0], **ZERO, height_m=10.0)
    assert e[0] > 4.0 and abs(n[0]) < 0.05


@pytest.mark.parametrize("name", ["hero8-linear", "hero8-wide"])
def test_inverse_ray_round_trip_random_attitudes(name: str) -> None:
    cam = Camera.load(name, resolution="720p", mount_rpy_deg=(0.5, -1.0, 2.0))
    rng = np.random.default_rng(4)
    for _ in range(20):
        att = dict(
            zip(
                ("roll_rad", "pitch_rad", "yaw_rad"),
                rng.uniform([-0.3, -0.3, -3.1], [0.3, 0.3, 3.1]),
            )
        )
        h = float(rng.uniform(2.0, 40.0))
        u = rng.uniform(0, cam.width - 1, 200)
        v = rng.uniform(0, cam.height - 1, 200)
        n, e, ok = pixels_to_ground(cam, u, v, **att, height_m=h)
        u2, v2, ok2 = ground_to_pixels(cam, n[ok], e[ok], **att, height_m=h)
        assert ok2.all()
        np.testing.assert_allclose(u2, u[ok], atol=1e-6)
        np.testing.assert_allclose(v2, v[ok], atol=1e-6)


@pytest.mark.parametrize(
    ("name", "h", "centre_mm", "edge_mm", "w_m", "h_m"),
    [
        ("hero8-linear", 2.0, 1.09, 1.08, 4.2, 2.4),
        ("hero8-linear", 10.0, 5.45, 5.42, 20.9, 11.8),
        ("hero8-linear", 30.0, 16.35, 16.27, 62.8, 35.3),
        ("hero8-wide", 2.0, 1.14, 3.65, 7.9, 4.5),
        ("hero8-wide", 10.0, 5.69, 18.2, 39.7, 22.5),
        ("hero8-wide", 30.0, 17.1, 54.7, 119.0, 67.0),
    ],
)
def test_gsd_and_footprint_match_notes_table(
    name: str, h: float, centre_mm: float, edge_mm: float, w_m: float, h_m: float
) -> None:
    cam = Camera.load(name, resolution="4k")
    assert gsd_m(cam, h) * 1000 == pytest.approx(centre_mm, rel=0.01)
    assert gsd_m(cam, h, u=0.5, v=cam.cy) * 1000 == pytest.approx(edge_mm, rel=0.01)
    fp = footprint(cam, **ZERO, height_m=h)
    assert fp.shape == (80, 2)
    width_east = fp[:, 1].max() - fp[:, 1].min()
    height_north = fp[:, 0].max() - fp[:, 0].min()
    # the table prints one decimal: allow its rounding
    assert width_east == pytest.approx(w_m, rel=0.01, abs=0.051)
    assert height_north == pytest.approx(h_m, rel=0.01, abs=0.051)
    # GSD scales as 1/width in pixels
    assert gsd_m(Camera.load(name, resolution="720p"), h) == pytest.approx(
        3 * gsd_m(cam, h), rel=1e-6
    )


def test_footprint_pinhole_area_and_capping() -> None:
    cam = Camera.load("hero8-linear", resolution="720p")
    fp = footprint(cam, **ZERO, height_m=10.0)
    assert polygon_area_m2(fp) == pytest.approx(246, rel=0.01)
    tilted = footprint(
        cam, roll_rad=0.0, pitch_rad=math.radians(70), yaw_rad=0.0, height_m=10.0, n_per_edge=10
    )
    assert np.isfinite(tilted).all()
    assert np.hypot(tilted[:, 0], tilted[:, 1]).max() <= 30.0 + 1e-9
    areas = gsd_m(cam, 10.0, u=np.array([10.0, cam.cx]), v=np.array([10.0, cam.cy]), axis="area")
    assert areas.shape == (2,) and areas[0] > 0


_LINEAR_720 = Camera.load("hero8-linear", resolution="720p")
_WIDE_720 = Camera.load("hero8-wide", resolution="720p")


@settings(max_examples=60, deadline=None)
@given(
    wide=st.booleans(),
    u=st.floats(0.0, 1279.0),
    v=st.floats(0.0, 719.0),
    roll=st.floats(-0.35, 0.35),
    pitch=st.floats(-0.35, 0.35),
    yaw=st.floats(-3.14, 3.14),
    h=st.floats(1.0, 60.0),
)
def test_property_pixel_ground_pixel(wide, u, v, roll, pitch, yaw, h) -> None:
    cam = _WIDE_720 if wide else _LINEAR_720
    att = {"roll_rad": roll, "pitch_rad": pitch, "yaw_rad": yaw}
    n, e, ok = pixels_to_ground(cam, [u], [v], **att, height_m=h)
    if not ok[0]:
        return  # above the horizon at this attitude (Wide edges)
    u2, v2, ok2 = ground_to_pixels(cam, n, e, **att, height_m=h)
    assert ok2[0]
    assert abs(u2[0] - u) < 1e-6 and abs(v2[0] - v) < 1e-6
