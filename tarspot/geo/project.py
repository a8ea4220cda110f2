"""Direct georeferencing of one frame: camera -> body -> NED rotations, ray-plane, GSD, footprint.

Frames (georef notes §2.1): camera (OpenCV) x right, y down, z optical axis; body FRD x nose,
y right wing, z down; local NED. The standard mount is a nadir camera with the image top toward
the nose (:data:`R_BC_NADIR`); a camera's ``mount_rpy_deg`` rotates it further in the body frame:
``R_bc = R_nb(mount) @ R_BC_NADIR``. Body -> NED is aerospace ZYX,
``R_nb = Rz(yaw) Ry(pitch) Rx(roll)``.

All ground offsets are metres north/east of the point straight below the camera (the nadir point
in NED, not along the optical axis), on a horizontal plane ``height_m`` below the camera.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tarspot.geo.camera import Camera

FloatArray = NDArray[np.float64]

#: Camera -> body for a nadir camera with the image top toward the nose: camera x (image right)
#: -> body y (right wing), camera y (image down) -> body -x (tail), optical axis -> body z (down).
R_BC_NADIR: FloatArray = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
R_BC_NADIR.setflags(write=False)


def R_nb(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:  # noqa: N802
    """Body (FRD) -> NED rotation matrix, ZYX Euler angles in radians.

    Scalars give shape (3, 3); arrays of shape S give shape S + (3, 3).
    """
    r = np.asarray(roll, dtype=np.float64)
    p = np.asarray(pitch, dtype=np.float64)
    y = np.asarray(yaw, dtype=np.float64)
    r, p, y = np.broadcast_arrays(r, p, y)
    cr, sr = np.cos(r), np.sin(r)
    cp, sp = np.cos(p), np.sin(p)
    cy, sy = np.cos(y), np.sin(y)
    m = np.empty(r.shape + (3, 3))
    m[..., 0, 0] = cy * cp
    m[..., 0, 1] = cy * sp * sr - sy * cr
    m[..., 0, 2] = cy * sp * cr + sy * sr
    m[..., 1, 0] = sy * cp
    m[..., 1, 1] = sy * sp * sr + cy * cr
    m[..., 1, 2] = sy * sp * cr - cy * sr
    m[..., 2, 0] = -sp
    m[..., 2, 1] = cp * sr
    m[..., 2, 2] = cp * cr
    return m


def euler_from_R(m: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Inverse of :func:`R_nb`: (roll, pitch, yaw) radians from (..., 3, 3) matrices."""
    a = np.asarray(m, dtype=np.float64)
    pitch = np.arcsin(np.clip(-a[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(a[..., 2, 1], a[..., 2, 2])
    yaw = np.arctan2(a[..., 1, 0], a[..., 0, 0])
    return roll, pitch, yaw


def R_bc(cam: Camera) -> FloatArray:  # noqa: N802
    """Camera -> body rotation of ``cam`` including its ``mount_rpy_deg`` (3, 3)."""
    r, p, y = (math.radians(a) for a in cam.mount_rpy_deg)
    return R_nb(r, p, y) @ R_BC_NADIR


def R_nc(cam: Camera, roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> FloatArray:  # noqa: N802
    """Camera -> NED rotation(s) for vehicle attitude(s): ``R_nb @ R_bc``, shape S + (3, 3)."""
    return R_nb(roll_rad, pitch_rad, yaw_rad) @ R_bc(cam)


def intersect_plane(
    rays_ned: ArrayLike, height_m: ArrayLike, *, max_range_m: float | None = None
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Intersect NED directions from the camera with a plane ``height_m`` below it.

    Returns (north_m, east_m, valid); ``valid`` needs the ray pointing down and, when given, the
    horizontal range within ``max_range_m``. Invalid entries are NaN.
    """
    d = np.asarray(rays_ned, dtype=np.float64)
    h = np.asarray(height_m, dtype=np.float64)
    dz = d[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        valid = np.isfinite(dz) & (dz > 1e-9) & (h > 0)
        t = np.where(valid, h / np.where(valid, dz, 1.0), np.nan)
        n = t * d[..., 0]
        e = t * d[..., 1]
        if max_range_m is not None:
            valid &= np.hypot(n, e) <= max_range_m
    n = np.where(valid, n, np.nan)
    e = np.where(valid, e, np.nan)
    return n, e, valid


def pixels_to_ground(
    cam: Camera,
    u: ArrayLike,
    v: ArrayLike,
    *,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    height_m: float,
    max_range_m: float | None = None,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Ground offsets (north_m, east_m) of pixels on a plane ``height_m`` below the camera.

    Parameters
    ----------
    cam : Camera
    u, v : array_like (N,)
        Pixel coordinates.
    roll_rad, pitch_rad, yaw_rad : float
        Vehicle attitude (body FRD -> NED, ZYX).
    height_m : float
        Camera height above the plane (AGL minus canopy height for upper leaves), metres.
    max_range_m : float, optional
        Reject intersections farther than this horizontally.

    Returns
    -------
    north_m, east_m : ndarray (N,)
        Metres from the point below the camera (NaN where invalid).
    valid : ndarray (N,) bool
        The ray hits the plane (below the horizon, within range).
    """
    rays = cam.pixels_to_rays(u, v)
    d = rays @ R_nc(cam, roll_rad, pitch_rad, yaw_rad).T
    return intersect_plane(d, height_m, max_range_m=max_range_m)


def ground_to_pixels(
    cam: Camera,
    north_m: ArrayLike,
    east_m: ArrayLike,
    *,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    height_m: float,
    in_image: bool = True,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Pixels where ground points (offsets from the point below the camera) appear.

    ``valid`` is false behind the camera, beyond the lens model's angle, or (with ``in_image``)
    outside the frame.
    """
    n = np.asarray(north_m, dtype=np.float64).ravel()
    e = np.asarray(east_m, dtype=np.float64).ravel()
    d = np.stack([n, e, np.full_like(n, float(height_m))], axis=-1)
    rays_cam = d @ R_nc(cam, roll_rad, pitch_rad, yaw_rad)  # R^T applied to row vectors
    return cam.rays_to_pixels(rays_cam, in_image=in_image)


def gsd_m(
    cam: Camera,
    height_m: float,
    u: ArrayLike | None = None,
    v: ArrayLike | None = None,
    *,
    axis: str = "u",
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
    yaw_rad: float = 0.0,
    **_: Any,
) -> Any:
    """Ground sample distance (metres per pixel) at pixel(s), computed numerically.

    The ground distance between the two points half a pixel either side of ``(u, v)``:
    along the image row for ``axis="u"`` (default; the horizontal GSD of the notes' tables),
    along the column for ``"v"``, or ``"area"`` = sqrt of the pixel's ground area. Default pixel:
    the principal point. Returns a float for scalar input, else an array (NaN where a ray misses
    the ground).
    """
    scalar = (u is None or np.ndim(u) == 0) and (v is None or np.ndim(v) == 0)
    uu = np.atleast_1d(np.asarray(cam.cx if u is None else u, dtype=np.float64)).ravel()
    vv = np.atleast_1d(np.asarray(cam.cy if v is None else v, dtype=np.float64)).ravel()
    uu, vv = np.broadcast_arrays(uu, vv)
    att = {"roll_rad": roll_rad, "pitch_rad": pitch_rad, "yaw_rad": yaw_rad, "height_m": height_m}

    def seg(du: float, dv: float) -> FloatArray:
        n0, e0, _ = pixels_to_ground(cam, uu - du, vv - dv, **att)
        n1, e1, _ = pixels_to_ground(cam, uu + du, vv + dv, **att)
        return np.hypot(n1 - n0, e1 - e0)

    if axis == "u":
        out = seg(0.5, 0.0)
    elif axis == "v":
        out = seg(0.0, 0.5)
    elif axis == "area":
        out = np.sqrt(seg(0.5, 0.0) * seg(0.0, 0.5))
    else:
        raise ValueError(f"axis must be 'u', 'v' or 'area', got {axis!r}")
    return float(out[0]) if scalar else out


def image_outline(cam: Camera, n_per_edge: int = 20) -> tuple[FloatArray, FloatArray]:
    """Pixel coordinates of the image border (outer pixel edges), clockwise from top-left."""
    k = max(int(n_per_edge), 2)
    w, h = cam.width - 0.5, cam.height - 0.5
    t = np.linspace(0.0, 1.0, k, endpoint=False)
    top_u, top_v = -0.5 + t * (w + 0.5), np.full(k, -0.5)
    right_u, right_v = np.full(k, w), -0.5 + t * (h + 0.5)
    bot_u, bot_v = w - t * (w + 0.5), np.full(k, h)
    left_u, left_v = np.full(k, -0.5), h - t * (h + 0.5)
    return (
        np.concatenate([top_u, right_u, bot_u, left_u]),
        np.concatenate([top_v, right_v, bot_v, left_v]),
    )


def footprint(
    cam: Camera,
    *,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    height_m: float,
    n_per_edge: int = 20,
    max_range_m: float | None = None,
) -> FloatArray:
    """The image outline on the ground, shape (4*n_per_edge, 2) of (north_m, east_m) offsets.

    Points run clockwise in the image (top-left, top-right, ...). Rays that miss the ground or
    land beyond ``max_range_m`` (default 3 x ``height_m``) are capped at that range along their
    horizontal direction, so the polygon stays finite with a tilted or wide-angle camera.
    """
    cap = 3.0 * float(height_m) if max_range_m is None else float(max_range_m)
    uu, vv = image_outline(cam, n_per_edge)
    d = cam.pixels_to_rays(uu, vv) @ R_nc(cam, roll_rad, pitch_rad, yaw_rad).T
    n, e, valid = intersect_plane(d, height_m, max_range_m=cap)
    horiz = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        cn = np.where(horiz > 1e-12, d[:, 0] / horiz * cap, 0.0)
        ce = np.where(horiz > 1e-12, d[:, 1] / horiz * cap, 0.0)
    return np.stack([np.where(valid, n, cn), np.where(valid, e, ce)], axis=-1)


def polygon_area_m2(points: ArrayLike) -> float:
    """Area of a simple polygon given as (K, 2) points (shoelace)."""
    p = np.asarray(points, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)
