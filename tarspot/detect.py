"""Masks -> georeferenced detections; detections -> de-duplicated suspects and a severity grid.

Pure computation: arrays, DataFrames and frozen dataclasses in, DataFrames out. The ray-ground
projection is the contracted ``tarspot.geo.project.pixels_to_ground`` (passed explicitly as
``project=`` in tests that build their own camera; imported lazily otherwise).

Frames and units
----------------
Positions are local NED about the flight's origin (``north_m, east_m``); lat/lon come from the
autopilot's own projection (:func:`tarspot.geo.earth.ned_to_geodetic`). The severity grid lives in a
local metric frame rotated by ``azimuth_rad`` (clockwise from north; 0 = cells aligned to north, or
the row/flight direction), anchored at the origin, so cell ``(i, j)`` covers
``i*cell <= along < (i+1)*cell`` and ``j*cell <= across < (j+1)*cell``.

Uncertainty (notes/georef.md §2.5): each detection carries ``sigma_m``, the DRMS horizontal error
from GPS, attitude, altitude, unmodelled canopy height, focal length and time sync at its off-nadir
angle. Clustering links two detections only when their distance is compatible with both sigmas.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from tarspot.geo.earth import Origin, ned_to_geodetic

ProjectFn = Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]
"""``pixels_to_ground(cam, u, v, *, roll_rad, pitch_rad, yaw_rad, height_m) -> (dn, de, valid)``."""

DETECTION_COLUMNS: tuple[str, ...] = (
    "frame_index",
    "t_video_s",
    "t_log_s",
    "blob",
    "area_px",
    "area_m2",
    "dry_frac",
    "score",
    "u_px",
    "v_px",
    "bbox_u0_px",
    "bbox_v0_px",
    "bbox_u1_px",
    "bbox_v1_px",
    "north_m",
    "east_m",
    "lat_deg",
    "lon_deg",
    "off_nadir_rad",
    "gsd_m",
    "sigma_m",
    "sharpness",
)
"""Columns of a detections table (one row per connected component in one frame).

``area_px`` pixels, ``area_m2`` ground area of the blob on the target plane, ``dry_frac`` share of
dry-leaf pixels in a window twice the blob's box (local severity), ``score`` = ``dry_frac`` in 0..1,
``u_px, v_px`` centroid, ``bbox_*`` inclusive-exclusive pixel box, ``north_m, east_m`` local NED,
``off_nadir_rad`` angle of the centroid ray from the vertical, ``gsd_m`` ground sample distance at
the centroid, ``sigma_m`` DRMS position uncertainty, ``sharpness`` the frame's blur ratio (1 = as
sharp as the scene baseline).
"""

SUSPECT_COLUMNS: tuple[str, ...] = (
    "suspect_id",
    "lat_deg",
    "lon_deg",
    "north_m",
    "east_m",
    "sigma_m",
    "spread_m",
    "n_hits",
    "n_frames",
    "n_looks",
    "hit_frac",
    "score_max",
    "score_mean",
    "area_m2_max",
    "dry_m2_per_look",
    "best_frame",
    "best_t_video_s",
    "first_t_log_s",
    "last_t_log_s",
    "status",
)

GRID_COLUMNS: tuple[str, ...] = (
    "cell_i",
    "cell_j",
    "north_m",
    "east_m",
    "lat_deg",
    "lon_deg",
    "observed_m2",
    "dry_m2",
    "dry_frac",
    "observed_frac",
    "n_looks",
    "severity",
    "n_suspects",
)
"""Severity grid columns: cell indices, centre (local NED and WGS 84), area observed summed over
looks (m²), dry-leaf area summed over looks (m²), ``dry_frac = dry_m2 / observed_m2``, the largest
single-look share of the cell seen (0..1), looks (frames seeing ≥ ``min_look_frac`` of the cell),
severity class 0..3 and suspects inside."""


# ---------------------------------------------------------------------------------- poses, budget
@dataclass(frozen=True)
class ViewPose:
    """Where the camera was for one frame, as the detector needs it.

    Attributes
    ----------
    frame_index : int
        Video frame index.
    t_video_s, t_log_s : float
        Frame time on the video clock and on the log clock (s).
    north_m, east_m, down_m : float
        Camera position, local NED about the flight origin (m).
    height_m : float
        Vertical distance from the camera down to the target plane (AGL minus canopy height), m.
    roll_rad, pitch_rad, yaw_rad : float
        Body attitude (ZYX, FRD -> NED).
    speed_m_s, rate_rad_s : float
        Ground speed and body angular rate magnitude (for the sync term of the budget).
    attitude_known : bool
        False when the log had no attitude and nadir was assumed.
    """

    frame_index: int
    t_video_s: float
    t_log_s: float
    north_m: float
    east_m: float
    down_m: float
    height_m: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0
    rate_rad_s: float = 0.0
    attitude_known: bool = True

    @classmethod
    def from_row(
        cls,
        row: Mapping[str, Any],
        *,
        frame_index: int,
        canopy_height_m: float = 0.0,
        attitude_known: bool = True,
    ) -> ViewPose:
        """Build from a ``sync.frame_poses`` row (columns named as in the contract)."""

        def f(name: str, default: float = 0.0) -> float:
            v = row.get(name, default)
            v = float(v) if v is not None else default
            return v if math.isfinite(v) else default

        rate = math.sqrt(f("p_rad_s") ** 2 + f("q_rad_s") ** 2 + f("r_rad_s") ** 2)
        return cls(
            frame_index=int(frame_index),
            t_video_s=f("t_video_s"),
            t_log_s=f("t_log_s"),
            north_m=f("north_m"),
            east_m=f("east_m"),
            down_m=f("down_m"),
            height_m=float(row.get("agl_m", float("nan"))) - canopy_height_m,
            roll_rad=f("roll_rad") if attitude_known else 0.0,
            pitch_rad=f("pitch_rad") if attitude_known else 0.0,
            yaw_rad=f("yaw_rad"),
            speed_m_s=f("speed_m_s"),
            rate_rad_s=rate,
            attitude_known=attitude_known,
        )


@dataclass(frozen=True)
class ErrorBudget:
    """Standard errors feeding the georeferencing error budget (notes/georef.md §2.5).

    ``gps_sigma_m`` is per horizontal axis (a "1.5 m CEP" receiver is ≈1.27 m per axis).
    ``no_attitude_tilt_deg`` / ``no_attitude_yaw_deg`` replace the attitude terms when the log had
    no attitude (nadir assumed). ``sync_sigma_s`` is the camera-log time error.
    """

    gps_sigma_m: float = 1.27
    tilt_sigma_deg: float = 1.0
    yaw_sigma_deg: float = 3.0
    height_sigma_m: float = 1.0
    canopy_sigma_m: float = 0.3
    focal_rel_sigma: float = 0.01
    sync_sigma_s: float = 0.02
    no_attitude_tilt_deg: float = 8.0
    no_attitude_yaw_deg: float = 10.0

    def components(
        self,
        *,
        height_m: np.ndarray | float,
        off_nadir_rad: np.ndarray | float,
        speed_m_s: float = 0.0,
        rate_rad_s: float = 0.0,
        attitude_known: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Radial and tangential 1-σ horizontal errors (m), sync term included in both halves."""
        h = np.asarray(height_m, dtype=np.float64)
        th = np.clip(np.asarray(off_nadir_rad, dtype=np.float64), 0.0, math.radians(85.0))
        tilt = math.radians(self.tilt_sigma_deg if attitude_known else self.no_attitude_tilt_deg)
        yaw = math.radians(self.yaw_sigma_deg if attitude_known else self.no_attitude_yaw_deg)
        tan, cos = np.tan(th), np.cos(th)
        r = h * tan
        g2 = self.gps_sigma_m**2
        sync2 = (speed_m_s * self.sync_sigma_s) ** 2 + (h * rate_rad_s * self.sync_sigma_s) ** 2
        rad2 = (
            g2
            + (h * tilt / cos**2) ** 2
            + (tan * self.height_sigma_m) ** 2
            + (tan * self.canopy_sigma_m) ** 2
            + (r * self.focal_rel_sigma) ** 2
            + sync2 / 2
        )
        tan2 = g2 + (h * tilt / cos) ** 2 + (r * yaw) ** 2 + sync2 / 2
        return np.sqrt(rad2), np.sqrt(tan2)

    def drms_m(self, **kwargs: Any) -> np.ndarray:
        """DRMS horizontal error sqrt(σ_r² + σ_t²) in metres (same keywords as :meth:`components`)."""
        sr, st = self.components(**kwargs)
        return np.sqrt(sr**2 + st**2)


def gps_sigma_for_fix(fix_type: float, default_m: float) -> float:
    """Per-axis GNSS σ for a MAVLink fix type: RTK fixed 0.03 m, RTK float 0.3 m, DGPS 0.7 m."""
    if not math.isfinite(fix_type):
        return default_m
    if fix_type >= 6:
        return 0.03
    if fix_type >= 5:
        return 0.3
    if fix_type >= 4:
        return min(0.7, default_m)
    return default_m


def _default_project() -> ProjectFn:
    from tarspot.geo.project import pixels_to_ground

    return pixels_to_ground


def _integral(mask: np.ndarray) -> np.ndarray:
    """(H+1, W+1) summed-area table of a 0/1 mask (int32 is exact below 2**31 pixels)."""
    import cv2

    return cv2.integral(np.ascontiguousarray(mask, dtype=np.uint8), sdepth=cv2.CV_32S)


def _block_means(m: np.ndarray, step: int, nv: int, nu: int) -> np.ndarray:
    """Mean of the 0/1 mask ``m`` over ``step``-px blocks (the last row/column of blocks may be
    smaller): exact block counts from one summed-area table, divided by the block sizes."""
    H, W = m.shape
    vs = np.minimum(np.arange(nv + 1) * step, H)
    us = np.minimum(np.arange(nu + 1) * step, W)
    ii = _integral(m)[vs][:, us].astype(np.int64)
    sums = ii[1:, 1:] - ii[:-1, 1:] - ii[1:, :-1] + ii[:-1, :-1]
    return sums / (np.diff(vs)[:, None] * np.diff(us)[None, :])


def _as_u8(mask: np.ndarray) -> np.ndarray:
    """A 0/1 mask as contiguous uint8 (a bool array is viewed, not copied)."""
    m = np.ascontiguousarray(mask)
    return m.view(np.uint8) if m.dtype == np.bool_ else np.ascontiguousarray(m, dtype=np.uint8)


def _empty(columns: Sequence[str]) -> pd.DataFrame:
    """A table with no rows and float64 ``columns`` (built only when returned: 0.25-0.8 ms)."""
    return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in columns})


def _components(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(stats, centroids) of the 8-connected components 1..n of a uint8 mask (rows 0..n-1), exactly
    as ``cv2.connectedComponentsWithStats`` gives them for components 1..n.

    Two shortcuts, neither changing a number: labels are 16-bit (OpenCV labels several times
    faster than into 32 bits; more than 65535 components make it raise, then 32 bits), and only
    the rows holding mask pixels are labelled: of each run of empty rows an even number is left
    out, keeping one or two as a separator, so no component joins another and the 2x2 blocks
    OpenCV scans keep their alignment (same label order). A component's rows are contiguous, so
    its top row and its row sum shift by one offset (OpenCV's centroid is its integer pixel sum
    over the area, recovered exactly from the compacted one).
    """
    import cv2

    H = m.shape[0]
    filled = np.flatnonzero(m.any(axis=1))
    src = None
    if 0 < len(filled) < 0.6 * H:
        gap = np.diff(filled) - 1  # empty rows between consecutive filled rows
        keep_empty = np.where(gap % 2 == 1, 1, np.minimum(gap, 2))
        rows = np.zeros(H, bool)
        rows[: filled[0] % 2] = True  # leading empty rows: keep their parity
        rows[filled] = True
        rows[filled[:-1][keep_empty >= 1] + 1] = True
        rows[filled[:-1][keep_empty >= 2] + 2] = True
        src = np.flatnonzero(rows)  # compacted row r is source row src[r]
        m = np.ascontiguousarray(m[src])
    try:
        _, _lab, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8, ltype=cv2.CV_16U)
    except cv2.error:
        _, _lab, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
    stats, cents = stats[1:], cents[1:]
    if src is not None and len(stats):
        top = stats[:, cv2.CC_STAT_TOP]
        off = src[top] - top
        if off.any():
            area = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
            row_sum = np.rint(cents[:, 1] * area).astype(np.int64) + off * area
            cents = cents.copy()
            cents[:, 1] = np.where(off != 0, row_sum / area, cents[:, 1])
            stats = stats.copy()
            stats[:, cv2.CC_STAT_TOP] = src[top]
    return stats, cents


def _box_sum(ii: np.ndarray, v0: Any, u0: Any, v1: Any, u1: Any) -> Any:
    return ii[v1, u1] - ii[v0, u1] - ii[v1, u0] + ii[v0, u0]


# ---------------------------------------------------------------------------------- per frame
def detect_frame(
    mask: np.ndarray,
    pose: ViewPose,
    camera: Any,
    *,
    origin: Origin,
    budget: ErrorBudget | None = None,
    min_area_px: int = 4,
    max_off_nadir_deg: float = 60.0,
    sharpness: float = float("nan"),
    project: ProjectFn | None = None,
) -> pd.DataFrame:
    """Connected components of one frame's dry-leaf mask, georeferenced.

    Parameters
    ----------
    mask : (H, W) bool
        Dry-leaf mask of the frame (already post-processed).
    pose : ViewPose
        Camera pose at the frame time; ``pose.height_m`` must be positive.
    camera : Camera
        Lens model accepted by ``project`` (the contracted :class:`tarspot.geo.camera.Camera`).
    origin : Origin
        Local NED origin and projection used for lat/lon.
    min_area_px : int
        Smaller components are ignored (8-connectivity).
    max_off_nadir_deg : float
        Components seen further than this from the vertical are dropped (canopy-height errors grow
        with tan θ; notes/georef.md §2.5).

    Returns
    -------
    DataFrame with :data:`DETECTION_COLUMNS`, one row per kept component.
    """
    import cv2

    m = _as_u8(mask)
    if not (pose.height_m > 0 and math.isfinite(pose.height_m)) or not m.any():
        return _empty(DETECTION_COLUMNS)
    stats, cents = _components(m)  # component c + 1 in row c
    kept = np.nonzero(stats[:, cv2.CC_STAT_AREA] >= max(int(min_area_px), 1))[0]
    if kept.size == 0:
        return _empty(DETECTION_COLUMNS)
    keep = kept + 1  # OpenCV's label
    st = stats[kept]
    u = cents[kept, 0].astype(np.float64)
    v = cents[kept, 1].astype(np.float64)
    proj = project or _default_project()
    att = {"roll_rad": pose.roll_rad, "pitch_rad": pose.pitch_rad, "yaw_rad": pose.yaw_rad}
    uu = np.concatenate([u, u + 1.0, u])
    vv = np.concatenate([v, v, v + 1.0])
    dn, de, ok = proj(camera, uu, vv, height_m=pose.height_m, **att)
    dn, de, ok = (np.asarray(x) for x in (dn, de, ok))
    k = len(u)
    n0, e0, ok0 = dn[:k], de[:k], ok[:k] & ok[k : 2 * k] & ok[2 * k :]
    # Ground area of one pixel = |det J| with J from one-pixel steps in u and v.
    jun, jue = dn[k : 2 * k] - n0, de[k : 2 * k] - e0
    jvn, jve = dn[2 * k :] - n0, de[2 * k :] - e0
    px_area = np.abs(jun * jve - jue * jvn)
    gsd = np.sqrt(px_area)
    off = np.arctan2(np.hypot(n0, e0), pose.height_m)
    good = ok0 & np.isfinite(n0) & np.isfinite(e0) & (off <= math.radians(max_off_nadir_deg))
    if not good.any():
        return _empty(DETECTION_COLUMNS)
    x0 = st[:, cv2.CC_STAT_LEFT].astype(np.int64)
    y0 = st[:, cv2.CC_STAT_TOP].astype(np.int64)
    w = st[:, cv2.CC_STAT_WIDTH].astype(np.int64)
    h = st[:, cv2.CC_STAT_HEIGHT].astype(np.int64)
    area = st[:, cv2.CC_STAT_AREA].astype(np.int64)
    H, W = m.shape
    wu0, wv0 = np.clip(x0 - w // 2, 0, W), np.clip(y0 - h // 2, 0, H)
    wu1, wv1 = np.clip(x0 + w + w // 2, 0, W), np.clip(y0 + h + h // 2, 0, H)
    win = np.maximum((wu1 - wu0) * (wv1 - wv0), 1)
    if k > 64:  # many blobs: one summed-area table beats many window sums
        dry = _box_sum(_integral(m), wv0, wu0, wv1, wu1) / win
    else:
        dry = np.array(
            [np.count_nonzero(m[b0:b1, a0:a1]) for a0, b0, a1, b1 in zip(wu0, wv0, wu1, wv1)],
            dtype=np.float64,
        ) / win
    budget = budget or ErrorBudget()
    sigma = budget.drms_m(
        height_m=pose.height_m,
        off_nadir_rad=off,
        speed_m_s=pose.speed_m_s,
        rate_rad_s=pose.rate_rad_s,
        attitude_known=pose.attitude_known,
    )
    north = pose.north_m + n0
    east = pose.east_m + e0
    lat, lon, _ = ned_to_geodetic(north, east, np.full(k, pose.down_m + pose.height_m), origin)
    cols: dict[str, Any] = {
        "frame_index": np.full(k, pose.frame_index, dtype=np.int64),
        "t_video_s": pose.t_video_s,
        "t_log_s": pose.t_log_s,
        "blob": keep.astype(np.int64),
        "area_px": area,
        "area_m2": area * px_area,
        "dry_frac": dry,
        "score": dry,
        "u_px": u,
        "v_px": v,
        "bbox_u0_px": x0,
        "bbox_v0_px": y0,
        "bbox_u1_px": x0 + w,
        "bbox_v1_px": y0 + h,
        "north_m": north,
        "east_m": east,
        "lat_deg": lat,
        "lon_deg": lon,
        "off_nadir_rad": off,
        "gsd_m": gsd,
        "sigma_m": sigma,
        "sharpness": float(sharpness),
    }
    # the kept rows only (the table built once: no boolean copy of a full one)
    sel = np.nonzero(good)[0]
    return pd.DataFrame({c: x[sel] if isinstance(x, np.ndarray) else x for c, x in cols.items()})


def frame_footprint(
    pose: ViewPose,
    camera: Any,
    *,
    n_per_edge: int = 20,
    max_range_factor: float = 3.0,
    project: ProjectFn | None = None,
) -> np.ndarray:
    """Ground outline of the frame as (K, 2) absolute ``north_m, east_m`` (closed ring not repeated).

    Rays at or above the horizon, or landing further than ``max_range_factor × height`` from the
    nadir point, are clipped to that range along their azimuth, so Wide lenses at large tilt give a
    bounded polygon. Empty (0, 2) when the height is not positive.
    """
    if not (pose.height_m > 0):
        return np.zeros((0, 2))
    w, h = float(camera.width), float(camera.height)
    t = np.linspace(0.0, 1.0, n_per_edge, endpoint=False)
    u = np.concatenate([t * w, np.full_like(t, w), (1 - t) * w, np.zeros_like(t)])
    v = np.concatenate([np.zeros_like(t), t * h, np.full_like(t, h), (1 - t) * h])
    proj = project or _default_project()
    dn, de, ok = proj(
        camera,
        u,
        v,
        roll_rad=pose.roll_rad,
        pitch_rad=pose.pitch_rad,
        yaw_rad=pose.yaw_rad,
        height_m=pose.height_m,
    )
    dn, de, ok = np.asarray(dn, float), np.asarray(de, float), np.asarray(ok, bool)
    ok &= np.isfinite(dn) & np.isfinite(de)
    if not ok.any():
        return np.zeros((0, 2))
    dn, de = dn[ok], de[ok]
    rng = np.hypot(dn, de)
    cap = max_range_factor * pose.height_m
    s = np.where(rng > cap, cap / np.maximum(rng, 1e-12), 1.0)
    return np.column_stack([pose.north_m + dn * s, pose.east_m + de * s])


# ---------------------------------------------------------------------------------- grid
@dataclass(frozen=True)
class GridSpec:
    """A square-cell grid in local metres, rotated by ``azimuth_rad`` (clockwise from north)."""

    cell_m: float = 5.0
    azimuth_rad: float = 0.0

    def to_grid(self, north_m: np.ndarray, east_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local NED -> (along, across) metres in the grid frame."""
        c, s = math.cos(self.azimuth_rad), math.sin(self.azimuth_rad)
        n, e = np.asarray(north_m, float), np.asarray(east_m, float)
        return n * c + e * s, -n * s + e * c

    def to_ned(self, along_m: np.ndarray, across_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(along, across) grid metres -> local (north_m, east_m)."""
        c, s = math.cos(self.azimuth_rad), math.sin(self.azimuth_rad)
        a, x = np.asarray(along_m, float), np.asarray(across_m, float)
        return a * c - x * s, a * s + x * c

    def cell_of(self, north_m: np.ndarray, east_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, x = self.to_grid(north_m, east_m)
        return np.floor(a / self.cell_m).astype(np.int64), np.floor(x / self.cell_m).astype(np.int64)

    def centres(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell centres as local (north_m, east_m)."""
        return self.to_ned((np.asarray(i) + 0.5) * self.cell_m, (np.asarray(j) + 0.5) * self.cell_m)

    def corners(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """(N, 4, 2) local (north, east) corners per cell, counter-clockwise seen on a map (E-N).

        On a map with east to the right and north up, going along-axis (north for azimuth 0) then
        across (east) is clockwise, so corners are ordered (0,0), (0,1), (1,1), (1,0) in
        (along, across) which is counter-clockwise in (east, north).
        """
        i = np.asarray(i, float)[:, None]
        j = np.asarray(j, float)[:, None]
        da = np.array([0.0, 0.0, 1.0, 1.0])[None, :]
        dx = np.array([0.0, 1.0, 1.0, 0.0])[None, :]
        n, e = self.to_ned((i + da) * self.cell_m, (j + dx) * self.cell_m)
        return np.stack([n, e], axis=-1)


CELL_COLUMNS: tuple[str, ...] = ("frame_index", "cell_i", "cell_j", "observed_m2", "dry_m2")


def frame_cell_coverage(
    mask: np.ndarray,
    pose: ViewPose,
    camera: Any,
    grid: GridSpec,
    *,
    step_px: int | None = None,
    max_range_factor: float = 3.0,
    project: ProjectFn | None = None,
) -> pd.DataFrame:
    """Observed and dry-leaf ground area per grid cell for one frame.

    The image is tiled in ``step_px`` blocks; block corners are projected to the ground, each block's
    ground area is the shoelace area of its four projected corners (exact for any lens up to the
    tiling), and its dry area is that area times the block's dry-pixel share. Blocks are binned by
    the cell of their centre. Returns :data:`CELL_COLUMNS` (frame_index, cell_i, cell_j,
    observed_m2, dry_m2).
    """
    if not (pose.height_m > 0 and math.isfinite(pose.height_m)):
        return _empty(CELL_COLUMNS)
    H, W = mask.shape
    # ~100 blocks across (8 px at 640-800 px wide, 16 px at 1280, 38 px at 4K): the grid needs
    # block areas, not pixel detail
    step = max(int(step_px) if step_px else max(8, W // 100), 1)
    us = np.unique(np.append(np.arange(0, W, step), W))
    vs = np.unique(np.append(np.arange(0, H, step), H))
    uu, vv = np.meshgrid(us.astype(float), vs.astype(float))
    proj = project or _default_project()
    dn, de, ok = proj(
        camera,
        uu.ravel(),
        vv.ravel(),
        roll_rad=pose.roll_rad,
        pitch_rad=pose.pitch_rad,
        yaw_rad=pose.yaw_rad,
        height_m=pose.height_m,
    )
    shape = uu.shape
    dn = np.where(np.asarray(ok, bool), np.asarray(dn, float), np.nan).reshape(shape)
    de = np.where(np.asarray(ok, bool), np.asarray(de, float), np.nan).reshape(shape)
    far = np.hypot(dn, de) > max_range_factor * pose.height_m
    dn[far] = np.nan
    # corners a(00) b(01) c(11) d(10) in (row, col)
    an, ae = dn[:-1, :-1], de[:-1, :-1]
    bn, be = dn[:-1, 1:], de[:-1, 1:]
    cn, ce = dn[1:, 1:], de[1:, 1:]
    qn, qe = dn[1:, :-1], de[1:, :-1]
    area = 0.5 * np.abs((an - cn) * (be - qe) - (bn - qn) * (ae - ce))
    cen_n = pose.north_m + (an + bn + cn + qn) / 4
    cen_e = pose.east_m + (ae + be + ce + qe) / 4
    frac = _block_means(_as_u8(mask), step, len(vs) - 1, len(us) - 1)
    good = np.isfinite(area)
    if not good.any():
        return _empty(CELL_COLUMNS)
    ci, cj = grid.cell_of(cen_n[good], cen_e[good])
    a = area[good]
    d = a * frac[good]
    # one integer key per cell, ordered as (cell_i, cell_j); the sums stay pandas' (compensated,
    # in block order), only the multi-column key handling is skipped
    i0, j0 = ci.min(), cj.min()
    width = cj.max() - j0 + 1
    cells, code = np.unique((ci - i0) * width + (cj - j0), return_inverse=True)
    sums = pd.DataFrame(np.column_stack([a, d])).groupby(code.ravel(), sort=True).sum().to_numpy()
    return pd.DataFrame({
        "frame_index": np.int64(pose.frame_index),
        "cell_i": cells // width + i0,
        "cell_j": cells % width + j0,
        "observed_m2": sums[:, 0],
        "dry_m2": sums[:, 1],
    })


@dataclass(frozen=True)
class SeverityClasses:
    """Dry-leaf area fraction limits for severity classes 1, 2, 3 (class 0 below the first).

    ``background_k`` > 0 makes the class-1 limit adapt to the survey's own colour false-positive
    level: the paper's colour sets also accept sunlit soil and residue between leaves, which gives
    every observed cell a small dry fraction whose level depends on light, soil and GSD (measured
    0.0003-0.0006 in the 4-6 m simulator surveys, 0.0012 in ``sample_data`` at 8 m; docs/analyze.md).
    That background is estimated as the ``background_q`` quantile of the cells' dry fractions (most
    cells of a field are healthy), and class 1 starts at ``max(limits[0], background_k x
    background)``, never above ``limits[1]`` (so a heavily diseased field cannot raise it past class
    2's limit). 0 = fixed limits.
    """

    limits: tuple[float, float, float] = (0.001, 0.01, 0.05)
    background_k: float = 0.0
    background_q: float = 0.4
    min_background_cells: int = 5

    def class1_limit(self, background: float = 0.0) -> float:
        """The effective class-1 limit for a survey whose background dry fraction is given."""
        lo, mid = float(self.limits[0]), float(self.limits[1])
        if self.background_k <= 0 or not math.isfinite(background):
            return lo
        return min(max(lo, self.background_k * float(background)), mid)

    def background(self, frac: np.ndarray) -> float:
        """Background dry fraction of a survey: the ``background_q`` quantile of its cells."""
        f = np.asarray(frac, float)
        f = f[np.isfinite(f)]
        if self.background_k <= 0 or len(f) < self.min_background_cells:
            return 0.0
        return float(np.quantile(f, self.background_q))

    def classify(self, frac: np.ndarray, background: float = 0.0) -> np.ndarray:
        lim = np.array(self.limits, float)
        lim[0] = self.class1_limit(background)
        return np.searchsorted(lim, np.asarray(frac, float), side="right")


def severity_grid(
    cells: pd.DataFrame,
    grid: GridSpec,
    *,
    origin: Origin,
    classes: SeverityClasses | None = None,
    min_look_frac: float = 0.25,
    min_observed_frac: float = 0.2,
    suspects: pd.DataFrame | None = None,
    full_looks_only: bool = False,
) -> pd.DataFrame:
    """Combine per-frame cell contributions (:func:`frame_cell_coverage`) into the severity grid.

    ``dry_frac`` = Σ dry area / Σ observed area over all views of the cell, so a cell seen five
    times is an average of five views, not five times the disease. With ``full_looks_only`` the
    sums run over the cell's looks only (frames that saw at least ``min_look_frac`` of it):
    slivers seen at a frame's border are left out when the cell has at least one look (cells
    without a look keep their slivers). Measured on simulated surveys this removes some
    swath-edge false positives but also loses cells whose dry tissue was seen mostly near frame
    borders (docs/analyze.md), so it is off by default. Cells whose best single look covers less than
    ``min_observed_frac`` of the cell are left out (edges of the swath). Severity classes come
    from ``classes`` (see :class:`SeverityClasses` for the survey-adaptive class-1 limit, whose
    value is stored in ``attrs["class1_limit"]`` of the result). Returns :data:`GRID_COLUMNS`.
    """
    classes = classes or SeverityClasses()
    if len(cells) == 0:
        return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in GRID_COLUMNS})
    cell_area = grid.cell_m**2
    per_look = cells.groupby(["cell_i", "cell_j", "frame_index"], as_index=False)[
        ["observed_m2", "dry_m2"]
    ].sum()
    per_look["look_frac"] = per_look["observed_m2"] / cell_area
    per_look["is_look"] = per_look["look_frac"] >= min_look_frac
    per_look["look_obs"] = per_look["observed_m2"].where(per_look["is_look"], 0.0)
    per_look["look_dry"] = per_look["dry_m2"].where(per_look["is_look"], 0.0)
    g = per_look.groupby(["cell_i", "cell_j"], as_index=False).agg(
        all_obs=("observed_m2", "sum"),
        all_dry=("dry_m2", "sum"),
        look_obs=("look_obs", "sum"),
        look_dry=("look_dry", "sum"),
        observed_frac=("look_frac", "max"),
        n_looks=("is_look", "sum"),
    )
    g = g[g["observed_frac"] >= min_observed_frac].reset_index(drop=True)
    has_look = (g["n_looks"] > 0) if full_looks_only else pd.Series(False, index=g.index)
    g["observed_m2"] = g["look_obs"].where(has_look, g["all_obs"])
    g["dry_m2"] = g["look_dry"].where(has_look, g["all_dry"])
    g["observed_frac"] = g["observed_frac"].clip(upper=1.0)
    g["dry_frac"] = g["dry_m2"] / g["observed_m2"].where(g["observed_m2"] > 0)
    frac = g["dry_frac"].fillna(0.0).to_numpy()
    # background from well-seen cells only: swath-edge cells seen in part of one look are noisy
    bg = classes.background(frac[((g["n_looks"] > 0) & (g["observed_frac"] >= 0.5)).to_numpy()])
    g["severity"] = classes.classify(frac, bg).astype(np.int64)
    n, e = grid.centres(g["cell_i"].to_numpy(), g["cell_j"].to_numpy())
    g["north_m"], g["east_m"] = n, e
    lat, lon, _ = ned_to_geodetic(n, e, np.zeros_like(n), origin)
    g["lat_deg"], g["lon_deg"] = lat, lon
    g["n_looks"] = g["n_looks"].astype(np.int64)
    g["n_suspects"] = np.int64(0)
    if suspects is not None and len(suspects):
        si, sj = grid.cell_of(suspects["north_m"].to_numpy(), suspects["east_m"].to_numpy())
        cnt = pd.DataFrame({"cell_i": si, "cell_j": sj}).value_counts()
        idx = pd.MultiIndex.from_arrays([g["cell_i"], g["cell_j"]])
        g["n_suspects"] = cnt.reindex(idx).fillna(0).to_numpy().astype(np.int64)
    out = g[list(GRID_COLUMNS)].copy()
    out.attrs["background_dry_frac"] = bg
    out.attrs["class1_limit"] = classes.class1_limit(bg)
    return out


def track_azimuth_rad(north_m: np.ndarray, east_m: np.ndarray) -> float:
    """Dominant line direction of a track (clockwise from north, in [0, π)), axial mean.

    Uses doubled angles of successive displacements weighted by length, so back-and-forth lawnmower
    legs reinforce each other. 0 when the track does not move.
    """
    dn = np.diff(np.asarray(north_m, float))
    de = np.diff(np.asarray(east_m, float))
    ok = np.isfinite(dn) & np.isfinite(de)
    dn, de = dn[ok], de[ok]
    length = np.hypot(dn, de)
    if length.sum() <= 0:
        return 0.0
    ang = np.arctan2(de, dn)
    c = np.sum(length * np.cos(2 * ang))
    s = np.sum(length * np.sin(2 * ang))
    return float((0.5 * math.atan2(s, c)) % math.pi)


# ---------------------------------------------------------------------------------- suspects
@dataclass(frozen=True)
class ClusterOptions:
    """How detections are merged into suspects.

    Two detections are linked when their distance is within ``k_sigma`` standard deviations of the
    *relative* error between them, but never beyond ``max_link_m`` (prevents chaining a whole field)
    and always within ``min_link_m``. The relative error keeps the non-GNSS part of both budgets
    (attitude, height, sync...) but only the part of the GNSS error that decorrelated between the
    two detection times: GNSS error is mostly a slowly varying bias (correlation time
    ``gps_corr_s``), so two looks a second apart share it while looks on another pass do not
    (notes/georef.md §3). ``gps_sigma_m`` is the per-axis GNSS σ used in the budget. Suspects seen
    in at least ``min_frames`` frames, in at least ``min_hit_frac`` of the analysed frames that
    looked at them (when looks are known), and with a largest blob of at least ``min_area_m2``
    are ``confirmed``; others ``tentative``. A real dry leaf shows up in most looks and as one
    sizeable blob; colour noise (sunlit soil between leaves) comes as scattered small specks.
    """

    k_sigma: float = 2.45
    max_link_m: float = 2.5
    min_link_m: float = 0.3
    min_frames: int = 2
    min_hit_frac: float = 0.3
    min_area_m2: float = 0.01
    gps_sigma_m: float = 1.27
    gps_corr_s: float = 60.0
    max_extent_m: float = 3.0


def link_radius_m(
    sigma_a: np.ndarray,
    sigma_b: np.ndarray,
    dt_s: np.ndarray,
    options: ClusterOptions,
) -> np.ndarray:
    """Largest distance at which two detections count as the same target (see ClusterOptions)."""
    g2 = 2.0 * options.gps_sigma_m**2  # GNSS share of a DRMS² (both axes)
    ng_a = np.maximum(np.asarray(sigma_a, float) ** 2 - g2, 0.0)
    ng_b = np.maximum(np.asarray(sigma_b, float) ** 2 - g2, 0.0)
    decor = 1.0 - np.exp(-np.abs(np.asarray(dt_s, float)) / max(options.gps_corr_s, 1e-9))
    total = ng_a + ng_b + 2.0 * g2 * decor  # 2-D variance of the difference
    lim = options.k_sigma * np.sqrt(total / 2.0)
    return np.clip(lim, options.min_link_m, options.max_link_m)


def cluster_labels(
    north_m: np.ndarray,
    east_m: np.ndarray,
    sigma_m: np.ndarray,
    options: ClusterOptions,
    t_s: np.ndarray | None = None,
) -> np.ndarray:
    """Cluster id per point: connected components of the uncertainty-aware radius graph.

    Without times every pair is treated as fully decorrelated (absolute sigmas).
    """
    n = len(north_m)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pts = np.column_stack([north_m, east_m])
    a, b = close_pairs(pts, options.max_link_m)
    if len(a):
        d = np.hypot(*(pts[a] - pts[b]).T)
        s = np.asarray(sigma_m, float)
        dt = np.full(len(a), np.inf) if t_s is None else np.asarray(t_s, float)[a] - np.asarray(t_s, float)[b]
        dt = np.where(np.isfinite(dt), dt, np.inf)
        sel = d <= link_radius_m(s[a], s[b], dt, options)
        a, b = a[sel], b[sel]
    labels = component_labels(n, a, b)
    return _split_wide(pts, labels.astype(np.int64), options)


def close_pairs(pts: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(a, b)``, ``a < b``, of the (N, 2) points at most ``radius`` apart (Euclidean).

    Points are binned into ``radius``-sized squares, and each bin is compared with itself and the
    four neighbours ahead of it, so only nearby points are ever paired (no tree; points spread
    over more than 2**30 radii are swept along north instead). Non-finite points pair with nothing. Each pair comes once, in no particular order.
    """
    none = np.zeros(0, dtype=np.int64)
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    idx = np.nonzero(np.isfinite(pts).all(axis=1))[0]
    if len(idx) < 2 or not radius > 0:
        return none, none.copy()
    p = pts[idx]
    pos = np.arange(len(p))
    spans: list[tuple[np.ndarray, np.ndarray]] = []  # (first, end) positions in ``order``, per point
    cell = p / (radius * (1.0 + 1e-9))  # bins a hair wider than the radius: no pair missed by rounding
    cell -= cell.min(axis=0)
    if cell.max() < 2**30:
        ci, cj = np.floor(cell).astype(np.int64).T
        width = int(cj.max()) + 3  # columns -1 .. max+1 never wrap onto another row
        key = ci * width + cj + 1
        order = np.argsort(key, kind="stable")
        sk = key[order]
        for di, dj in ((0, 0), (0, 1), (1, -1), (1, 0), (1, 1)):
            target = sk + di * width + dj
            hi = np.searchsorted(sk, target, side="right")
            spans.append((pos + 1 if di == dj == 0 else np.searchsorted(sk, target, side="left"), hi))
    else:  # spread over more than 2**30 radii: a sweep along north (rounding is monotonic)
        order = np.argsort(p[:, 0], kind="stable")
        sn = p[order, 0]
        spans.append((pos + 1, np.searchsorted(sn, sn + radius, side="right")))
    aa, bb = [], []
    for lo, hi in spans:
        cnt = np.maximum(hi - lo, 0)
        total = int(cnt.sum())
        if total == 0:
            continue
        aa.append(np.repeat(pos, cnt))
        bb.append(np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(total))
    if not aa:
        return none, none.copy()
    ia, ib = order[np.concatenate(aa)], order[np.concatenate(bb)]
    q = p[ia] - p[ib]
    near = np.hypot(q[:, 0], q[:, 1]) <= radius
    return idx[np.minimum(ia, ib)[near]], idx[np.maximum(ia, ib)[near]]


def component_labels(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected-component id of each of ``n`` nodes of the undirected graph with edges ``a``-``b``.

    Components are numbered 0, 1, ... in the order of their lowest node index (node 0's component
    is 0), the numbering of ``scipy.sparse.csgraph.connected_components``. Minimum-label
    propagation with pointer jumping, in numpy.
    """
    lab = np.arange(n, dtype=np.int64)
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    if n == 0:
        return lab
    while len(a):
        m = np.minimum(lab[a], lab[b])
        new = lab.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        while True:  # each label points at a node of its own component: follow to the root
            nxt = new[new]
            if np.array_equal(nxt, new):
                break
            new = nxt
        if np.array_equal(new, lab):
            break
        lab = new
    return np.unique(lab, return_inverse=True)[1].astype(np.int64)


def _split_wide(pts: np.ndarray, labels: np.ndarray, options: ClusterOptions) -> np.ndarray:
    """Cut components wider than ``max_extent_m`` (chained dense detections) into grid bins.

    Single linkage chains dense detections (e.g. a strongly diseased patch, or a colour set
    firing on sunlit leaves) into one field-sized "suspect"; such a component is no plant, so it
    is binned into ``max_link_m`` squares, each its own suspect. The 3 m default keeps a suspect
    merged from several flights within the link limit of each flight's own suspect.
    """
    df = pd.DataFrame({"lab": labels, "n": pts[:, 0], "e": pts[:, 1]})
    g = df.groupby("lab")
    ext = np.hypot(g["n"].max() - g["n"].min(), g["e"].max() - g["e"].min())
    wide = ext[ext > options.max_extent_m].index
    if len(wide) == 0:
        return labels
    m = df["lab"].isin(wide).to_numpy()
    cell = max(options.max_link_m, 1e-3)
    key = pd.DataFrame({
        "lab": labels[m],
        "i": np.floor(pts[m, 0] / cell).astype(np.int64),
        "j": np.floor(pts[m, 1] / cell).astype(np.int64),
    })
    sub = key.groupby(["lab", "i", "j"], sort=False).ngroup().to_numpy()
    out = labels.copy()
    out[m] = labels.max() + 1 + sub
    return out


@dataclass(frozen=True)
class Look:
    """Where one analysed frame could have detected something: its ground footprint (K, 2)
    north/east and the disc of radius ``max_range_m`` about its nadir point (off-nadir cut)."""

    frame_index: int
    footprint_ne: np.ndarray
    nadir_ne: tuple[float, float]
    max_range_m: float


def points_in_polygon(pn: np.ndarray, pe: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Even-odd test of points (north, east) against a (K, 2) north/east ring."""
    pn, pe = np.asarray(pn, float), np.asarray(pe, float)
    rn, re_ = ring[:, 0], ring[:, 1]
    inside = np.zeros(pn.shape, bool)
    j = len(ring) - 1
    for i in range(len(ring)):
        crosses = (re_[i] > pe) != (re_[j] > pe)
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = (rn[j] - rn[i]) * (pe - re_[i]) / (re_[j] - re_[i]) + rn[i]
        inside ^= crosses & (pn < xn)
        j = i
    return inside


def count_looks(north_m: np.ndarray, east_m: np.ndarray, looks: Sequence[Look]) -> np.ndarray:
    """Number of looks whose footprint (and off-nadir disc) contains each point."""
    n = np.asarray(north_m, float)
    e = np.asarray(east_m, float)
    out = np.zeros(n.shape, np.int64)
    for lk in looks:
        if len(lk.footprint_ne) < 3:
            continue
        fp = lk.footprint_ne
        box = (n >= fp[:, 0].min()) & (n <= fp[:, 0].max()) & (e >= fp[:, 1].min()) & (e <= fp[:, 1].max())
        if not box.any():
            continue
        near = np.hypot(n - lk.nadir_ne[0], e - lk.nadir_ne[1]) <= lk.max_range_m
        cand = box & near
        idx = np.nonzero(cand)[0]
        if idx.size:
            out[idx] += points_in_polygon(n[idx], e[idx], fp)
    return out


def view_quality(area_m2: Any, off_nadir_rad: Any, sharpness: Any) -> np.ndarray:
    """How good a view of a blob is for a thumbnail: big, near nadir, sharp (area·cos²θ·sharpness)."""
    s = np.asarray(sharpness, float)
    s = np.where(np.isfinite(s), s, 1.0)
    return np.asarray(area_m2, float) * np.cos(np.asarray(off_nadir_rad, float)) ** 2 * s


def aggregate(
    detections: pd.DataFrame,
    *,
    origin: Origin,
    options: ClusterOptions | None = None,
    looks: Sequence[Look] | None = None,
) -> pd.DataFrame:
    """De-duplicate detections across frames into suspects (:data:`SUSPECT_COLUMNS`).

    Position: inverse-variance weighted mean (w = 1/σ²). ``spread_m``: weighted RMS distance of the
    members from that mean. ``sigma_m`` = sqrt(σ_typ² + spread²) with σ_typ = sqrt(n / Σw): the
    members' errors are mostly a shared GPS bias, so averaging does not shrink them by √n.
    ``best_frame``: the member maximising :func:`view_quality` (area × cos²(off-nadir) × sharpness).
    ``dry_m2_per_look``: the members' blob area summed per frame, averaged over frames. Sorted
    confirmed first, then by ``dry_m2_per_look``; ``suspect_id`` 1..N in that order.
    """
    options = options or ClusterOptions()
    if len(detections) == 0:
        return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in SUSPECT_COLUMNS})
    d = detections.reset_index(drop=True)
    sig = np.maximum(d["sigma_m"].to_numpy(float), 1e-3)
    t = d["t_log_s"].to_numpy(float) if "t_log_s" in d else None
    lab = cluster_labels(d["north_m"].to_numpy(float), d["east_m"].to_numpy(float), sig, options, t)
    w = 1.0 / sig**2
    sharp = d["sharpness"].to_numpy(float) if "sharpness" in d else np.ones(len(d))
    sharp = np.where(np.isfinite(sharp), sharp, 1.0)
    quality = view_quality(d["area_m2"], d["off_nadir_rad"], sharp)
    work = pd.DataFrame(
        {
            "lab": lab,
            "w": w,
            "wn": w * d["north_m"].to_numpy(float),
            "we": w * d["east_m"].to_numpy(float),
            "quality": quality,
        }
    )
    sums = work.groupby("lab")[["w", "wn", "we"]].sum()
    mn = (sums["wn"] / sums["w"]).reindex(lab).to_numpy()
    me = (sums["we"] / sums["w"]).reindex(lab).to_numpy()
    work["wd2"] = w * ((d["north_m"].to_numpy(float) - mn) ** 2 + (d["east_m"].to_numpy(float) - me) ** 2)
    g = pd.concat([d, work[["lab", "w", "wd2", "quality"]]], axis=1).groupby("lab")
    best_idx = g["quality"].idxmax()
    out = pd.DataFrame(
        {
            "north_m": sums["wn"] / sums["w"],
            "east_m": sums["we"] / sums["w"],
            "spread_m": np.sqrt(g["wd2"].sum() / sums["w"]),
            "sigma_typ": np.sqrt(g.size() / sums["w"]),
            "n_hits": g.size(),
            "n_frames": g["frame_index"].nunique(),
            "score_max": g["score"].max(),
            "score_mean": g["score"].mean(),
            "area_m2_max": g["area_m2"].max(),
            "dry_m2_per_look": g["area_m2"].sum() / g["frame_index"].nunique(),
            "best_frame": d.loc[best_idx.to_numpy(), "frame_index"].to_numpy(),
            "best_t_video_s": d.loc[best_idx.to_numpy(), "t_video_s"].to_numpy(),
            "first_t_log_s": g["t_log_s"].min(),
            "last_t_log_s": g["t_log_s"].max(),
        }
    )
    out["sigma_m"] = np.sqrt(out.pop("sigma_typ") ** 2 + out["spread_m"] ** 2)
    if looks:
        nl = count_looks(out["north_m"].to_numpy(float), out["east_m"].to_numpy(float), looks)
        out["n_looks"] = np.maximum(nl, out["n_frames"].to_numpy())
        out["hit_frac"] = out["n_frames"] / out["n_looks"]
    else:
        out["n_looks"] = out["n_frames"]
        out["hit_frac"] = np.nan
    consistent = ~(out["hit_frac"] < options.min_hit_frac)
    big = out["area_m2_max"] >= options.min_area_m2
    ok = (out["n_frames"] >= options.min_frames) & consistent & big
    out["status"] = np.where(ok, "confirmed", "tentative")
    # priority: confirmed first, then by the dry area seen per look (a large, repeatedly seen
    # dry patch before a speck); score_max does not separate dry leaves from soil specks
    out["_c"] = ok.astype(int)
    out = out.sort_values(["_c", "dry_m2_per_look", "score_max"], ascending=False, kind="stable")
    out = out.drop(columns="_c")
    out = out.reset_index(drop=True)
    out["suspect_id"] = np.arange(1, len(out) + 1, dtype=np.int64)
    n = out["north_m"].to_numpy(float)
    lat, lon, _ = ned_to_geodetic(n, out["east_m"].to_numpy(float), np.zeros_like(n), origin)
    out["lat_deg"], out["lon_deg"] = lat, lon
    for c in ("n_hits", "n_frames", "n_looks", "best_frame"):
        out[c] = out[c].astype(np.int64)
    return out[list(SUSPECT_COLUMNS)]


def validate_detections(df: pd.DataFrame) -> pd.DataFrame:
    """Raise ``ValueError`` unless ``df`` has every column of :data:`DETECTION_COLUMNS`."""
    missing = [c for c in DETECTION_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"detections table lacks columns: {', '.join(missing)}")
    return df
