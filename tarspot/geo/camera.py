"""Camera intrinsics (HERO8 lens profiles, custom files), resolution presets and pixel <-> ray maps.

A :class:`Camera` is a frozen description of one lens mode at one output resolution: the
intrinsic matrix ``K`` (``fx, fy, cx, cy`` in pixels of *this* resolution), a distortion model,
the fixed mount rotation relative to the standard nadir mount and the rolling-shutter readout time.

Models
------
``"fisheye"``
    OpenCV fisheye / Kannala-Brandt (Gyroflow's HERO8 profiles): for a ray at angle ``theta`` off
    the optical axis, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
    distorted normalised point ``theta_d / r * (x/z, y/z)`` with ``r = |(x/z, y/z)|``;
    ``dist = (k1, k2, k3, k4)``.
``"pinhole"``
    OpenCV standard (Brown-Conrady) model; ``dist = (k1, k2, p1, p2[, k3])`` as returned by
    ``cv2.calibrateCamera`` (all zero = ideal pinhole).

Frames: pixel ``(u, v)`` with origin at the centre of the top-left pixel (OpenCV convention);
camera frame x right, y down, z along the optical axis. The mount rotation is applied by
:mod:`tarspot.geo.project` (camera -> body).

The projection maths is written here (not delegated to OpenCV) so that the tests can check it
against ``cv2.fisheye.projectPoints`` / ``cv2.projectPoints`` as an independent oracle.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tarspot.errors import FormatError, InputError

FloatArray = NDArray[np.float64]
Model = Literal["fisheye", "pinhole"]

#: Resolution presets (width, height). GoPro 16:9 modes plus small sizes for tests.
RESOLUTIONS: dict[str, tuple[int, int]] = {
    "4k": (3840, 2160),
    "2.7k": (2704, 1520),
    "1440p": (2560, 1440),
    "1080p": (1920, 1080),
    "720p": (1280, 720),
    "540p": (960, 540),
    "480p": (848, 480),
    "360p": (640, 360),
    "270p": (480, 270),
    "180p": (320, 180),
}

#: Built-in lens profiles (files under ``tarspot/geo/lenses/``) and accepted aliases.
BUILTIN_PROFILES: tuple[str, ...] = (
    "hero8-linear",
    "hero8-wide",
    "hero8-linear-4x3",
    "hero8-wide-4x3",
)
_ALIASES = {"linear": "hero8-linear", "wide": "hero8-wide"}

_KNOWN_KEYS = {
    "name",
    "description",
    "model",
    "calib_width",
    "calib_height",
    "width",
    "height",
    "fx",
    "fy",
    "cx",
    "cy",
    "dist",
    "readout_s",
    "mount_rpy_deg",
    "source",
}


def parse_resolution(spec: str | tuple[int, int] | list[int]) -> tuple[int, int]:
    """``"720p"``, ``"4K"``, ``"1280x720"`` or ``(1280, 720)`` -> ``(width, height)``.

    Raises
    ------
    InputError
        Unknown preset, malformed ``WxH`` or non-positive size.
    """
    if isinstance(spec, (tuple, list)):
        if len(spec) != 2:
            raise InputError(f"resolution must be (width, height), got {spec!r}")
        w, h = int(spec[0]), int(spec[1])
    else:
        key = str(spec).strip().lower()
        if key in RESOLUTIONS:
            return RESOLUTIONS[key]
        parts = key.replace("*", "x").split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
            raise InputError(
                f"unknown resolution {spec!r}: use WIDTHxHEIGHT or one of {', '.join(RESOLUTIONS)}"
            )
        w, h = int(parts[0]), int(parts[1])
    if w <= 0 or h <= 0:
        raise InputError(f"resolution must be positive, got {w}x{h}")
    return w, h


@dataclass(frozen=True)
class Camera:
    """One lens mode at one output resolution.

    Attributes
    ----------
    name : str
        Profile name (``"hero8-linear"``) or file stem.
    width, height : int
        Image size in pixels the intrinsics refer to.
    fx, fy, cx, cy : float
        Focal lengths and principal point, pixels at ``width x height``.
    model : {"fisheye", "pinhole"}
        Distortion model (module docstring).
    dist : tuple of float
        Distortion coefficients in OpenCV order for the model.
    mount_rpy_deg : (float, float, float)
        Fixed rotation of the camera relative to the standard nadir mount (image top toward the
        nose), degrees, applied like a vehicle attitude in the body frame (ZYX): pitch > 0 tilts
        the view forward, roll > 0 tilts it to the left (the view turns as the belly would),
        yaw > 0 turns the image clockwise seen from above. Use it for a tilted mount or boresight
        misalignment.
    readout_s : float
        Rolling-shutter readout time, top row to bottom row, seconds (0 = global shutter).
    calib_width, calib_height : int
        Size of the calibration the profile came from.
    description, source : str
        Human description and provenance.
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: Model = "fisheye"
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    readout_s: float = 0.0
    calib_width: int = 0
    calib_height: int = 0
    description: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        if self.model not in ("fisheye", "pinhole"):
            raise InputError(f"camera model must be 'fisheye' or 'pinhole', got {self.model!r}")
        if self.model == "fisheye" and len(self.dist) != 4:
            raise InputError(f"fisheye dist needs 4 coefficients (k1..k4), got {len(self.dist)}")
        if self.model == "pinhole" and len(self.dist) not in (0, 4, 5):
            raise InputError(
                f"pinhole dist needs 4 or 5 coefficients (k1, k2, p1, p2[, k3]), got {len(self.dist)}"
            )
        for key in ("fx", "fy"):
            val = getattr(self, key)
            if not (math.isfinite(val) and val > 0):
                raise InputError(f"camera {key} must be a positive number, got {val!r}")
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera size must be positive, got {self.width}x{self.height}")
        if not self.readout_s >= 0:
            raise InputError(f"camera readout_s must be >= 0, got {self.readout_s!r}")
        if len(self.mount_rpy_deg) != 3:
            raise InputError("camera mount_rpy_deg needs 3 angles (roll, pitch, yaw)")
        object.__setattr__(self, "dist", tuple(float(k) for k in self.dist))
        object.__setattr__(self, "mount_rpy_deg", tuple(float(a) for a in self.mount_rpy_deg))
        if self.calib_width <= 0:
            object.__setattr__(self, "calib_width", self.width)
        if self.calib_height <= 0:
            object.__setattr__(self, "calib_height", self.height)

    # ------------------------------------------------------------------ construction

    @classmethod
    def load(
        cls,
        spec: str | os.PathLike[str] | Camera,
        *,
        width: int | None = None,
        height: int | None = None,
        resolution: str | tuple[int, int] | None = None,
        mount_rpy_deg: tuple[float, float, float] | None = None,
        readout_s: float | None = None,
    ) -> Camera:
        """Load a built-in profile or a TOML/JSON intrinsics file, scaled to a resolution.

        Parameters
        ----------
        spec
            ``"hero8-linear"``, ``"hero8-wide"`` (also ``"hero8-linear-4x3"``,
            ``"hero8-wide-4x3"``, aliases ``"linear"``/``"wide"``), a path to a TOML/JSON file
            (our keys, see ``tarspot/geo/lenses/hero8-linear.toml``, or a Gyroflow lens profile
            JSON with ``fisheye_params.camera_matrix``/``distortion_coeffs`` and
            ``calib_dimension``), or a :class:`Camera` to rescale.
        width, height, resolution
            Output size; K is scaled from the calibration size. Give ``width`` alone to keep the
            calibration aspect ratio. Default: the calibration size.
        mount_rpy_deg, readout_s
            Override the file's mount rotation / readout time.

        Raises
        ------
        InputError / FormatError
            Unknown profile, unreadable file, or a missing/malformed key (named in the message).
        """
        if isinstance(spec, Camera):
            cam = spec
        else:
            text = str(spec)
            key = _ALIASES.get(text.strip().lower(), text.strip().lower())
            if key in BUILTIN_PROFILES and not Path(text).exists():
                ref = resources.files("tarspot.geo").joinpath("lenses", f"{key}.toml")
                cam = _camera_from_mapping(
                    tomllib.loads(ref.read_text(encoding="utf-8")), f"built-in profile {key}"
                )
            else:
                cam = _camera_from_file(Path(text))
        if resolution is not None:
            width, height = parse_resolution(resolution)
        if width is not None or height is not None:
            cam = cam.scaled(width, height)
        changes: dict[str, Any] = {}
        if mount_rpy_deg is not None:
            changes["mount_rpy_deg"] = tuple(mount_rpy_deg)
        if readout_s is not None:
            changes["readout_s"] = float(readout_s)
        return dataclasses.replace(cam, **changes) if changes else cam

    def scaled(self, width: int | None = None, height: int | None = None) -> Camera:
        """This camera at another output size (K scaled per axis, as Gyroflow does).

        The aspect ratio must match the calibration's within 1 % (a 16:9 profile does not apply
        to a 4:3 image, which is a different sensor crop).
        """
        if width is None and height is None:
            return self
        if width is None:
            assert height is not None
            width = int(round(self.width * height / self.height))
        if height is None:
            height = int(round(self.height * width / self.width))
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise InputError(f"resolution must be positive, got {width}x{height}")
        sx = width / self.width
        sy = height / self.height
        if abs(sx / sy - 1.0) > 0.01:
            raise InputError(
                f"camera {self.name!r} is calibrated at {self.calib_width}x{self.calib_height}; "
                f"{width}x{height} has a different aspect ratio (use a profile for that mode)"
            )
        return dataclasses.replace(
            self,
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=self.cx * sx,
            cy=self.cy * sy,
        )

    # ------------------------------------------------------------------ accessors

    @property
    def K(self) -> FloatArray:  # noqa: N802 - the conventional name
        """3x3 intrinsic matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> FloatArray:  # noqa: N802
        """Distortion coefficients as a float64 array (OpenCV order for the model)."""
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return self.width, self.height

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (TOML/JSON-serialisable; loadable again by :meth:`load`)."""
        d = dataclasses.asdict(self)
        d["dist"] = list(self.dist)
        d["mount_rpy_deg"] = list(self.mount_rpy_deg)
        return d

    # ------------------------------------------------------------------ distortion

    def _theta_max(self) -> float:
        """Largest off-axis angle where the fisheye polynomial is still increasing (rad)."""
        return _fisheye_theta_max(self.dist) if self.model == "fisheye" else math.pi / 2 - 1e-6

    def fov_deg(self) -> tuple[float, float, float]:
        """Horizontal, vertical and diagonal field of view, degrees (edges of the pixel area)."""
        w, h = self.width, self.height

        def angle(u: float, v: float) -> float:
            ray = self.pixels_to_rays(np.array([u]), np.array([v]))[0]
            return math.atan2(math.hypot(ray[0], ray[1]), ray[2])

        hfov = angle(-0.5, self.cy) + angle(w - 0.5, self.cy)
        vfov = angle(self.cx, -0.5) + angle(self.cx, h - 0.5)
        dfov = angle(-0.5, -0.5) + angle(w - 0.5, h - 0.5)
        return math.degrees(hfov), math.degrees(vfov), math.degrees(dfov)

    def pixels_to_rays(self, u: ArrayLike, v: ArrayLike) -> FloatArray:
        """Unit rays in the camera frame for pixel coordinates.

        Parameters
        ----------
        u, v : array_like, shape (N,) (or any matching shape; flattened)
            Pixel column / row (OpenCV convention, origin at the top-left pixel centre).

        Returns
        -------
        ndarray, shape (N, 3), float64
            Unit vectors (x right, y down, z optical axis). Rows are NaN for pixels outside the
            range where the lens model can be inverted (never inside the image for the shipped
            profiles).
        """
        uu = np.asarray(u, dtype=np.float64).ravel()
        vv = np.asarray(v, dtype=np.float64).ravel()
        if uu.shape != vv.shape:
            raise ValueError("u and v must have the same number of elements")
        xd = (uu - self.cx) / self.fx
        yd = (vv - self.cy) / self.fy
        if self.model == "fisheye":
            theta_d = np.hypot(xd, yd)
            theta, ok = _invert_fisheye(theta_d, self.dist, self._theta_max())
            with np.errstate(invalid="ignore", divide="ignore"):
                scale = np.where(theta_d > 1e-12, np.sin(theta) / theta_d, 1.0)
            rays = np.stack([xd * scale, yd * scale, np.cos(theta)], axis=-1)
            rays[~ok] = np.nan
            return rays
        x, y = _undistort_brown(xd, yd, self.dist)
        rays = np.stack([x, y, np.ones_like(x)], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def rays_to_pixels(
        self, rays: ArrayLike, *, in_image: bool = True
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Project camera-frame directions to pixels.

        Parameters
        ----------
        rays : array_like, shape (N, 3)
            Directions in the camera frame (need not be unit length).
        in_image : bool
            If true (default) ``valid`` also requires the pixel to lie inside the image
            (``-0.5 <= u < width - 0.5``, same for v).

        Returns
        -------
        u, v : ndarray (N,), float64
            Pixel coordinates (NaN where the ray cannot be imaged).
        valid : ndarray (N,), bool
            Ray in front of the lens within the model's valid angle (and inside the image).
        """
        r = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
        x, y, z = r[:, 0], r[:, 1], r[:, 2]
        rho = np.hypot(x, y)
        if self.model == "fisheye":
            theta = np.arctan2(rho, z)
            ok = theta <= self._theta_max()
            k1, k2, k3, k4 = self.dist
            t2 = theta * theta
            theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            with np.errstate(invalid="ignore", divide="ignore"):
                s = np.where(rho > 1e-15, theta_d / rho, 1.0 / np.where(z > 0, z, 1.0))
            xd, yd = x * s, y * s
        else:
            ok = z > 1e-9
            with np.errstate(invalid="ignore", divide="ignore"):
                a = np.where(ok, x / z, np.nan)
                b = np.where(ok, y / z, np.nan)
            xd, yd = _distort_brown(a, b, self.dist)
        u = self.fx * xd + self.cx
        v = self.fy * yd + self.cy
        u = np.where(ok, u, np.nan)
        v = np.where(ok, v, np.nan)
        valid = ok & np.isfinite(u) & np.isfinite(v)
        if in_image:
            with np.errstate(invalid="ignore"):
                valid &= (
                    (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)
                )
        return u, v, valid

    def ray_grid(self, *, step: int = 1, dtype: Any = np.float32) -> NDArray[Any]:
        """Unit rays for every ``step``-th pixel centre, shape ``(H//step, W//step, 3)``.

        Used by the renderer (inverse mapping); cached by the caller.
        """
        us = np.arange(0, self.width, step, dtype=np.float64)
        vs = np.arange(0, self.height, step, dtype=np.float64)
        uu, vv = np.meshgrid(us, vs)
        rays = self.pixels_to_rays(uu.ravel(), vv.ravel())
        return rays.reshape(len(vs), len(us), 3).astype(dtype)


# ---------------------------------------------------------------------- lens maths


@functools.lru_cache(maxsize=64)
def _fisheye_theta_max(dist: tuple[float, ...]) -> float:
    """First angle in (0, pi) where d(theta_d)/d(theta) reaches zero, else just under pi."""
    k1, k2, k3, k4 = dist
    t = np.linspace(0.0, math.pi - 1e-3, 4000)
    t2 = t * t
    deriv = 1 + 3 * k1 * t2 + 5 * k2 * t2**2 + 7 * k3 * t2**3 + 9 * k4 * t2**4
    bad = np.nonzero(deriv <= 1e-6)[0]
    if len(bad) == 0:
        return float(t[-1])
    return float(t[max(bad[0] - 1, 0)])


def _invert_fisheye(
    theta_d: FloatArray, dist: tuple[float, ...], theta_max: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Solve ``theta (1 + k1 t^2 + ...) = theta_d`` for theta in [0, theta_max] (Newton)."""
    k1, k2, k3, k4 = dist
    tm2 = theta_max * theta_max
    theta_d_max = theta_max * (1 + tm2 * (k1 + tm2 * (k2 + tm2 * (k3 + tm2 * k4))))
    ok = theta_d <= theta_d_max
    target = np.minimum(theta_d, theta_d_max)
    theta = np.minimum(target, theta_max)
    for _ in range(30):
        t2 = theta * theta
        f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - target
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        step = f / np.maximum(df, 1e-9)
        theta = np.clip(theta - step, 0.0, theta_max)
        if float(np.max(np.abs(step), initial=0.0)) < 1e-14:
            break
    return theta, ok


def _brown_coeffs(dist: tuple[float, ...]) -> tuple[float, float, float, float, float]:
    d = (tuple(dist) + (0.0,) * 5)[:5]
    return d[0], d[1], d[2], d[3], d[4]


def _distort_brown(
    a: FloatArray, b: FloatArray, dist: tuple[float, ...]
) -> tuple[FloatArray, FloatArray]:
    k1, k2, p1, p2, k3 = _brown_coeffs(dist)
    r2 = a * a + b * b
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
    yd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
    return xd, yd


def _undistort_brown(
    xd: FloatArray, yd: FloatArray, dist: tuple[float, ...]
) -> tuple[FloatArray, FloatArray]:
    """Invert the Brown-Conrady model by fixed-point iteration (as cv2.undistortPoints)."""
    k1, k2, p1, p2, k3 = _brown_coeffs(dist)
    if not any((k1, k2, p1, p2, k3)):
        return xd.copy(), yd.copy()
    x, y = xd.copy(), yd.copy()
    for _ in range(50):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x_new = (xd - dx) / radial
        y_new = (yd - dy) / radial
        delta = float(np.max(np.abs(x_new - x) + np.abs(y_new - y), initial=0.0))
        x, y = x_new, y_new
        if delta < 1e-15:
            break
    return x, y


# ---------------------------------------------------------------------- file loading


def _camera_from_file(path: Path) -> Camera:
    if not path.exists():
        raise InputError(
            f"camera {str(path)!r}: no such file and not a built-in profile "
            f"({', '.join(BUILTIN_PROFILES)})"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read camera file {path}: {exc}") from exc
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise FormatError(
            f"camera file {path}: not valid {suffix[1:].upper() or 'TOML'}: {exc}"
        ) from exc
    if not isinstance(data, dict):
        raise FormatError(f"camera file {path}: expected a table/object at the top level")
    if "fisheye_params" in data or "calib_dimension" in data:
        data = _from_gyroflow(data, path)
    data.setdefault("name", path.stem)
    return _camera_from_mapping(data, f"camera file {path}")


def _from_gyroflow(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """Map a Gyroflow lens profile JSON to our keys."""
    where = f"camera file {path}"
    dim = data.get("calib_dimension")
    if not isinstance(dim, dict) or "w" not in dim or "h" not in dim:
        raise FormatError(f'{where}: key \'calib_dimension\' must be {{"w": ..., "h": ...}}')
    fp = data.get("fisheye_params")
    if not isinstance(fp, dict):
        raise FormatError(f"{where}: key 'fisheye_params' missing or not an object")
    km = fp.get("camera_matrix")
    try:
        kk = np.asarray(km, dtype=np.float64)
        if kk.shape != (3, 3):
            raise ValueError
    except (TypeError, ValueError):
        raise FormatError(
            f"{where}: key 'fisheye_params.camera_matrix' must be a 3x3 matrix"
        ) from None
    dc = fp.get("distortion_coeffs")
    if not isinstance(dc, list):
        raise FormatError(f"{where}: key 'fisheye_params.distortion_coeffs' must be a list")
    standard = bool(data.get("use_opencv_standard", False)) and not data.get(
        "use_opencv_fisheye", True
    )
    out: dict[str, Any] = {
        "name": path.stem,
        "model": "pinhole" if standard else "fisheye",
        "calib_width": dim["w"],
        "calib_height": dim["h"],
        "fx": kk[0, 0],
        "fy": kk[1, 1],
        "cx": kk[0, 2],
        "cy": kk[1, 2],
        "dist": dc if standard else (list(dc) + [0.0] * 4)[:4],
        "description": " ".join(
            str(data.get(k, ""))
            for k in ("camera_brand", "camera_model", "lens_model", "camera_setting")
        ).strip(),
        "source": f"Gyroflow lens profile {path.name}",
    }
    readout_ms = data.get("frame_readout_time")
    if isinstance(readout_ms, (int, float)) and readout_ms > 0:
        out["readout_s"] = float(readout_ms) / 1000.0
    return out


def _camera_from_mapping(data: dict[str, Any], where: str) -> Camera:
    """Validate a mapping with our keys (see the shipped TOML files) into a Camera."""
    if "camera" in data and isinstance(data["camera"], dict):
        data = data["camera"]
    unknown = sorted(set(data) - _KNOWN_KEYS)
    if unknown:
        raise FormatError(
            f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(_KNOWN_KEYS))})"
        )

    def num(key: str, *, required: bool = True, default: float = 0.0) -> float:
        if key not in data:
            if required:
                raise FormatError(f"{where}: missing key {key!r}")
            return default
        val = data[key]
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
            raise FormatError(f"{where}: key {key!r} must be a number, got {val!r}")
        return float(val)

    def integer(key: str) -> int:
        val = num(key)
        if val != int(val) or val <= 0:
            raise FormatError(f"{where}: key {key!r} must be a positive integer, got {data[key]!r}")
        return int(val)

    model = data.get("model", "fisheye")
    if model not in ("fisheye", "pinhole"):
        raise FormatError(f"{where}: key 'model' must be 'fisheye' or 'pinhole', got {model!r}")
    # fx..cy refer to width x height when given (a file written by Camera.to_dict), else to the
    # calibration size; calib_* is kept as provenance.
    if "width" in data or "height" in data:
        cw, ch = integer("width"), integer("height")
    elif "calib_width" in data or "calib_height" in data:
        cw, ch = integer("calib_width"), integer("calib_height")
    else:
        raise FormatError(f"{where}: missing key 'calib_width'")
    if "calib_width" in data or "calib_height" in data:
        calw, calh = integer("calib_width"), integer("calib_height")
    else:
        calw, calh = cw, ch
    dist_raw = data.get("dist", [0.0, 0.0, 0.0, 0.0] if model == "fisheye" else [])
    if not isinstance(dist_raw, list) or not all(
        isinstance(k, (int, float)) and not isinstance(k, bool) for k in dist_raw
    ):
        raise FormatError(f"{where}: key 'dist' must be a list of numbers, got {dist_raw!r}")
    need = (4,) if model == "fisheye" else (0, 4, 5)
    if len(dist_raw) not in need:
        raise FormatError(
            f"{where}: key 'dist' needs {' or '.join(map(str, need))} coefficients for model "
            f"{model!r}, got {len(dist_raw)}"
        )
    mount = data.get("mount_rpy_deg", [0.0, 0.0, 0.0])
    if (
        not isinstance(mount, list)
        or len(mount) != 3
        or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in mount)
    ):
        raise FormatError(f"{where}: key 'mount_rpy_deg' must be 3 numbers [roll, pitch, yaw]")
    fx, fy = num("fx"), num("fy")
    if fx <= 0 or fy <= 0:
        raise FormatError(f"{where}: keys 'fx'/'fy' must be positive")
    readout = num("readout_s", required=False)
    if readout < 0:
        raise FormatError(f"{where}: key 'readout_s' must be >= 0")
    for key in ("name", "description", "source"):
        if key in data and not isinstance(data[key], str):
            raise FormatError(f"{where}: key {key!r} must be a string")
    return Camera(
        name=str(data.get("name", "camera")),
        width=cw,
        height=ch,
        fx=fx,
        fy=fy,
        cx=num("cx", required=False, default=(cw - 1) / 2.0),
        cy=num("cy", required=False, default=(ch - 1) / 2.0),
        model=model,
        dist=tuple(float(k) for k in dist_raw),
        mount_rpy_deg=(float(mount[0]), float(mount[1]), float(mount[2])),
        readout_s=readout,
        calib_width=calw,
        calib_height=calh,
        description=str(data.get("description", "")),
        source=str(data.get("source", where)),
    )
