"""Render a simulated survey as GoPro-like video: field + true pose + camera -> frames, GPMF, truth.

For every output pixel the renderer casts the camera ray (lens model of
:class:`tarspot.geo.camera.Camera`, mount, vehicle attitude at that row's capture time) onto two
horizontal planes - the canopy plane and the ground - and looks up the field's raster tiles
(:class:`tarspot.sim.field.Field`) with ``cv2.remap`` (inverse mapping, so every pixel is
exactly where :mod:`tarspot.geo.project` says it is). Ray maps are computed on a coarse pixel
grid and interpolated bilinearly (the pixel -> ground map is smooth).

Then, per frame: canopy over soil by coverage alpha; sun and moving cloud shadows; white balance
with slow drift; linear motion blur from the image motion over the exposure (body rates and
velocity); sensor noise; H.264 with a GPMF track by :class:`tarspot.video.gopro_write.GoProWriter`.

Clocks
------
Frame ``k`` is presented at ``t_video = k / fps`` (camera clock); its exposure is centred there
(the middle row for a rolling shutter). Sim (autopilot) time:
``t_sim = clock_offset_s + t_video * (1 + clock_drift_ppm * 1e-6)``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import pickle
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numba
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from tarspot.atomic import atomic_open
from tarspot.errors import InputError, MissingDataError
from tarspot.geo.camera import Camera
from tarspot.geo.earth import Origin, ned_to_geodetic
from tarspot.geo.project import R_bc, R_nb, ground_to_pixels
from tarspot.progress import ProgressFn
from tarspot.sim.field import CLASS_DRY, Field, FieldConfig, Raster, value_noise_points

log = logging.getLogger(__name__)

TRUTH_COLUMNS = (
    "t_s",
    "north_m",
    "east_m",
    "down_m",
    "vn_m_s",
    "ve_m_s",
    "vd_m_s",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "p_rad_s",
    "q_rad_s",
    "r_rad_s",
)
GRAVITY_M_S2 = 9.80665
_BLUR_REGIONS = 3  # motion blur is applied per region of a 3 x 3 grid (rotation blurs unevenly)
SKY_RGB = (186.0, 202.0, 226.0)
_SALT_CLOUD = 71
_PREFETCH_S = 1.0  # field tiles are generated this far ahead of the camera (video seconds)
_TILE_PROCESS_MIN_S = 10.0  # clips this long generate tiles in a worker process by default
_ENCODE_QUEUE = 4
_LAZY_SOIL_FRAC = 0.4  # frames rendered but not yet encoded (bounds memory)


@dataclass(frozen=True)
class RenderSummary:
    """What :func:`render_survey` wrote and measured.

    ``frames`` is a DataFrame, one row per frame: ``index, t_video_s, t_sim_s, north_m,
    east_m, down_m, agl_m, roll_rad, pitch_rad, yaw_rad, blur_px, over_field`` (the true pose
    at the frame's centre-row capture time; ``blur_px`` = image motion during the exposure).
    """

    video_paths: tuple[Path, ...]
    truth_path: Path | None
    cells_path: Path | None
    frames_path: Path | None
    n_frames: int
    fps: float
    width: int
    height: int
    duration_s: float
    camera: str
    clock_offset_s: float
    clock_drift_ppm: float
    utc_start_s: float
    n_diseased: int
    n_diseased_seen: int
    texel_m: float
    over_field_frac: float
    blur_px_mean: float
    blur_px_max: float
    elapsed_s: float
    warnings: tuple[str, ...] = ()
    frames: pd.DataFrame = field(default_factory=pd.DataFrame, repr=False, compare=False)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-frame table)."""
        out: dict[str, Any] = {}
        for k in self.__dataclass_fields__:
            if k == "frames":
                continue
            v = getattr(self, k)
            if isinstance(v, Path):
                v = str(v)
            elif isinstance(v, tuple):
                v = [str(x) if isinstance(x, Path) else x for x in v]
            out[k] = v
        return out


# ---------------------------------------------------------------------- trajectory


class Trajectory:
    """The simulator's true state, interpolated (linear; yaw unwrapped; clamped at the ends)."""

    def __init__(self, truth: pd.DataFrame) -> None:
        missing = [c for c in TRUTH_COLUMNS if c not in truth.columns]
        if missing:
            raise MissingDataError(f"simulation truth lacks column(s) {', '.join(missing)}")
        t = truth["t_s"].to_numpy(dtype=np.float64)
        if len(t) < 2 or not np.all(np.diff(t) > 0):
            raise InputError("simulation truth needs >= 2 rows with strictly increasing t_s")
        self.t = t
        self.cols: dict[str, NDArray[np.float64]] = {
            c: truth[c].to_numpy(dtype=np.float64) for c in TRUTH_COLUMNS[1:]
        }
        self.cols["yaw_rad"] = np.unwrap(self.cols["yaw_rad"])
        # NED acceleration for the accelerometer (true specific force)
        for src, dst in (("vn_m_s", "an"), ("ve_m_s", "ae"), ("vd_m_s", "ad")):
            self.cols[dst] = np.gradient(self.cols[src], t)

    @property
    def t_start(self) -> float:
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def at(self, t_s: Any, *names: str) -> list[NDArray[np.float64]]:
        tt = np.asarray(t_s, dtype=np.float64)
        return [np.interp(tt, self.t, self.cols[n]) for n in names]


# ---------------------------------------------------------------------- frame renderer


@numba.njit(parallel=True, cache=True, nogil=True)
def _compose(
    canopy: NDArray[np.uint8],
    soil_img: NDArray[np.uint8],
    soil: NDArray[np.uint8],
    smx: NDArray[np.float32],
    smy: NDArray[np.float32],
    step: int,
    sky: NDArray[np.float32],
    shade_c: NDArray[np.float32],
    shade_step: int,
    wb: NDArray[np.float32],
) -> tuple[NDArray[np.uint8], int]:  # pragma: no cover - compiled
    """``(canopy over soil by alpha) * shade * white balance`` -> uint8 RGB, one fused pass.

    ``canopy`` is the remapped canopy layer (H, W, 4). The soil layer is either given remapped
    (``soil_img`` of the image's size) or, when ``soil_img`` is smaller, sampled here only
    where the canopy is not opaque: from the soil mosaic ``soil`` at the texel coordinates
    ``smx/smy`` of the coarse ray-map grid (node (i, j) at pixel (i*step, j*step); -1e5 = no
    ground), interpolated as ``cv2.warpAffine`` upsamples them and sampled as ``cv2.remap``
    INTER_LINEAR does (1/32 texel, exact integer weights; sky outside the mosaic) - the same
    values a full soil remap gives, for the ~15 % of pixels a closed canopy leaves.
    ``shade_c`` is the brightness on a coarse grid of spacing ``shade_step``, interpolated
    bilinearly. Returns the image and the number of pixels that needed the soil.
    """
    h, w = canopy.shape[0], canopy.shape[1]
    lazy = soil_img.shape[0] != h or soil_img.shape[1] != w
    mh, mw = soil.shape[0], soil.shape[1]
    gh, gw = smx.shape[0], smx.shape[1]
    sh, sw = shade_c.shape[0], shade_c.shape[1]
    inv = np.float32(1.0 / step)
    inv_s = np.float32(1.0 / shade_step)
    ix0 = np.empty(w, np.int64)
    fxs = np.empty(w, np.float32)
    jx0 = np.empty(w, np.int64)
    gxs = np.empty(w, np.float32)
    for x in range(w):
        gx = x * inv
        i = min(int(gx), gw - 2) if gw > 1 else 0
        ix0[x] = i
        fxs[x] = min(gx - i, np.float32(1.0)) if gw > 1 else np.float32(0.0)
        sx = x * inv_s
        j = min(int(sx), sw - 2) if sw > 1 else 0
        jx0[x] = j
        gxs[x] = min(sx - j, np.float32(1.0)) if sw > 1 else np.float32(0.0)
    i1 = 1 if gw > 1 else 0
    j1 = 1 if sw > 1 else 0
    sky0, sky1, sky2 = int(sky[0]), int(sky[1]), int(sky[2])
    wb0, wb1, wb2 = wb[0], wb[1], wb[2]
    inv255 = np.float32(1.0 / 255.0)
    half = np.float32(0.5)
    zero = np.float32(0.0)
    top = np.float32(255.0)
    out = np.empty((h, w, 3), np.uint8)
    n_soil = np.zeros(h, np.int64)
    for y in numba.prange(h):
        gy = y * inv
        iy = min(int(gy), gh - 2) if gh > 1 else 0
        fy = min(gy - iy, np.float32(1.0)) if gh > 1 else np.float32(0.0)
        iy1 = iy + 1 if gh > 1 else 0
        sy = y * inv_s
        jy = min(int(sy), sh - 2) if sh > 1 else 0
        fsy = min(sy - jy, np.float32(1.0)) if sh > 1 else np.float32(0.0)
        jy1 = jy + 1 if sh > 1 else 0
        srow = shade_c[jy] * (1 - fsy) + shade_c[jy1] * fsy
        gline = np.empty(w, np.float32)
        for x in range(w):
            gline[x] = srow[jx0[x]] * (1 - gxs[x]) + srow[jx0[x] + j1] * gxs[x]
        cnt = 0
        for x in range(w):
            ca = canopy[y, x, 3]
            c0 = np.float32(canopy[y, x, 0])
            c1 = np.float32(canopy[y, x, 1])
            c2 = np.float32(canopy[y, x, 2])
            if ca != 255:
                cnt += 1
                if not lazy:
                    s0 = int(soil_img[y, x, 0])
                    s1 = int(soil_img[y, x, 1])
                    s2 = int(soil_img[y, x, 2])
                else:
                    # the soil map at this pixel, as cv2.warpAffine interpolates the coarse grid
                    i = ix0[x]
                    fx = fxs[x]
                    w00 = (1 - fx) * (1 - fy)
                    w01 = fx * (1 - fy)
                    w10 = (1 - fx) * fy
                    w11 = fx * fy
                    mxv = (
                        smx[iy, i] * w00
                        + smx[iy, i + i1] * w01
                        + smx[iy1, i] * w10
                        + smx[iy1, i + i1] * w11
                    )
                    myv = (
                        smy[iy, i] * w00
                        + smy[iy, i + i1] * w01
                        + smy[iy1, i] * w10
                        + smy[iy1, i + i1] * w11
                    )
                    s0, s1, s2 = sky0, sky1, sky2
                    if mxv > -1e4 and myv > -1e4:
                        xi = int(round(mxv * np.float32(32.0)))
                        yi = int(round(myv * np.float32(32.0)))
                        tx, ty = xi >> 5, yi >> 5
                        ax, ay = xi & 31, yi & 31
                        if 0 <= tx < mw - 1 and 0 <= ty < mh - 1:
                            k00 = (32 - ax) * (32 - ay)
                            k01 = ax * (32 - ay)
                            k10 = (32 - ax) * ay
                            k11 = ax * ay
                            s0 = (
                                soil[ty, tx, 0] * k00
                                + soil[ty, tx + 1, 0] * k01
                                + soil[ty + 1, tx, 0] * k10
                                + soil[ty + 1, tx + 1, 0] * k11
                                + 512
                            ) >> 10
                            s1 = (
                                soil[ty, tx, 1] * k00
                                + soil[ty, tx + 1, 1] * k01
                                + soil[ty + 1, tx, 1] * k10
                                + soil[ty + 1, tx + 1, 1] * k11
                                + 512
                            ) >> 10
                            s2 = (
                                soil[ty, tx, 2] * k00
                                + soil[ty, tx + 1, 2] * k01
                                + soil[ty + 1, tx, 2] * k10
                                + soil[ty + 1, tx + 1, 2] * k11
                                + 512
                            ) >> 10
                        elif -1 <= tx < mw and -1 <= ty < mh:  # straddles the mosaic's edge
                            s0 = s1 = s2 = 512
                            for dy in range(2):
                                for dx in range(2):
                                    yy, xx = ty + dy, tx + dx
                                    k = (ay if dy else 32 - ay) * (ax if dx else 32 - ax)
                                    if 0 <= yy < mh and 0 <= xx < mw:
                                        s0 += soil[yy, xx, 0] * k
                                        s1 += soil[yy, xx, 1] * k
                                        s2 += soil[yy, xx, 2] * k
                                    else:
                                        s0 += sky0 * k
                                        s1 += sky1 * k
                                        s2 += sky2 * k
                            s0, s1, s2 = s0 >> 10, s1 >> 10, s2 >> 10
                a = np.float32(ca) * inv255
                f0 = np.float32(s0)
                f1 = np.float32(s1)
                f2 = np.float32(s2)
                c0 = f0 + (c0 - f0) * a
                c1 = f1 + (c1 - f1) * a
                c2 = f2 + (c2 - f2) * a
            g = gline[x]
            v0 = c0 * g * wb0 + half
            v1 = c1 * g * wb1 + half
            v2 = c2 * g * wb2 + half
            out[y, x, 0] = np.uint8(min(max(v0, zero), top))
            out[y, x, 1] = np.uint8(min(max(v1, zero), top))
            out[y, x, 2] = np.uint8(min(max(v2, zero), top))
        n_soil[y] = cnt
    return out, int(n_soil.sum())


def _motion_kernel(du: float, dv: float) -> NDArray[np.float32]:
    """Normalised line kernel for an image displacement (du, dv) pixels during the exposure."""
    length = math.hypot(du, dv)
    half = int(math.ceil(length / 2)) + 1
    size = 2 * half + 1
    k = np.zeros((size, size), np.float32)
    n = max(int(math.ceil(length * 4)), 2)
    for s in np.linspace(-0.5, 0.5, n):
        x, y = half + s * du, half + s * dv
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()


class SurveyRenderer:
    """Renders single frames of a field seen by a camera along a trajectory (no file I/O).

    Parameters
    ----------
    traj : Trajectory
    field : Field
    camera : Camera
    texel_m : float
        Field raster resolution.
    shutter_s : float
        Exposure time (motion blur length).
    rolling_shutter : bool
        Capture rows sequentially over ``camera.readout_s``.
    clock_drift_ppm : float
        Camera clock drift (scales the readout and exposure onto the sim clock).
    map_step_px : int
        Coarse ray-map grid spacing.
    seed : int
        Sensor-noise seed.
    noise_sigma : float
        Sensor noise standard deviation, digital numbers (0 = none).
    motion_blur : bool
    """

    def __init__(
        self,
        traj: Trajectory,
        field: Field,
        camera: Camera,
        *,
        texel_m: float,
        shutter_s: float = 1 / 240,
        rolling_shutter: bool = True,
        clock_drift_ppm: float = 0.0,
        map_step_px: int = 8,
        seed: int = 0,
        noise_sigma: float = 2.0,
        motion_blur: bool = True,
        ground_down_m: float = 0.0,
    ) -> None:
        self.traj = traj
        self.field = field
        self.cam = camera
        self.texel = float(texel_m)
        self.shutter_s = float(shutter_s)
        self.rolling = bool(rolling_shutter) and camera.readout_s > 0
        self.scale_clock = 1.0 + clock_drift_ppm * 1e-6
        self.step = int(map_step_px)
        self.noise_sigma = float(noise_sigma)
        self.motion_blur = bool(motion_blur)
        self.ground_down_m = float(ground_down_m)
        self.r_bc = R_bc(camera)
        w, h = camera.width, camera.height
        self.nx_c = int(math.ceil((w - 1) / self.step)) + 1
        self.ny_c = int(math.ceil((h - 1) / self.step)) + 1
        uc = np.arange(self.nx_c) * float(self.step)
        vc = np.arange(self.ny_c) * float(self.step)
        uu, vv = np.meshgrid(uc, vc)
        self.rays_c = camera.pixels_to_rays(uu.ravel(), vv.ravel()).reshape(self.ny_c, self.nx_c, 3)
        self.row_frac = vc / max(h - 1, 1) - 0.5  # row time offset / readout
        ii, jj = np.meshgrid(np.arange(self.ny_c), np.arange(self.nx_c), indexing="ij")
        border = (ii == 0) | (ii == self.ny_c - 1) | (jj == 0) | (jj == self.nx_c - 1)
        self._edge = (ii[border], jj[border])
        self.tile_feeder: TileFeeder | None = None
        self._last_rays: (
            tuple[NDArray[np.float64], dict[str, NDArray[np.float64]], NDArray[np.float64]] | None
        ) = None
        self.up = np.array([[1.0 / self.step, 0, 0], [0, 1.0 / self.step, 0]])
        self._mosaic_key: tuple[int, int, int, int] | None = None
        self._mosaic: tuple[NDArray[np.uint8], NDArray[np.uint8], float, float] | None = None
        self.tile_m = Field.TILE_PX * self.texel
        self._sky = np.asarray(SKY_RGB, np.float32)
        self._no_image = np.zeros((1, 1, 3), np.uint8)
        self._soil_lazy = True
        rng = np.random.default_rng([seed, 7])
        if self.noise_sigma > 0:
            bank = rng.normal(0.0, self.noise_sigma, (h + 64, w + 64, 3))
            q = np.clip(np.round(bank), -127, 127)
            # two saturating uint8 banks: img + pos - neg, no int16 round trip per frame
            self._noise_pos = np.maximum(q, 0).astype(np.uint8)
            self._noise_neg = np.maximum(-q, 0).astype(np.uint8)
        self._rng = np.random.default_rng([seed, 8])
        il = field.config.illumination
        self._sun = (
            math.sin(math.radians(il.sun_elevation_deg)) / math.sin(math.radians(55.0))
        ) ** 0.35
        cd = math.radians(il.cloud_direction_deg)
        self._cloud_v = (il.cloud_speed_m_s * math.cos(cd), il.cloud_speed_m_s * math.sin(cd))

    # ------------------------------------------------------------ geometry

    def row_times(self, t_sim: float) -> NDArray[np.float64]:
        """Sim-clock capture time of each coarse map row."""
        if not self.rolling:
            return np.full(self.ny_c, t_sim)
        return t_sim + self.row_frac * self.cam.readout_s * self.scale_clock

    def pose(self, t_sim: Any) -> dict[str, NDArray[np.float64]]:
        names = ("north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "yaw_rad")
        vals = self.traj.at(t_sim, *names)
        return dict(zip(names, vals))

    def ground_maps(
        self, t_rows: NDArray[np.float64], plane_m: float
    ) -> tuple[
        NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], dict[str, NDArray[np.float64]]
    ]:
        """Coarse-grid (north, east) where pixel rays hit a plane ``plane_m`` above the ground."""
        last = self._last_rays
        if last is not None and np.array_equal(last[0], t_rows):
            p, d = last[1], last[2]  # the other plane of the same frame: same rays
        else:
            p = self.pose(t_rows)
            r = R_nb(p["roll_rad"], p["pitch_rad"], p["yaw_rad"]) @ self.r_bc  # (ny_c, 3, 3)
            d = np.einsum("rij,rcj->rci", r, self.rays_c)
            self._last_rays = (t_rows.copy(), p, d)
        h = (self.ground_down_m - p["down_m"] - plane_m)[:, None]
        dz = d[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            t = h / dz
        agl = self.ground_down_m - p["down_m"]
        max_range = 10.0 * np.maximum(agl, 1.0)[:, None] + 20.0
        valid = (dz > 1e-6) & (h > 0.02) & np.isfinite(t)
        n = p["north_m"][:, None] + t * d[..., 0]
        e = p["east_m"][:, None] + t * d[..., 1]
        valid &= np.hypot(n - p["north_m"][:, None], e - p["east_m"][:, None]) < max_range
        return n, e, valid, p

    def _mosaic_extent(
        self, n_lo: float, n_hi: float, e_lo: float, e_hi: float
    ) -> tuple[int, int, int, int]:
        """Tile index range (ty0, ty1, tx0, tx1) of a new mosaic for a footprint."""
        tm = self.tile_m
        # a quarter-tile margin so small motions reuse the mosaic without generating far tiles
        m = 0.25 * tm
        return (
            int(math.floor((n_lo - m) / tm)),
            int(math.floor((n_hi + m) / tm)),
            int(math.floor((e_lo - m) / tm)),
            int(math.floor((e_hi + m) / tm)),
        )

    def tiles_for(self, t_sim: float) -> list[tuple[int, int]]:
        """Field tiles ``(ty, tx)`` a new mosaic for a frame at ``t_sim`` would hold.

        From the rays of the coarse map grid's border (the footprint's outline) on both
        planes; for generating tiles ahead of the camera (the frames do not depend on it).
        """
        ri, ci = self._edge
        t_rows = self.row_times(t_sim)[ri]
        p = self.pose(t_rows)
        r = R_nb(p["roll_rad"], p["pitch_rad"], p["yaw_rad"]) @ self.r_bc
        d = np.einsum("kij,kj->ki", r, self.rays_c[ri, ci])
        agl = self.ground_down_m - p["down_m"]
        lo_n = lo_e = math.inf
        hi_n = hi_e = -math.inf
        for plane in (self.field.canopy_plane_m, 0.0):
            h = agl - plane
            with np.errstate(invalid="ignore", divide="ignore"):
                t = h / d[:, 2]
            ok = (d[:, 2] > 1e-6) & (h > 0.02) & np.isfinite(t)
            t = np.minimum(t, (10.0 * np.maximum(agl, 1.0) + 20.0) / np.hypot(d[:, 0], d[:, 1]))
            if ok.any():
                n = (p["north_m"] + t * d[:, 0])[ok]
                e = (p["east_m"] + t * d[:, 1])[ok]
                lo_n, hi_n = min(lo_n, float(n.min())), max(hi_n, float(n.max()))
                lo_e, hi_e = min(lo_e, float(e.min())), max(hi_e, float(e.max()))
        if not math.isfinite(lo_n):
            return []
        key = self._mosaic_extent(lo_n, hi_n, lo_e, hi_e)
        return [(ty, tx) for ty in range(key[0], key[1] + 1) for tx in range(key[2], key[3] + 1)]

    def _mosaic_for(
        self, n_lo: float, n_hi: float, e_lo: float, e_hi: float
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], float, float]:
        tm = self.tile_m
        need = (
            int(math.floor(n_lo / tm)),
            int(math.floor(n_hi / tm)),
            int(math.floor(e_lo / tm)),
            int(math.floor(e_hi / tm)),
        )
        if self._mosaic is not None and self._mosaic_key is not None:
            k0 = self._mosaic_key
            if k0[0] <= need[0] and k0[1] >= need[1] and k0[2] <= need[2] and k0[3] >= need[3]:
                return self._mosaic
        key = self._mosaic_extent(n_lo, n_hi, e_lo, e_hi)
        tp = Field.TILE_PX
        ny, nx = key[1] - key[0] + 1, key[3] - key[2] + 1
        canopy = np.empty((ny * tp, nx * tp, 4), np.uint8)
        soil = np.empty((ny * tp, nx * tp, 3), np.uint8)
        for i, ty in enumerate(range(key[0], key[1] + 1)):
            for j, tx in enumerate(range(key[2], key[3] + 1)):
                if self.tile_feeder is not None:
                    self.tile_feeder.collect((ty, tx))
                t = self.field.tile(ty, tx, self.texel)
                canopy[i * tp : (i + 1) * tp, j * tp : (j + 1) * tp] = t.canopy_rgba
                soil[i * tp : (i + 1) * tp, j * tp : (j + 1) * tp] = t.soil_rgb
        self._mosaic_key = key
        self._mosaic = (canopy, soil, key[0] * tm, key[2] * tm)
        return self._mosaic

    def _coarse_map(
        self,
        n: NDArray[np.float64],
        e: NDArray[np.float64],
        valid: NDArray[np.bool_],
        n0: float,
        e0: float,
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Coarse-grid texel coordinates (x east, y north) in a raster at (n0, e0); -1e5 = none."""
        mx = np.where(valid, (e - e0) / self.texel - 0.5, -1e5).astype(np.float32)
        my = np.where(valid, (n - n0) / self.texel - 0.5, -1e5).astype(np.float32)
        return mx, my

    def _full_map(
        self,
        n: NDArray[np.float64],
        e: NDArray[np.float64],
        valid: NDArray[np.bool_],
        n0: float,
        e0: float,
    ) -> tuple[Any, Any]:
        mx, my = self._coarse_map(n, e, valid, n0, e0)
        size = (self.cam.width, self.cam.height)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        # (single-channel warps: the two-channel path of warpAffine is several times slower)
        # an invalid coarse node poisons its neighbourhood, which then samples outside the
        # mosaic (border value)
        fx = cv2.warpAffine(mx, self.up, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        fy = cv2.warpAffine(my, self.up, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        return fx, fy

    def image_motion_field(
        self, t_sim: float, us: NDArray[np.float64], vs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Image displacement (du, dv) px of the ground seen at pixels (us, vs) over the exposure.

        Translation and all three body rates (a yaw rate blurs tangentially, so the field
        varies across the image).
        """
        dt = self.shutter_s * self.scale_clock
        ground = self.field.canopy_plane_m
        p = self.pose(t_sim)
        cam = self.cam
        zero = np.zeros(len(us))
        d = (
            cam.pixels_to_rays(us, vs)
            @ (R_nb(p["roll_rad"], p["pitch_rad"], p["yaw_rad"]) @ self.r_bc).T
        )
        h = float(self.ground_down_m - p["down_m"] - ground)
        if h <= 0.05:
            return zero, zero
        with np.errstate(invalid="ignore", divide="ignore"):
            t = h / d[:, 2]
        pts_n = p["north_m"] + t * d[:, 0]
        pts_e = p["east_m"] + t * d[:, 1]
        out = []
        for tt in (t_sim - dt / 2, t_sim + dt / 2):
            q = self.pose(tt)
            hq = float(self.ground_down_m - q["down_m"] - ground)
            u, v, ok = ground_to_pixels(
                cam,
                pts_n - q["north_m"],
                pts_e - q["east_m"],
                roll_rad=float(q["roll_rad"]),
                pitch_rad=float(q["pitch_rad"]),
                yaw_rad=float(q["yaw_rad"]),
                height_m=hq,
                in_image=False,
            )
            out.append((u, v))
        du = np.nan_to_num(out[1][0] - out[0][0])
        dv = np.nan_to_num(out[1][1] - out[0][1])
        return du, dv

    def image_motion_px(self, t_sim: float) -> tuple[float, float]:
        """Mean image displacement (du, dv) of ground points over the exposure."""
        cam = self.cam
        us = np.array([cam.cx, cam.width * 0.2, cam.width * 0.8, cam.cx, cam.cx])
        vs = np.array([cam.cy, cam.cy, cam.cy, cam.height * 0.2, cam.height * 0.8])
        du, dv = self.image_motion_field(t_sim, us, vs)
        return float(du.mean()), float(dv.mean())

    def _motion_blur(self, img: NDArray[np.uint8], t_sim: float) -> tuple[Any, float]:
        """Blur each of 3 x 3 image regions along its own displacement; RMS blur length (px)."""
        h, w = img.shape[:2]
        n = _BLUR_REGIONS
        ys = (np.arange(n) + 0.5) * h / n
        xs = (np.arange(n) + 0.5) * w / n
        gx, gy = np.meshgrid(xs, ys)
        du, dv = self.image_motion_field(t_sim, gx.ravel(), gy.ravel())
        lengths = np.hypot(du, dv)
        rms = float(np.sqrt(np.mean(lengths**2)))
        if lengths.max() < 0.5:
            return img, rms
        if lengths.max() - lengths.min() < 0.5 and np.ptp(du) < 0.5 and np.ptp(dv) < 0.5:
            kern = _motion_kernel(float(du.mean()), float(dv.mean()))
            return cv2.filter2D(img, -1, kern, borderType=cv2.BORDER_REFLECT), rms
        out = np.empty_like(img)
        m = int(math.ceil(lengths.max() / 2)) + 2  # margin: the kernel's reach
        edges_y = np.linspace(0, h, n + 1).round().astype(int)
        edges_x = np.linspace(0, w, n + 1).round().astype(int)
        for i in range(n):
            for j in range(n):
                y0, y1, x0, x1 = edges_y[i], edges_y[i + 1], edges_x[j], edges_x[j + 1]
                k = i * n + j
                if lengths[k] < 0.5:
                    out[y0:y1, x0:x1] = img[y0:y1, x0:x1]
                    continue
                a0, a1 = max(y0 - m, 0), min(y1 + m, h)
                b0, b1 = max(x0 - m, 0), min(x1 + m, w)
                blurred = cv2.filter2D(
                    img[a0:a1, b0:b1],
                    -1,
                    _motion_kernel(float(du[k]), float(dv[k])),
                    borderType=cv2.BORDER_REFLECT,
                )
                out[y0:y1, x0:x1] = blurred[y0 - a0 : y1 - a0, x0 - b0 : x1 - b0]
        return out, rms

    # ------------------------------------------------------------ rendering

    def render(
        self, t_sim: float, *, t_video: float = 0.0
    ) -> tuple[NDArray[np.uint8], dict[str, float]]:
        """One frame (H, W, 3) uint8 RGB centred at sim time ``t_sim``, and per-frame facts."""
        t_rows = self.row_times(t_sim)
        canopy_h = self.field.canopy_plane_m
        cn, ce, cvalid, p = self.ground_maps(t_rows, canopy_h)
        sn, se, svalid, _ = self.ground_maps(t_rows, 0.0)
        agl = float(self.ground_down_m - np.interp(t_sim, self.traj.t, self.traj.cols["down_m"]))
        pts_n = np.concatenate([cn[cvalid], sn[svalid]])
        pts_e = np.concatenate([ce[cvalid], se[svalid]])
        h, w = self.cam.height, self.cam.width
        if len(pts_n) == 0:
            blank = np.empty((h, w, 3), np.uint8)
            blank[:] = np.array(SKY_RGB, np.uint8)
            return blank, {"blur_px": 0.0, "over_field": 0.0, "agl_m": agl}
        canopy, soil, m_n0, m_e0 = self._mosaic_for(
            pts_n.min(), pts_n.max(), pts_e.min(), pts_e.max()
        )
        if cvalid.any():
            cmx, cmy = self._full_map(cn, ce, cvalid, m_n0, m_e0)
            can: Any = cv2.remap(
                canopy,
                cmx,
                cmy,
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=(0, 0, 0, 0),
            )
        else:
            can = np.zeros((h, w, 4), np.uint8)
        smx, smy = self._coarse_map(sn, se, svalid, m_n0, m_e0)
        if self._soil_lazy:
            # the canopy hides most of the soil: _compose samples it only where it shows
            soil_img: Any = self._no_image
        else:
            fx, fy = self._full_map(sn, se, svalid, m_n0, m_e0)
            soil_img = cv2.remap(
                soil, fx, fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=SKY_RGB
            )
        # illumination: sun, moving cloud shadows (evaluated on the coarse ground map), white balance
        il = self.field.config.illumination
        # clouds are tens of metres across: a grid 4x coarser than the ray maps is plenty
        gs, ge_, gv = sn[::4, ::4], se[::4, ::4], svalid[::4, ::4]
        shade_c = np.full(gs.shape, self._sun * il.exposure, np.float64)
        if il.cloud_cover > 0 and il.cloud_shadow > 0:
            qn = np.where(gv, gs, p["north_m"][::4, None]) - self._cloud_v[0] * t_sim
            qe = np.where(gv, ge_, p["east_m"][::4, None]) - self._cloud_v[1] * t_sim
            c = 0.65 * value_noise_points(qn, qe, il.cloud_scale_m, self.field.seed, _SALT_CLOUD)
            c += 0.35 * value_noise_points(
                qn, qe, il.cloud_scale_m / 3.1, self.field.seed, _SALT_CLOUD + 1
            )
            # threshold so that about cloud_cover of the ground is shadowed, soft edges
            thr = 0.55 * (1 - 2 * il.cloud_cover)
            cover = np.clip((c - thr) / 0.12 + 0.5, 0, 1)
            shade_c *= 1 - il.cloud_shadow * cover
        drift = il.wb_drift
        wb = np.asarray(il.white_balance_rgb, np.float32) * (
            1
            + drift
            * np.array([math.sin(0.21 * t_video), 0.0, math.sin(0.17 * t_video + 1.3)], np.float32)
        )
        img: Any
        img, n_soil = _compose(
            can,
            soil_img,
            soil,
            smx,
            smy,
            self.step,
            self._sky,
            np.ascontiguousarray(shade_c, np.float32),
            4 * self.step,
            wb.astype(np.float32),
        )
        # sampling the soil per pixel beats a full remap only where little of it shows
        self._soil_lazy = n_soil < _LAZY_SOIL_FRAC * h * w
        # motion blur (after the smooth gain, which commutes with it to first order), then noise
        blur_px = 0.0
        if self.motion_blur:
            img, blur_px = self._motion_blur(img, t_sim)
        if self.noise_sigma > 0:
            oy, ox = (int(x) for x in self._rng.integers(0, 64, 2))
            img = cv2.add(img, self._noise_pos[oy : oy + h, ox : ox + w])
            img = cv2.subtract(img, self._noise_neg[oy : oy + h, ox : ox + w])
        out = img
        inside = self.field.contains(sn[svalid], se[svalid])
        over = float(inside.mean()) if inside.size else 0.0
        return out, {"blur_px": blur_px, "over_field": over, "agl_m": agl}

    def render_labels(self, t_sim: float) -> tuple[Any, Any]:
        """Canopy class (``CLASS_*``, 0 where soil shows) and diseased-plant id per pixel.

        Nearest-texel lookup of a labelled raster over the frame's footprint (slow; for tests
        and diagnostics). Pixels where the canopy alpha < 0.5 are class 0 / id -1.
        """
        t_rows = self.row_times(t_sim)
        cn, ce, cvalid, _ = self.ground_maps(t_rows, self.field.canopy_plane_m)
        if not cvalid.any():
            h, w = self.cam.height, self.cam.width
            return np.zeros((h, w), np.uint8), np.full((h, w), -1, np.int32)
        tx = self.texel
        n0 = math.floor(cn[cvalid].min() / tx) * tx - 4 * tx
        e0 = math.floor(ce[cvalid].min() / tx) * tx - 4 * tx
        ny = int(math.ceil((cn[cvalid].max() - n0) / tx)) + 8
        nx = int(math.ceil((ce[cvalid].max() - e0) / tx)) + 8
        r = self.field.render_window(n0, e0, ny, nx, tx, labels=True)
        assert r.canopy_class is not None and r.plant_id is not None
        mx, my = self._full_map(cn, ce, cvalid, n0, e0)
        cls = cv2.remap(
            r.canopy_class, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        pid = cv2.remap(
            r.plant_id, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=-1
        )
        return cls, pid


# ---------------------------------------------------------------------- tile feeder


def _tile_worker_main() -> None:  # pragma: no cover - runs in the worker process
    """Worker loop: a pickled FieldConfig, then ``(ty, tx, texel_m)`` requests on stdin, one
    pickled ``((ty, tx), Raster)`` per request on stdout; ``None`` ends it."""
    proto_in = sys.stdin.buffer
    proto_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed by accident goes to stderr, not into the protocol
    cv2.setNumThreads(1)
    field = Field(pickle.load(proto_in), cache_tiles=0)
    size_px = Field.TILE_PX
    while True:
        try:
            req = pickle.load(proto_in)
        except EOFError:  # the parent went away
            break
        if req is None:
            break
        ty, tx, texel = req
        size = size_px * texel
        r = field.render_window(ty * size, tx * size, size_px, size_px, texel)
        pickle.dump(((ty, tx), r), proto_out, protocol=pickle.HIGHEST_PROTOCOL)
        proto_out.flush()


class TileFeeder:
    """Generates a field's tiles in a worker process, ahead of the camera.

    The worker (``python -c`` running :func:`_tile_worker_main`, talking pickles over its
    stdin/stdout) holds its own :class:`Field` built from the same config - tiles are pure
    functions of the config and the tile index, so they are identical to in-process ones -
    and finished tiles go into the parent field's cache. Tile generation is Python-heavy: in
    a thread it fought the render loop and the encoder for the GIL (on the loaded 2-core
    machine a clip took longer with a prefetch thread than without one); a process shares
    nothing. A separate interpreter rather than ``multiprocessing``: ``spawn`` re-runs the
    caller's main script in the child, ``fork`` copies a process that has live threads.
    If the worker fails, the renderer generates the tiles itself.
    """

    def __init__(self, field: Field, texel_m: float) -> None:
        self.field = field
        self.texel = float(texel_m)
        self._queued: set[tuple[int, int]] = set()
        self._done: dict[tuple[int, int], Raster] = {}
        self._cond = threading.Condition()
        self._failed = False
        proc = subprocess.Popen(
            [sys.executable, "-c", "from tarspot.sim.render import _tile_worker_main as m; m()"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        assert proc.stdin is not None and proc.stdout is not None
        self._proc = proc
        self._stdin, self._stdout = proc.stdin, proc.stdout
        _send(field.config, self._stdin)
        self._stdin.flush()
        self._reader = threading.Thread(target=self._read, name="tarspot-tile-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            while True:
                key, raster = pickle.load(self._stdout)
                with self._cond:
                    self._done[key] = raster
                    self._cond.notify_all()
        except Exception:  # EOF (closed or died)
            with self._cond:
                self._failed = True
                self._cond.notify_all()

    def request(self, tiles: Sequence[tuple[int, int]]) -> None:
        """Queue the tiles that are neither cached nor queued yet."""
        if self._failed:
            return
        try:
            for key in tiles:
                if key not in self._queued and not self.field.has_tile(key[0], key[1], self.texel):
                    self._queued.add(key)
                    _send((key[0], key[1], self.texel), self._stdin)
            self._stdin.flush()
        except OSError as exc:
            log.warning("tile worker failed (%s); generating tiles in-process", exc)
            self._failed = True

    def collect(self, need: tuple[int, int] | None = None) -> None:
        """Move finished tiles into the field's cache; wait for ``need`` if it is queued."""
        with self._cond:
            if need is not None and need in self._queued:
                while need not in self._done and not self._failed:
                    self._cond.wait()
            done, self._done = self._done, {}
        for key, raster in done.items():
            self._queued.discard(key)
            self.field.put_tile(key[0], key[1], self.texel, raster)
        if need is not None and need in self._queued:  # the worker died: make it here
            self._queued.discard(need)

    def close(self) -> None:
        """Stop the worker (queued tiles are dropped)."""
        proc = self._proc
        try:
            _send(None, self._stdin)
            self._stdin.close()
        except OSError:
            pass
        try:
            proc.wait(timeout=30)
        except Exception:
            proc.kill()
            proc.wait()
        self._reader.join(timeout=5)
        self._queued.clear()


def _send(obj: Any, fh: Any) -> None:
    pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)


# ---------------------------------------------------------------------- telemetry


def _camera_telemetry(
    traj: Trajectory,
    cam: Camera,
    origin: Origin,
    *,
    duration_s: float,
    clock_offset_s: float,
    scale_clock: float,
    utc_start_s: float,
    rng: np.random.Generator,
    gps_lock_s: float,
) -> dict[str, Any]:
    """GYRO/ACCL (~200 Hz, rate a few percent off), GPS5 (~18 Hz) from the true state."""
    rbc = R_bc(cam)
    out: dict[str, Any] = {}

    def sim_t(t_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        return clock_offset_s + t_cam * scale_clock

    # IMU: a real HERO8 delivers ~197-202 Hz against a nominal 200 Hz
    imu_hz = 200.0 * (1 + rng.uniform(-0.03, -0.005))
    t_imu = np.arange(rng.uniform(0, 1 / imu_hz), duration_s, 1 / imu_hz)
    ts = sim_t(t_imu)
    p, q, r = traj.at(ts, "p_rad_s", "q_rad_s", "r_rad_s")
    w_body = np.stack([p, q, r], -1)
    gyro = w_body @ rbc  # (R_bc^T w) for row vectors: body -> camera axes
    gyro_bias = rng.normal(0, 0.003, 3)
    gyro = gyro + gyro_bias + rng.normal(0, 0.01, gyro.shape)
    roll, pitch, yaw, an, ae, ad = traj.at(ts, "roll_rad", "pitch_rad", "yaw_rad", "an", "ae", "ad")
    f_ned = np.stack([an, ae, ad - GRAVITY_M_S2], -1)
    rnb = R_nb(roll, pitch, yaw)
    f_body = np.einsum("nji,nj->ni", rnb, f_ned)  # R_nb^T f
    accl = f_body @ rbc + rng.normal(0, 0.05, f_body.shape) + rng.normal(0, 0.02, 3)
    out["imu_t"], out["gyro"], out["accl"], out["imu_hz"] = t_imu, gyro, accl, imu_hz
    # GPS: 18 Hz nominal, own bias (random walk) + white noise, lock after gps_lock_s
    gps_hz = 18.0 * (1 + rng.uniform(0.0, 0.012))
    t_gps = np.arange(rng.uniform(0, 1 / gps_hz), duration_s, 1 / gps_hz)
    tg = sim_t(t_gps)
    n, e, d, vn, ve, vd = traj.at(tg, "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s")
    k = len(tg)
    tau = 60.0
    dt = 1 / gps_hz
    bias = np.zeros((k, 3))
    b = rng.normal(0, [1.0, 1.0, 2.0])
    a = math.exp(-dt / tau)
    for i in range(k):
        b = a * b + math.sqrt(1 - a * a) * rng.normal(0, [1.0, 1.0, 2.0])
        bias[i] = b
    noise = rng.normal(0, [0.25, 0.25, 0.5], (k, 3))
    lat, lon, alt = ned_to_geodetic(
        n + bias[:, 0] + noise[:, 0],
        e + bias[:, 1] + noise[:, 1],
        d - bias[:, 2] - noise[:, 2],
        origin,
    )
    fix = np.where(t_gps >= gps_lock_s, 3, 0)
    sp2 = np.hypot(vn, ve) + rng.normal(0, 0.05, k)
    sp3 = np.sqrt(vn**2 + ve**2 + vd**2) + rng.normal(0, 0.05, k)
    dop = np.clip(1.1 + 0.15 * rng.standard_normal(k), 0.7, 3.0)
    out.update(
        gps_t=t_gps,
        lat=lat,
        lon=lon,
        alt=alt,
        speed2d=np.abs(sp2),
        speed3d=np.abs(sp3),
        fix=fix,
        dop=dop,
        utc=utc_start_s + tg,
        gps_hz=gps_hz,
    )
    return out


# ---------------------------------------------------------------------- survey


def _choose_texel(
    traj: Trajectory, cam: Camera, field: Field, t_sim: NDArray[np.float64], ground_down_m: float
) -> float:
    (down,) = traj.at(t_sim, "down_m")
    agl = ground_down_m - down - field.canopy_plane_m
    flying = agl[agl > 1.0]
    h = float(np.median(flying)) if len(flying) else 5.0
    gsd = h / cam.fx
    texel = float(np.clip(gsd, 0.003, 0.06))
    return round(texel * 2000) / 2000  # 0.5 mm steps: stable cache keys


def render_survey(
    result: Any,
    video_path: str | os.PathLike[str],
    *,
    field: Field | FieldConfig | str | os.PathLike[str] | None = None,
    camera: Camera | str | os.PathLike[str] = "hero8-linear",
    resolution: str | tuple[int, int] = "720p",
    fps: float = 29.97,
    clock_offset_s: float = 0.0,
    clock_drift_ppm: float = 0.0,
    shutter_s: float = 1 / 240,
    truth_path: str | os.PathLike[str] | None = None,
    gpmf: bool = True,
    chapter_s: float | None = None,
    seed: int = 0,
    progress: ProgressFn | None = None,
    duration_s: float | None = None,
    rolling_shutter: bool = True,
    motion_blur: bool = True,
    noise_sigma: float = 2.0,
    texel_m: float | None = None,
    crf: int = 23,
    preset: str = "veryfast",
    tz_offset_min: int = -360,
    gps_lock_s: float = 2.0,
    overwrite: bool = True,
    deterministic: bool = True,
    tile_process: bool | None = None,
) -> RenderSummary:
    """Render a GoPro-like survey video of ``field`` along the simulated flight ``result``.

    Parameters
    ----------
    result : SimResult
        Needs ``truth`` (DataFrame with :data:`TRUTH_COLUMNS`: true local NED state, body FRD
        rates), ``origin`` (:class:`Origin`, WGS 84), ``utc_start_s`` (UTC at sim t = 0) and
        ``seed``. The ground is the plane ``down_m = 0``.
    video_path : path
        Output MP4 (chapter 1 when ``chapter_s`` is given: use a GoPro name like
        ``GH010001.MP4``).
    field : Field, FieldConfig, TOML path, built-in name or None
        The field (default: built-in ``"default"``).
    camera : Camera, profile name or intrinsics file
        ``"hero8-linear"`` (default), ``"hero8-wide"`` or a TOML/JSON file.
    resolution : str or (w, h)
        ``"4k"``, ``"2.7k"``, ``"1080p"``, ``"720p"`` (default), ... or ``"WxH"``.
    fps : float
        Frame rate (29.97 -> exactly 30000/1001).
    clock_offset_s, clock_drift_ppm : float
        Camera clock vs sim clock: ``t_sim = clock_offset_s + t_video (1 + drift 1e-6)``.
        Frames are rendered while ``t_sim`` is within the simulated flight.
    shutter_s : float
        Exposure time (GPMF SHUT and motion blur).
    truth_path : path, optional
        Write the diseased plants here (GeoJSON points), plus ``<stem>_cells.geojson``
        (5 m grid of dry-leaf area fraction) and ``<stem>_frames.csv`` (per-frame true pose).
    gpmf : bool
        GoPro file with a ``gpmd`` track (True) or plain MP4.
    chapter_s : float, optional
        GoPro chaptering of long recordings.
    seed : int
        Seed of sensor noise and camera telemetry noise (combined with ``result.seed``).
    progress : callable, optional
        ``progress(done, total, "frames")``.
    duration_s : float, optional
        Stop after this much video.
    rolling_shutter, motion_blur, noise_sigma
        Sensor effects (readout time from the camera profile).
    texel_m : float, optional
        Field raster resolution (default: the nadir GSD at the median flight height).
    crf, preset : encoder settings; tz_offset_min: camera time zone (creation_time quirk);
    gps_lock_s : camera GPS acquires lock this long after the recording starts.
    overwrite : bool
        Replace existing outputs.
    deterministic : bool
        Bit-reproducible H.264 (x264 without macroblock-tree rate control; see
        ``GoProWriter(reproducible=True)``).
    tile_process : bool, optional
        Generate field tiles ahead of the camera in a worker process (default: for clips of
        10 s or more; a second of start-up is not worth it for short ones). The video is
        the same either way.

    Returns
    -------
    RenderSummary
    """
    from tarspot.video.gopro_write import GoProWriter, exact_fps

    t_wall = time.monotonic()
    for attr in ("truth", "origin", "utc_start_s"):
        if not hasattr(result, attr):
            raise InputError(f"render_survey needs a SimResult (missing attribute {attr!r})")
    traj = Trajectory(result.truth)
    origin: Origin = result.origin
    the_field = field if isinstance(field, Field) else Field(field)
    width_height = resolution
    cam = Camera.load(camera, resolution=width_height) if not isinstance(camera, Camera) else camera
    if isinstance(camera, Camera) and (camera.width, camera.height) != _wh(resolution):
        cam = camera.scaled(*_wh(resolution))
    if cam.width % 2 or cam.height % 2:
        raise InputError(f"resolution must be even for H.264 4:2:0, got {cam.width}x{cam.height}")
    if not (math.isfinite(shutter_s) and 0 < shutter_s <= 1.0 / float(fps) + 1e-9):
        raise InputError(f"shutter time must be in (0, 1/fps], got {shutter_s!r}")
    if (
        not math.isfinite(clock_offset_s)
        or not math.isfinite(clock_drift_ppm)
        or abs(clock_drift_ppm) > 1e4
    ):
        raise InputError("clock offset must be finite and |clock drift| <= 10000 ppm")
    q_fps = exact_fps(fps)
    scale_clock = 1.0 + clock_drift_ppm * 1e-6
    t_video_end = (traj.t_end - clock_offset_s) / scale_clock
    if duration_s is not None:
        t_video_end = min(t_video_end, float(duration_s))
    n_frames = int(math.floor(t_video_end * float(q_fps))) + 1 if t_video_end >= 0 else 0
    if n_frames < 1:
        raise InputError(
            f"no video to render: camera clock offset {clock_offset_s} s is after the flight's end "
            f"({traj.t_end:.2f} s)"
        )
    t_video = np.arange(n_frames) / float(q_fps)
    t_sim = clock_offset_s + t_video * scale_clock
    ground_down_m = 0.0
    texel = (
        texel_m
        if texel_m is not None
        else _choose_texel(traj, cam, the_field, t_sim, ground_down_m)
    )
    sim_seed = int(getattr(result, "seed", 0) or 0)
    renderer = SurveyRenderer(
        traj,
        the_field,
        cam,
        texel_m=texel,
        shutter_s=shutter_s,
        rolling_shutter=rolling_shutter,
        clock_drift_ppm=clock_drift_ppm,
        seed=seed * 1_000_003 + sim_seed,
        noise_sigma=noise_sigma,
        motion_blur=motion_blur,
        ground_down_m=ground_down_m,
    )
    warnings: list[str] = []
    (pn, pe) = traj.at(t_sim, "north_m", "east_m")
    outside = ~the_field.contains(pn, pe)
    if outside.any():
        msg = (
            f"the camera is outside the field for {outside.mean() * 100:.1f}% of the frames "
            f"(first at t_video={t_video[np.argmax(outside)]:.2f} s); bare soil is rendered there"
        )
        log.warning(msg)
        warnings.append(msg)

    utc_at_video0 = float(result.utc_start_s) + clock_offset_s
    rng = np.random.default_rng([seed, sim_seed, 3])
    lens_mode = "W" if "wide" in cam.name.lower() else "L"
    writer = GoProWriter(
        video_path,
        reproducible=deterministic,
        width=cam.width,
        height=cam.height,
        fps=q_fps,
        crf=crf,
        preset=preset,
        gpmf=gpmf,
        chapter_s=chapter_s,
        lens_mode=lens_mode,
        readout_s=cam.readout_s,
        start_utc_s=utc_at_video0,
        tz_offset_min=tz_offset_min,
        shutter_s=shutter_s,
        overwrite=overwrite,
        last_known_position=(origin.lat_deg + 0.31, origin.lon_deg - 0.42, origin.alt_m + 35.0),
        rgb_to_yuv="opencv",
    )
    frames_rows: list[dict[str, float]] = []
    with writer:
        if gpmf:
            tel = _camera_telemetry(
                traj,
                cam,
                origin,
                duration_s=n_frames / float(q_fps),
                clock_offset_s=clock_offset_s,
                scale_clock=scale_clock,
                utc_start_s=float(result.utc_start_s),
                rng=rng,
                gps_lock_s=gps_lock_s,
            )
            writer.add_gyro(tel["imu_t"], tel["gyro"])
            writer.add_accl(tel["imu_t"], tel["accl"])
            writer.add_gps(
                tel["gps_t"],
                tel["lat"],
                tel["lon"],
                tel["alt"],
                tel["speed2d"],
                tel["speed3d"],
                tel["fix"],
                tel["dop"],
                utc_s=tel["utc"],
            )
        # encode in a worker thread (PyAV releases the GIL) while the next frame renders;
        # one worker keeps the frame order, a short queue bounds memory. Field tiles are
        # generated ahead of the camera (about a second) in a worker process, so that a new
        # row of tiles neither stalls the render loop nor competes with it for the GIL
        pending: deque[Future[int]] = deque()
        encoder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tarspot-encode")
        if tile_process is None:
            tile_process = n_frames / float(q_fps) >= _TILE_PROCESS_MIN_S
        feeder = None
        if tile_process:
            try:
                feeder = TileFeeder(the_field, texel)
            except OSError as exc:  # no interpreter to start: tiles are made in-process
                log.warning("cannot start the tile worker (%s); generating tiles in-process", exc)
        renderer.tile_feeder = feeder
        lookahead = max(1, int(round(_PREFETCH_S * float(q_fps))))
        try:
            for k in range(n_frames):
                img, info = renderer.render(float(t_sim[k]), t_video=float(t_video[k]))
                if feeder is not None and k % 4 == 0:
                    feeder.collect()
                    feeder.request(
                        renderer.tiles_for(float(t_sim[min(k + lookahead, n_frames - 1)]))
                    )
                pending.append(encoder.submit(writer.add_frame, img, shutter_s=shutter_s))
                while len(pending) > _ENCODE_QUEUE:
                    pending.popleft().result()
                frames_rows.append(_frame_row(renderer, k, t_video, t_sim, info))
                if progress is not None:
                    progress(k + 1, n_frames, "frames")
            while pending:
                pending.popleft().result()
        finally:
            renderer.tile_feeder = None
            if feeder is not None:
                feeder.close()
            encoder.shutdown(wait=True, cancel_futures=True)
    paths = tuple(writer.close())
    frames = pd.DataFrame(frames_rows)
    frames["yaw_rad"] = (frames["yaw_rad"] + math.pi) % (2 * math.pi) - math.pi

    seen = _diseased_seen(the_field, cam, frames)
    truth_out = cells_out = frames_out = None
    if truth_path is not None:
        truth_out, cells_out, frames_out = write_truth(
            the_field,
            origin,
            truth_path,
            frames=frames,
            seen=seen,
            texel_m=texel,
            meta={
                "video": [p.name for p in paths],
                "camera": cam.name,
                "width": cam.width,
                "height": cam.height,
                "fps": float(q_fps),
                "clock_offset_s": clock_offset_s,
                "clock_drift_ppm": clock_drift_ppm,
                "utc_start_s": float(result.utc_start_s),
                "utc_at_video_start_s": utc_at_video0,
                "shutter_s": shutter_s,
                "rolling_shutter": bool(renderer.rolling),
                "readout_s": cam.readout_s,
                "seed": seed,
                "sim_seed": sim_seed,
            },
            overwrite=overwrite,
        )
    return RenderSummary(
        video_paths=paths,
        truth_path=truth_out,
        cells_path=cells_out,
        frames_path=frames_out,
        n_frames=n_frames,
        fps=float(q_fps),
        width=cam.width,
        height=cam.height,
        duration_s=n_frames / float(q_fps),
        camera=cam.name,
        clock_offset_s=clock_offset_s,
        clock_drift_ppm=clock_drift_ppm,
        utc_start_s=utc_at_video0,
        n_diseased=len(the_field.diseased),
        n_diseased_seen=int((seen > 0).sum()),
        texel_m=texel,
        over_field_frac=float(frames["over_field"].mean()),
        blur_px_mean=float(frames["blur_px"].mean()),
        blur_px_max=float(frames["blur_px"].max()),
        elapsed_s=time.monotonic() - t_wall,
        warnings=tuple(warnings),
        frames=frames,
    )


def _frame_row(
    renderer: SurveyRenderer,
    k: int,
    t_video: NDArray[np.float64],
    t_sim: NDArray[np.float64],
    info: dict[str, float],
) -> dict[str, float]:
    pose = renderer.pose(float(t_sim[k]))
    return {
        "index": k,
        "t_video_s": float(t_video[k]),
        "t_sim_s": float(t_sim[k]),
        **{key: float(v) for key, v in pose.items()},
        "agl_m": info["agl_m"],
        "blur_px": info["blur_px"],
        "over_field": info["over_field"],
    }


def _wh(resolution: str | tuple[int, int]) -> tuple[int, int]:
    from tarspot.geo.camera import parse_resolution

    return parse_resolution(resolution)


def _diseased_seen(field: Field, cam: Camera, frames: pd.DataFrame) -> NDArray[np.int64]:
    """Frames in which each diseased plant's stem (at the canopy plane) is inside the image."""
    d = field.diseased
    seen = np.zeros(len(d), np.int64)
    if len(d) == 0:
        return seen
    pn = d["north_m"].to_numpy()
    pe = d["east_m"].to_numpy()
    for row in _Rows(frames):
        h = -row.down_m - field.canopy_plane_m
        if h <= 0.1:
            continue
        _, _, ok = ground_to_pixels(
            cam,
            pn - row.north_m,
            pe - row.east_m,
            roll_rad=row.roll_rad,
            pitch_rad=row.pitch_rad,
            yaw_rad=row.yaw_rad,
            height_m=h,
        )
        seen += ok
    return seen


class _Rows:
    """Attribute access to a DataFrame row as floats (keeps the typing simple)."""

    def __init__(self, df: pd.DataFrame) -> None:
        self._cols = {c: df[c].to_numpy() for c in df.columns}
        self._n = len(df)

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Any:
        for i in range(self._n):
            yield _Row({k: v[i] for k, v in self._cols.items()})


class _Row:
    def __init__(self, values: dict[str, Any]) -> None:
        self.__dict__.update(values)

    def __getattr__(self, name: str) -> Any:  # pragma: no cover - only for typing
        raise AttributeError(name)


def _round(x: float, nd: int) -> float:
    return float(round(float(x), nd))


def write_truth(
    field: Field,
    origin: Origin,
    path: str | os.PathLike[str],
    *,
    frames: pd.DataFrame | None = None,
    seen: Sequence[int] | NDArray[np.int64] | None = None,
    texel_m: float = 0.005,
    meta: dict[str, Any] | None = None,
    cell_m: float = 5.0,
    overwrite: bool = True,
) -> tuple[Path, Path, Path | None]:
    """Write the disease truth: points GeoJSON, 5 m cells GeoJSON and (optional) frames CSV.

    Points (``path``): one Feature per diseased plant on its visible dry tissue (the texel deepest
    inside it, nearest its centroid, on the canopy plane; the stem when none is visible), ``id, row, index,
    severity, dry_area_m2, leaf_area_m2, height_m, patch, north_m, east_m, stem_north_m,
    stem_east_m, n_frames_seen``. A foreign member ``"tarspot"`` carries the render settings
    (clock offset/drift, camera, field, origin). Cells (``<stem>_cells.geojson``): polygons of
    the north-aligned 5 m grid anchored at the local origin, ``dry_area_m2, dry_frac,
    n_diseased``.
    """
    path = Path(path)
    plants, cells = field.truth(texel_m=texel_m, cell_m=cell_m)
    pts_n, pts_e = _dry_medoids(field, plants, texel_m)
    lat, lon, _ = ned_to_geodetic(pts_n, pts_e, -field.canopy_plane_m * np.ones_like(pts_n), origin)
    seen_arr = np.zeros(len(plants), np.int64) if seen is None else np.asarray(seen, np.int64)
    feats = []
    for i, row in enumerate(_Rows(plants)):
        feats.append(
            {
                "type": "Feature",
                "id": int(row.plant_id),
                "geometry": {
                    "type": "Point",
                    "coordinates": [_round(lon[i], 7), _round(lat[i], 7)],
                },
                "properties": {
                    "id": int(row.plant_id),
                    "row": int(row.row),
                    "index": int(row.index),
                    "severity": _round(row.severity, 4),
                    "dry_area_m2": _round(row.dry_area_m2, 5),
                    "leaf_area_m2": _round(row.leaf_area_m2, 5),
                    "height_m": _round(row.height_m, 3),
                    "patch": int(row.patch),
                    "north_m": _round(pts_n[i], 4),
                    "east_m": _round(pts_e[i], 4),
                    "stem_north_m": _round(row.north_m, 4),
                    "stem_east_m": _round(row.east_m, 4),
                    "n_frames_seen": int(seen_arr[i]) if len(seen_arr) > i else 0,
                },
            }
        )
    cells_path = path.with_name(path.stem + "_cells" + (path.suffix or ".geojson"))
    frames_path = path.with_name(path.stem + "_frames.csv") if frames is not None else None
    header = {
        "kind": "truth",
        "field": field.config.name,
        "field_seed": field.seed,
        "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg, "alt_m": origin.alt_m},
        "canopy_plane_m": field.canopy_plane_m,
        "canopy_height_m": field.config.crop.height_m,
        "row_azimuth_deg": field.config.layout.row_azimuth_deg,
        "cells": cells_path.name,
        "frames": frames_path.name if frames_path else None,
        "truth_texel_m": texel_m,
        **(meta or {}),
    }
    doc = {"type": "FeatureCollection", "tarspot": header, "features": feats}
    with atomic_open(path, "w", overwrite=overwrite) as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    cell_feats = []
    for row in _Rows(cells):
        n0, e0, cm = row.north0_m, row.east0_m, row.cell_m
        ring_n = np.array([n0, n0, n0 + cm, n0 + cm, n0])
        ring_e = np.array([e0, e0 + cm, e0 + cm, e0, e0])  # CCW on the map (east, north)
        la, lo, _ = ned_to_geodetic(ring_n, ring_e, np.zeros(5), origin)
        cell_feats.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[_round(a, 7), _round(b, 7)] for a, b in zip(lo, la)]],
                },
                "properties": {
                    "north0_m": _round(n0, 3),
                    "east0_m": _round(e0, 3),
                    "cell_m": cm,
                    "dry_area_m2": _round(row.dry_area_m2, 5),
                    "dry_frac": _round(row.dry_frac, 7),
                    "n_diseased": int(row.n_diseased),
                },
            }
        )
    cdoc = {
        "type": "FeatureCollection",
        "tarspot": {**header, "kind": "truth_cells"},
        "features": cell_feats,
    }
    with atomic_open(cells_path, "w", overwrite=overwrite) as fh:
        json.dump(cdoc, fh, indent=None, separators=(",", ":"))
        fh.write("\n")
    if frames is not None and frames_path is not None:
        with atomic_open(frames_path, "w", overwrite=overwrite) as fh:
            frames.to_csv(fh, index=False, float_format="%.9f")
    return path, cells_path, frames_path


def _dry_medoids(
    field: Field, plants: pd.DataFrame, texel_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """For each diseased plant a point on its visible dry tissue (deep inside, near the centroid)."""
    n_out = plants["north_m"].to_numpy(dtype=np.float64).copy()
    e_out = plants["east_m"].to_numpy(dtype=np.float64).copy()
    reach = field.config.crop.max_leaf_m + 0.05
    n_px = int(math.ceil(2 * reach / texel_m))
    for k, row in enumerate(_Rows(plants)):
        wn = math.floor((row.north_m - reach) / texel_m) * texel_m
        we = math.floor((row.east_m - reach) / texel_m) * texel_m
        r = field.render_window(wn, we, n_px, n_px, texel_m, labels=True)
        assert r.canopy_class is not None and r.plant_id is not None
        # the point must sit well inside a dry patch, not on a sliver or a rim: among the texels
        # deepest inside the plant's visible dry tissue, the one nearest its centroid
        mask = ((r.plant_id == row.plant_id) & (r.canopy_class == CLASS_DRY)).astype(np.uint8)
        if not mask.any():
            continue
        depth = cv2.distanceTransform(np.pad(mask, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        ys0, xs0 = np.nonzero(mask)
        cy, cx = ys0.mean(), xs0.mean()
        ys, xs = np.nonzero(depth >= 0.8 * depth.max())
        j = int(np.argmin((ys - cy) ** 2 + (xs - cx) ** 2))
        n_out[k] = wn + (ys[j] + 0.5) * texel_m
        e_out[k] = we + (xs[j] + 0.5) * texel_m
    return n_out, e_out
