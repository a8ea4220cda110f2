"""``analyze(video, log, options)``: the path-taking tool behind ``tarspot analyze``.

Reads the log and the video, aligns them, samples and sharpness-screens frames, segments every kept
frame in all threshold sets at once, georeferences dry-leaf blobs, aggregates suspects and the
severity grid, assesses flight quality and writes every output atomically into ``out_dir``.

Design: depends on nothing but its arguments (``AnalyzeOptions`` is frozen and picklable, no global
state), so a season of flights can be mapped over Dask. Per-frame results are appended to a
checkpoint in ``out_dir/.tarspot-checkpoint`` so an interrupted run resumes where it stopped; the
checkpoint is keyed by a fingerprint of the inputs and the options that change results, and is
deleted after the outputs are complete. Decoding (plus the cheap blur screen) runs in a worker
thread while the main thread segments and georeferences: PyAV and the LUT gather release the GIL.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import heapq
import json
import logging
import math
import os
import pickle
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot import detect as D
from tarspot import quality as Q
from tarspot.errors import InputError, MissingDataError, NoOverlapError, OutputExistsError
from tarspot.geo.earth import Origin, geodetic_to_ned
from tarspot.progress import ProgressFn

log = logging.getLogger(__name__)

#: Files analyze writes into the output folder (plus ``.prj``/``.csvt`` sidecars of the CSVs).
OUTPUT_FILES: tuple[str, ...] = (
    "suspects.geojson",
    "grid.geojson",
    "track.geojson",
    "footprints.geojson",
    "suspects.csv",
    "detections.csv",
    "frames.csv",
    "quality.json",
    "suspects.kml",
    "report.html",
)
CHECKPOINT_DIR = ".tarspot-checkpoint"
CHECKPOINT_VERSION = 1

#: Options that do not change results (excluded from the checkpoint fingerprint).
_NON_RESULT_FIELDS = frozenset(
    {"out_dir", "overwrite", "resume", "workers", "threads", "report", "keep_checkpoint"}
)


@dataclass(frozen=True)
class AnalyzeOptions:
    """Everything ``analyze`` can be told; the CLI maps flags 1:1 onto these fields.

    Sampling: ``every_s`` / ``distance_m`` / ``overlap`` choose candidate frames (at most one;
    default one candidate every 0.2 s); ``keyframes_only`` decodes only keyframes (None = when
    sampling is at least the keyframe interval). Candidates are screened by sharpness (variance of
    the Laplacian divided by the rolling median over ``blur_window_s``, the per-scene baseline):
    below ``max_blur`` a frame is unusable. Consecutive candidates whose nadir points fall into the
    same ``thin_cell_m`` ground cell are thinned to the sharpest one (None = a quarter of the
    footprint's short side at the median height; 0 = no thinning).

    Colour: ``thresholds`` (``tarspot.color.resolve_sets`` spec, default the paper's four sets),
    ``space`` the set (by colour space or set name) that drives the map. Georeferencing: ``camera``
    (``hero8-linear``, ``hero8-wide`` or a file), ``ground_alt_m`` (AMSL of the ground, else the
    log's relative altitude), ``canopy_height_m`` (target plane above ground), ``gps_sigma_m``
    (None = from the fix type). ``canopy_radius_m``: dry pixels count only within this distance of
    green vegetation (the paper's thresholds also match bare soil and residue; 0 = everywhere). Grid: ``cell_m`` and ``grid_align`` (``north``, ``track`` or an
    azimuth in degrees); ``severity_limits`` the class 1/2/3 dry fractions, ``severity_background_k``
    raises the class-1 limit to that multiple of the survey's background dry fraction
    (:class:`tarspot.detect.SeverityClasses`; 0 = fixed limits); ``full_looks_only`` averages a
    cell's dry share over frames that saw at least a quarter of it (border slivers left out);
    ``grid_min_area_m2``: the grid counts dry pixels only of blobs at least this large on the ground
    (converted to pixels with the frame's nadir GSD), so lone specks of dry-coloured soil or leaf
    highlight do not add to a cell's dry share (detections keep ``min_area_px``). Quality: ``reference`` (``circle:...`` or CSV; None = logged setpoints).
    ``time_range_s``: analyze only this span of the video clock. ``tracking_window_s``: score
    tracking and control effort only in this span of the log clock.

    Execution (results do not depend on these): ``workers`` 2 decodes ahead in a worker thread,
    1 decodes inline. ``threads`` is the CPU thread budget of the run: None = all cores (FFmpeg's,
    OpenCV's and numba's own defaults); N caps FFmpeg's decoder and colour-conversion threads,
    OpenCV's pool, a first-time LUT build and, if something in the process imported numba, its
    parallel kernels called from the run's threads, at N (the decode and sharpness threads of
    ``workers=2`` are extra: they mostly wait on FFmpeg and OpenCV). ``tarspot batch`` runs one
    analysis per single-threaded Dask worker with ``threads=1``.
    """

    out_dir: str | None = None
    overwrite: bool = False
    resume: bool = True
    sync: str = "auto"
    time_offset_s: float | None = None
    every_s: float | None = None
    distance_m: float | None = None
    overlap: float | None = None
    keyframes_only: bool | None = None
    time_range_s: tuple[float, float] | None = None
    max_blur: float = 0.5
    blur_window_s: float = 5.0
    thin_cell_m: float | None = None
    space: str = "lab"
    thresholds: str | None = None
    open_px: int = 1
    min_area_px: int = 4
    camera: str = "hero8-linear"
    ground_alt_m: float | None = None
    canopy_height_m: float = 0.0
    gps_sigma_m: float | None = None
    max_off_nadir_deg: float = 60.0
    canopy_radius_m: float = 0.4
    cell_m: float = 5.0
    grid_align: str = "north"
    severity_limits: tuple[float, float, float] = (0.001, 0.01, 0.05)
    severity_background_k: float = 0.0
    full_looks_only: bool = False
    grid_min_area_m2: float = 0.002
    link_max_m: float = 2.5
    min_frames_confirmed: int = 2
    reference: str | None = None
    tracking_window_s: tuple[float, float] | None = None
    thumbnails: int = 12
    workers: int = 2
    threads: int | None = None
    report: bool = True
    keep_checkpoint: bool = False

    def validated(self) -> AnalyzeOptions:
        """Check ranges; raise :class:`InputError` with the option's CLI name."""
        given = [n for n in ("every_s", "distance_m", "overlap") if getattr(self, n) is not None]
        if len(given) > 1:
            raise InputError("give only one of --every, --distance, --overlap")
        checks = [
            ("every_s", "--every", lambda v: v is None or v > 0),
            ("distance_m", "--distance", lambda v: v is None or v > 0),
            ("overlap", "--overlap", lambda v: v is None or 0 <= v < 1),
            ("max_blur", "--max-blur", lambda v: 0 <= v <= 10),
            ("blur_window_s", "--blur-window", lambda v: v > 0),
            ("thin_cell_m", "--thin-cell", lambda v: v is None or v >= 0),
            ("canopy_height_m", "--canopy-height", lambda v: 0 <= v < 50),
            ("cell_m", "--cell", lambda v: 0.1 <= v <= 1000),
            ("gps_sigma_m", "--gps-sigma", lambda v: v is None or v > 0),
            ("max_off_nadir_deg", "--max-off-nadir", lambda v: 0 < v < 90),
            ("min_area_px", "--min-area", lambda v: v >= 1),
            ("open_px", "--open", lambda v: v >= 0),
            ("thumbnails", "--thumbnails", lambda v: v >= 0),
            ("link_max_m", "--link-max", lambda v: v > 0),
            ("canopy_radius_m", "--canopy-radius", lambda v: 0 <= v <= 10),
            ("severity_background_k", "--severity-background", lambda v: 0 <= v <= 100),
            ("grid_min_area_m2", "--grid-min-area", lambda v: 0 <= v <= 10),
            ("threads", "--threads", lambda v: v is None or (isinstance(v, int) and v >= 1)),
        ]
        for name, flag, ok in checks:
            v = getattr(self, name)
            if not ok(v):
                raise InputError(f"{flag}: value {v!r} is out of range")
        for name, rng in (("--time-range", self.time_range_s), ("--tracking-window", self.tracking_window_s)):
            if rng is not None and not (rng[1] > rng[0]):
                raise InputError(f"{name} {rng[0]:g} {rng[1]:g} is empty")
        limits = tuple(self.severity_limits)
        if len(limits) != 3 or not (0 <= limits[0] < limits[1] < limits[2] <= 1):
            raise InputError("--severity needs three increasing fractions in 0..1")
        grid_azimuth_spec(self.grid_align)
        return self

    def fingerprint_dict(self) -> dict[str, Any]:
        return {
            k: v for k, v in dataclasses.asdict(self).items() if k not in _NON_RESULT_FIELDS
        }


@dataclass(frozen=True)
class AnalyzeResult:
    """What ``analyze`` produced: the folder, the files, a JSON-able summary and the tables."""

    out_dir: Path
    files: tuple[Path, ...]
    summary: dict[str, Any]
    suspects: pd.DataFrame = field(repr=False)
    grid: pd.DataFrame = field(repr=False)
    quality: Q.FlightQuality = field(repr=False)


def grid_azimuth_spec(spec: str) -> float | str:
    """``"north"`` -> 0.0, ``"track"`` -> "track", a number -> radians; InputError otherwise."""
    s = str(spec).strip().lower()
    if s in ("north", "n"):
        return 0.0
    if s in ("track", "rows", "row"):
        return "track"
    try:
        return math.radians(float(s))
    except ValueError:
        raise InputError(f"--grid-align: expected north, track or degrees, got {spec!r}") from None


def default_out_dir(video_path: str | os.PathLike[str]) -> Path:
    """``tarspot-out/<video name without extension>/`` in the current directory."""
    return Path("tarspot-out") / Path(video_path).stem


def _file_id(path: Path) -> dict[str, Any]:
    st = path.stat()
    return {"path": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def fingerprint(video: Path, log_path: Path, options: AnalyzeOptions) -> str:
    doc = {
        "v": CHECKPOINT_VERSION,
        "video": _file_id(video),
        "log": _file_id(log_path),
        "options": options.fingerprint_dict(),
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:24]


# ---------------------------------------------------------------------------------- checkpoint
class Checkpoint:
    """Append-only per-bin records (pickle stream) under ``out_dir/.tarspot-checkpoint``.

    A record that was cut short by a crash is ignored on reading, so at worst the last bin is
    recomputed. The file belongs to one fingerprint; another fingerprint starts afresh.
    """

    def __init__(self, out_dir: Path, key: str) -> None:
        self.dir = out_dir / CHECKPOINT_DIR
        self.path = self.dir / f"{key}.pkl"
        self.key = key
        self._fh: Any = None

    def load(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        out: list[dict[str, Any]] = []
        with open(self.path, "rb") as fh:
            while True:
                try:
                    rec = pickle.load(fh)
                except EOFError:
                    break
                except Exception:  # truncated / damaged tail: keep the good prefix
                    log.info("checkpoint %s: ignoring a damaged tail", self.path)
                    break
                if isinstance(rec, dict) and rec.get("key") == self.key:
                    out.append(rec)
        return out

    def open(self, keep: list[dict[str, Any]]) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        for other in self.dir.glob("*.pkl"):
            if other != self.path:
                other.unlink(missing_ok=True)
        # rewrite the good prefix (drops a damaged tail), then append
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            for rec in keep:
                pickle.dump(rec, fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, self.path)
        self._fh = open(self.path, "ab")

    def append(self, rec: dict[str, Any]) -> None:
        rec = {"key": self.key, **rec}
        pickle.dump(rec, self._fh, protocol=pickle.HIGHEST_PROTOCOL)
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def remove(self) -> None:
        self.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        with contextlib.suppress(OSError):
            self.dir.rmdir()


# ---------------------------------------------------------------------------------- per frame
@dataclass(frozen=True)
class FrameContext:
    """What processing one frame needs besides the image and its pose (picklable)."""

    camera: Any
    origin: Origin
    budget: D.ErrorBudget
    grid: D.GridSpec
    set_names: tuple[str, ...]
    map_set: str
    open_px: int
    min_area_px: int
    max_off_nadir_deg: float
    canopy_radius_m: float = 0.4
    canopy_min_density: float = 0.35
    project: Callable[..., Any] | None = None
    grid_min_area_m2: float = 0.0


def process_frame(
    image: np.ndarray,
    bits: np.ndarray,
    pose: D.ViewPose,
    ctx: FrameContext,
    *,
    sharpness: float = float("nan"),
) -> tuple[dict[str, float], pd.DataFrame, pd.DataFrame, np.ndarray]:
    """Scores per set, detections, cell coverage and footprint of one segmented frame.

    ``bits`` is the segmenter's (H, W) uint8 with bit i set for set ``ctx.set_names[i]``.
    """
    import cv2

    from tarspot.color import frame_scores, postprocess, vegetation_mask

    # Vegetation (the costly part) on a subsampled frame (every 2nd pixel up to 960 px wide,
    # every 4th above): scores are shares of the frame and the plant neighbourhood is a box
    # average over decimetres, so the subsampling loses nothing that matters.
    h_full, w_full = bits.shape
    st = 2 if w_full <= 960 else 4
    small = np.ascontiguousarray(image[::st, ::st])
    veg = vegetation_mask(small)
    # ExG also fires on yellowish dry leaves: "green" for the neighbourhood test excludes them
    green = veg & (bits[::st, ::st] == 0)
    if ctx.canopy_radius_m > 0:
        gsd_small = st * max(pose.height_m, 0.1) / float(getattr(ctx.camera, "fx", 1000.0))
        r = int(np.clip(round(ctx.canopy_radius_m / gsd_small), 1, 60))
        # plant neighbourhood = where green covers >= 35 % of the surrounding box (2r+1)²
        g32 = green.view(np.uint8).astype(np.float32)
        near = cv2.boxFilter(g32, -1, (2 * r + 1, 2 * r + 1)) >= ctx.canopy_min_density
        # ... and green in each of the four quadrants of a 3x wider box, so the (sunlit, dry-
        # coloured) soil strip along a field edge, which has canopy on one side only, fails
        q = 3 * r + 1
        for ax, ay in ((0, 0), (q - 1, 0), (0, q - 1), (q - 1, q - 1)):
            quad = cv2.boxFilter(g32, -1, (q, q), anchor=(ax, ay), borderType=cv2.BORDER_REPLICATE)
            near &= quad >= ctx.canopy_min_density
        # Paper thresholds also match bare soil and residue: keep dry pixels in or beside plants.
        near_full = cv2.resize(near.view(np.uint8), (w_full, h_full), interpolation=cv2.INTER_NEAREST)
        bits = bits & (near_full * np.uint8(0xFF))
    sub_bits = bits[::st, ::st]
    sub_masks = {n: (sub_bits & np.uint8(1 << i)) != 0 for i, n in enumerate(ctx.set_names)}
    raw = frame_scores(sub_masks, vegetation=veg)
    scores = {f"score_{n}": float(raw.get(f"{n}_veg_frac", raw[f"{n}_frac"])) for n in ctx.set_names}
    scores["veg_frac"] = float(np.count_nonzero(veg)) / veg.size
    k = ctx.set_names.index(ctx.map_set)
    # Opening only: detect_frame drops blobs below min_area itself (one labelling pass, not two).
    m = postprocess((bits & np.uint8(1 << k)) != 0, open_px=ctx.open_px, min_area_px=0)
    det = D.detect_frame(
        m,
        pose,
        ctx.camera,
        origin=ctx.origin,
        budget=ctx.budget,
        min_area_px=ctx.min_area_px,
        max_off_nadir_deg=ctx.max_off_nadir_deg,
        sharpness=sharpness,
        project=ctx.project,
    )
    cm = m
    if ctx.grid_min_area_m2 > 0 and pose.height_m > 0:
        # the grid counts dry pixels of blobs at least this large on the ground (nadir GSD)
        gsd = max(pose.height_m, 0.1) / float(getattr(ctx.camera, "fx", 1000.0))
        cm = postprocess(m, open_px=0, min_area_px=int(np.ceil(ctx.grid_min_area_m2 / (gsd * gsd))))
    cells = D.frame_cell_coverage(cm, pose, ctx.camera, ctx.grid, project=ctx.project)
    fp = D.frame_footprint(pose, ctx.camera, project=ctx.project)
    return scores, det, cells, fp


class RayCache:
    """``geo.project.pixels_to_ground`` that keeps the camera rays of pixel sets seen before.

    The severity grid's block corners and the footprint outline are the same pixels in every
    frame, and inverting the lens for them (an iterative undistortion) is the costly part of
    projecting them; only the rotation and the plane change per frame. The same ray, rotation and
    plane code runs as in ``pixels_to_ground``, so results are identical. Picklable (the cache is
    dropped). Use as ``FrameContext.project``.
    """

    def __init__(self, max_entries: int = 8, *, min_points: int = 32) -> None:
        self.max_entries = max_entries
        self.min_points = min_points
        self._rays: dict[tuple[int, int, bytes], tuple[Any, np.ndarray]] = {}
        self._lock = threading.Lock()  # frames are projected on several threads

    def __getstate__(self) -> dict[str, Any]:
        return {"max_entries": self.max_entries, "min_points": self.min_points, "_rays": {}}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def rays(self, cam: Any, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``cam.pixels_to_rays(u, v)``, from the cache when these pixels were asked for before."""
        key = (id(cam), u.size, hashlib.blake2b(u.tobytes() + v.tobytes(), digest_size=16).digest())
        with self._lock:
            hit = self._rays.get(key)
        if hit is None or hit[0] is not cam:
            rays = np.asarray(cam.pixels_to_rays(u, v))
            rays.setflags(write=False)
            with self._lock:
                if len(self._rays) >= self.max_entries:
                    self._rays.pop(next(iter(self._rays)))
                hit = self._rays[key] = (cam, rays)
        return hit[1]

    def __call__(
        self, cam: Any, u: Any, v: Any, *, roll_rad: float, pitch_rad: float, yaw_rad: float,
        height_m: float, max_range_m: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from tarspot.geo.project import R_nc, intersect_plane, pixels_to_ground

        uu = np.asarray(u, dtype=np.float64).ravel()
        vv = np.asarray(v, dtype=np.float64).ravel()
        if uu.size < self.min_points or uu.shape != vv.shape:  # per-blob points: never repeated
            return pixels_to_ground(cam, u, v, roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad,
                                    height_m=height_m, max_range_m=max_range_m)
        d = self.rays(cam, uu, vv) @ R_nc(cam, roll_rad, pitch_rad, yaw_rad).T
        return intersect_plane(d, height_m, max_range_m=max_range_m)


def crop_thumbnail(image: np.ndarray, det_row: Any, *, size: int = 128) -> bytes:
    """JPEG bytes of a square crop around a detection (box plus margin), ``size`` px."""
    import cv2

    h, w = image.shape[:2]
    u0, v0, u1, v1 = (int(det_row[k]) for k in ("bbox_u0_px", "bbox_v0_px", "bbox_u1_px", "bbox_v1_px"))
    side = max(u1 - u0, v1 - v0, 24) * 3
    cu, cv_ = (u0 + u1) // 2, (v0 + v1) // 2
    a0, b0 = max(cu - side // 2, 0), max(cv_ - side // 2, 0)
    a1, b1 = min(a0 + side, w), min(b0 + side, h)
    crop = image[b0:b1, a0:a1]
    if crop.size == 0:
        return b""
    crop = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)
    # outline the blob's box in the thumbnail
    sx, sy = size / max(a1 - a0, 1), size / max(b1 - b0, 1)
    bgr = cv2.cvtColor(crop, cv2.COLOR_RGB2BGR)
    cv2.rectangle(
        bgr,
        (int((u0 - a0) * sx) - 2, int((v0 - b0) * sy) - 2),
        (int((u1 - a0) * sx) + 2, int((v1 - b0) * sy) + 2),
        (0, 0, 255),
        1,
    )
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return bytes(buf) if ok else b""


# ---------------------------------------------------------------------------------- helpers
def _heading_from_track(north: np.ndarray, east: np.ndarray) -> np.ndarray:
    """Course over ground (rad) from successive positions; used as yaw when attitude is missing."""
    dn = np.gradient(north) if len(north) > 1 else np.zeros_like(north)
    de = np.gradient(east) if len(east) > 1 else np.zeros_like(east)
    yaw = np.arctan2(de, dn)
    still = np.hypot(dn, de) < 1e-3
    if still.any() and (~still).any():
        idx = np.where(~still, np.arange(len(yaw)), 0)
        np.maximum.accumulate(idx, out=idx)
        yaw = yaw[idx]
    return np.where(np.isfinite(yaw), yaw, 0.0)


def _map_set_name(sets: Sequence[Any], space: str) -> str:
    s = space.strip().lower()
    for ts in sets:
        if ts.name.lower() == s:
            return str(ts.name)
    for ts in sets:
        if ts.space.lower() == s:
            return str(ts.name)
    if len(sets) == 1:
        return str(sets[0].name)
    names = ", ".join(f"{t.name} ({t.space})" for t in sets)
    raise InputError(f"--space {space!r} matches no threshold set; sets: {names}")


def _check_outputs(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir} is a file, not a folder")
    for parent in out_dir.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"--out {out_dir}: {parent} is a file, not a folder")
            break
    if overwrite:
        return
    existing = [f for f in OUTPUT_FILES if (out_dir / f).exists()]
    if existing:
        raise OutputExistsError(
            f"{out_dir} already holds {', '.join(existing[:3])}"
            f"{' ...' if len(existing) > 3 else ''} (use --overwrite to replace them)"
        )


def _candidate_times(video: Any, flight: Any, alignment: Any, camera: Any, opts: AnalyzeOptions) -> np.ndarray:
    from tarspot.sync import select_frames

    if opts.distance_m is not None or opts.overlap is not None or opts.every_s is not None:
        t = np.asarray(
            select_frames(
                video,
                flight,
                alignment,
                every_s=opts.every_s,
                distance_m=opts.distance_m,
                overlap=opts.overlap,
                camera=camera,
                ground_alt_m=opts.ground_alt_m,
            ),
            float,
        )
    else:
        t = np.asarray(
            select_frames(video, flight, alignment, every_s=0.2, camera=camera,
                          ground_alt_m=opts.ground_alt_m),
            float,
        )
    return _finish_candidates(video, t, opts)


def _guess_candidates(video: Any, opts: AnalyzeOptions) -> np.ndarray | None:
    """The candidate times when the log covers the whole video: known before the log is read.

    Only for time sampling (``--every`` / the default), which depends on the frame times and the
    log's span only. ``analyze`` decodes these while it reads the log, and keeps what was decoded
    only if the real candidate times turn out equal (else it starts over with those).
    """
    if opts.distance_m is not None or opts.overlap is not None:
        return None
    from tarspot.sync import nearest_on_grid

    ft = np.asarray(video.frame_times(), float)
    if len(ft) == 0:
        return None
    return _finish_candidates(video, nearest_on_grid(ft, opts.every_s or 0.2), opts)


def _finish_candidates(video: Any, t: np.ndarray, opts: AnalyzeOptions) -> np.ndarray:
    """Sampled times -> candidates: snapped to keyframes if decoding only those, the time range."""
    if _use_keyframes(video, opts):
        kt = np.asarray(video.keyframe_times(), float)
        if len(kt):
            idx = np.clip(np.searchsorted(kt, t), 0, len(kt) - 1)
            prev = np.clip(idx - 1, 0, len(kt) - 1)
            near = np.where(np.abs(kt[prev] - t) < np.abs(kt[idx] - t), prev, idx)
            t = np.unique(kt[near])
    if opts.time_range_s is not None:
        a, b = opts.time_range_s
        t = t[(t >= a) & (t <= b)]
    return np.unique(t[np.isfinite(t)])


def _use_keyframes(video: Any, opts: AnalyzeOptions) -> bool:
    """Keyframe-only decoding: as asked, or automatically when sampling is at least one GOP."""
    if opts.keyframes_only is not None:
        return bool(opts.keyframes_only)
    gop = getattr(video, "keyframe_interval_s", None)
    return bool(opts.every_s is not None and gop and opts.every_s >= gop)


class _FrameSource:
    """The candidate frames with their sharpness (variance of the Laplacian), in time order.

    ``threaded`` (``workers`` >= 2): a decode thread feeds FFmpeg (which decodes on its own
    threads) and converts the candidates to RGB, a screen thread measures their sharpness, and
    :meth:`get` takes the results in the caller's thread. The sharpness measure is kept out of the
    decode thread so that FFmpeg's frame threads are never starved while it runs. The queues hold
    at most ~64 MB of frames (2..16), so memory does not grow with the video, and the decoder can
    run ahead while the caller segments a kept frame or finishes setting up. Otherwise frames are
    decoded and measured on demand in the caller's thread. :meth:`close` stops the threads.
    """

    def __init__(self, video: Any, times: np.ndarray, keyframes_only: bool, *, threaded: bool,
                 max_bytes: int = 64 << 20) -> None:
        self._video = video
        self._times = times
        self._keyframes_only = bool(keyframes_only)
        self._threaded = threaded
        frame_bytes = max(1, int(getattr(video, "width", 0) or 1) * int(getattr(video, "height", 0) or 1) * 3)
        self._decoded: queue.Queue[Any] = queue.Queue(maxsize=2)
        self._ready: queue.Queue[Any] = queue.Queue(maxsize=int(np.clip(max_bytes // frame_bytes, 2, 16)))
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._inline: Any = None

    def _frames(self) -> Any:
        return self._video.frames(times_s=self._times, keyframes_only=self._keyframes_only)

    def start(self) -> None:
        if not self._threaded:
            self._inline = self._frames()
            return
        for target, name in ((self._decode, "tarspot-decode"), (self._screen, "tarspot-screen")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def _put(self, q: queue.Queue[Any], item: Any) -> bool:
        while not self._stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _decode(self) -> None:
        gen = None
        try:
            gen = self._frames()
            for fr in gen:
                if not self._put(self._decoded, fr):
                    return
            self._put(self._decoded, None)
        except BaseException as e:  # handed to the consumer, raised there
            self._put(self._decoded, e)
        finally:
            if gen is not None and hasattr(gen, "close"):
                gen.close()

    def _screen(self) -> None:
        from tarspot.color.blur import variance_of_laplacian

        try:
            while not self._stop.is_set():
                try:
                    item = self._decoded.get(timeout=0.1)
                except queue.Empty:
                    continue
                if item is None or isinstance(item, BaseException):
                    self._put(self._ready, item)
                    return
                if not self._put(self._ready, (item, variance_of_laplacian(item.image))):
                    return
        except BaseException as e:
            self._put(self._ready, e)

    def get(self) -> tuple[Any, float] | None:
        """The next ``(frame, varlap)``, or None at the end; re-raises a decoding error."""
        if not self._threaded:
            from tarspot.color.blur import variance_of_laplacian

            try:
                fr = next(self._inline)
            except StopIteration:
                return None
            return fr, variance_of_laplacian(fr.image)
        item = self._ready.get()
        if isinstance(item, BaseException):
            raise item
        return item  # type: ignore[no-any-return]

    def close(self) -> None:
        self._stop.set()
        deadline = time.monotonic() + 10.0
        for t in self._threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
        self._threads = []
        if self._inline is not None:
            self._inline.close()
            self._inline = None


# ---------------------------------------------------------------------------------- threads
_budget_lock = threading.Lock()
_active_budgets: list[int] = []  # thread budgets of the analyze runs active in this process
_cv2_threads_before: int | None = None


class _ThreadBudget:
    """Cap OpenCV's pool and numba's parallel kernels at ``n`` threads for one analyze run.

    OpenCV's thread count is process-wide: while runs with budgets are active the smallest budget
    applies, and the value found before the first of them is restored after the last. numba's
    count is per calling thread: :meth:`cap_numba` sets it in the thread that runs the kernels
    (after numba was imported there, so nothing is imported early) and ``__exit__`` restores it.
    ``n=None`` changes nothing.
    """

    def __init__(self, n: int | None) -> None:
        self.n = n
        self._numba_before: int | None = None

    def __enter__(self) -> _ThreadBudget:
        global _cv2_threads_before
        if self.n is None:
            return self
        import cv2

        with _budget_lock:
            if not _active_budgets:
                _cv2_threads_before = int(cv2.getNumThreads())
            _active_budgets.append(self.n)
            cv2.setNumThreads(min(_active_budgets))
        return self

    def cap_numba(self, *, restore_on_exit: bool = True) -> None:
        """Limit numba's parallel kernels called from this thread (numba already imported).

        ``restore_on_exit``: this is the thread that leaves the ``with`` block (a helper thread
        that ends before passes False).
        """
        nb = sys.modules.get("numba")
        if self.n is None or nb is None:
            return
        try:
            before = int(nb.get_num_threads())
            nb.set_num_threads(max(1, min(self.n, int(nb.config.NUMBA_NUM_THREADS))))
        except Exception as e:  # a threading layer that refuses: run with its default
            log.debug("numba.set_num_threads(%s) failed: %s", self.n, e)
            return
        if restore_on_exit and self._numba_before is None:
            self._numba_before = before

    def __exit__(self, *exc: object) -> None:
        if self.n is None:
            return
        nb = sys.modules.get("numba")
        if nb is not None and self._numba_before is not None:
            with contextlib.suppress(Exception):
                nb.set_num_threads(self._numba_before)
        import cv2

        with _budget_lock:
            with contextlib.suppress(ValueError):
                _active_budgets.remove(self.n)
            if _active_budgets:
                cv2.setNumThreads(min(_active_budgets))
            elif _cv2_threads_before is not None:
                cv2.setNumThreads(_cv2_threads_before)


# ---------------------------------------------------------------------------------- analyze
def analyze(
    video_path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    log_path: str | os.PathLike[str],
    options: AnalyzeOptions | None = None,
    *,
    progress: ProgressFn | None = None,
) -> AnalyzeResult:
    """Analyze one survey flight; see the module docstring and ``docs/analyze.md``.

    Raises
    ------
    OutputExistsError
        Outputs exist in the folder and ``options.overwrite`` is False.
    NoOverlapError
        Video and log do not overlap in time (message gives both spans).
    MissingDataError
        The log has no usable position / height above ground.
    """
    t_start = time.monotonic()
    opts = (options or AnalyzeOptions()).validated()
    with _ThreadBudget(opts.threads) as tb:
        return _analyze(video_path, log_path, opts, progress=progress, thread_budget=tb, t_start=t_start)


def _analyze(
    video_path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    log_path: str | os.PathLike[str],
    opts: AnalyzeOptions,
    *,
    progress: ProgressFn | None,
    thread_budget: _ThreadBudget,
    t_start: float,
) -> AnalyzeResult:
    vids = [Path(video_path)] if isinstance(video_path, (str, os.PathLike)) else [Path(p) for p in video_path]
    vpath = vids[0]
    lpath = Path(log_path)
    for p in (*vids, lpath):
        if not p.exists():
            raise InputError(f"{p}: no such file")
    out_dir = Path(opts.out_dir) if opts.out_dir else default_out_dir(vpath)
    _check_outputs(out_dir, opts.overwrite)

    from tarspot.color import LutSegmenter, resolve_sets
    from tarspot.geo.camera import Camera
    from tarspot.logs import read_flight
    from tarspot.sync import align, frame_poses
    from tarspot.video.reader import open_video

    warnings: list[str] = []
    sets = resolve_sets(opts.thresholds)
    map_set = _map_set_name(sets, opts.space)
    # Load (or, the first time, build) the 16 MB table while the log is read and aligned. The
    # gather is numpy's: numba's parallel kernel is ~1 ms faster per 720p frame, but importing
    # numba and loading its cached kernel costs ~0.4-0.7 s of start-up, mostly under the GIL that
    # start-up needs too, i.e. more than the kernel saves on a survey below ~10 minutes.
    seg_box: dict[str, Any] = {}

    def _warm() -> None:
        try:
            sg = LutSegmenter(sets, workers=opts.threads, kernel="numpy")
            seg_box["seg"] = sg
        except BaseException as e:  # re-raised in the main thread
            seg_box["error"] = e

    warm = threading.Thread(target=_warm, daemon=True)
    warm.start()
    video = open_video(vids[0] if len(vids) == 1 else vids, threads=opts.threads)
    key = fingerprint(vpath, lpath, opts)
    ckpt = Checkpoint(out_dir, key)
    records = ckpt.load() if opts.resume else []
    start_pos = max((r["pos_end"] for r in records), default=0)
    keyframes = _use_keyframes(video, opts)
    threaded = opts.workers >= 2
    # The decoder runs while the log is read and everything is set up (and, with its queue, while
    # a kept frame is processed). With time sampling the candidates are guessed from the video
    # alone (the log usually covers it all) and decoding starts at once; a wrong guess is thrown
    # away once the real candidates are known. Everything below closes the decoder on the way out.
    guess = _guess_candidates(video, opts) if threaded and start_pos == 0 else None
    errors0 = int(getattr(video, "decode_errors", 0))
    source: _FrameSource | None = None
    if guess is not None and len(guess):
        source = _FrameSource(video, guess, keyframes, threaded=True)
        source.start()
    try:
        flight = read_flight(lpath)
        reference = Q.parse_reference(opts.reference) if opts.reference else None
        alignment = align(video, flight, method=opts.sync, time_offset_s=opts.time_offset_s)
        camera = Camera.load(opts.camera, width=video.width, height=video.height)

        cand = _candidate_times(video, flight, alignment, camera, opts)
        if len(cand) == 0:
            raise NoOverlapError("no video frame falls inside the analyzed time range")
        if source is not None and not (guess is not None and np.array_equal(cand, guess)):
            source.close()
            video.decode_errors = errors0  # what it counted is decoded again
            source = None
            log.debug("candidate guess did not hold: decoding restarts")
        if source is None:
            source = _FrameSource(video, cand[start_pos:], keyframes, threaded=threaded)
            source.start()
        poses = frame_poses(flight, alignment, cand, ground_alt_m=opts.ground_alt_m)
        attitude_known = flight.has("attitude") and bool(np.isfinite(poses["roll_rad"].to_numpy(float)).any())
        if not attitude_known:
            msg = "log has no attitude: assuming a nadir camera, heading from the track, larger uncertainty"
            log.warning(msg)
            warnings.append(msg)
            poses = poses.assign(
                yaw_rad=_heading_from_track(poses["north_m"].to_numpy(float), poses["east_m"].to_numpy(float))
            )
        origin = flight.origin
        if origin is None:
            lat0, lon0 = poses["lat_deg"].dropna(), poses["lon_deg"].dropna()
            if lat0.empty:
                raise MissingDataError("log has neither an EKF origin nor global positions")
            origin = Origin(float(lat0.iloc[0]), float(lon0.iloc[0]), 0.0, "wgs84")
            n, e, _ = geodetic_to_ned(poses["lat_deg"], poses["lon_deg"], 0.0, origin)
            poses = poses.assign(north_m=n, east_m=e)
            warnings.append("log has no EKF origin: local frame anchored at the first global position")
        agl = poses["agl_m"].to_numpy(float) - opts.canopy_height_m
        if not np.isfinite(agl).any() or np.nanmax(agl) <= 0:
            raise MissingDataError(
                "no height above ground for the video frames (the log has no relative altitude): "
                "give --ground-alt (ground altitude AMSL)"
            )

        # error budget
        gps_sigma = opts.gps_sigma_m
        if gps_sigma is None:
            fix = pd.to_numeric(flight.gps["fix_type"], errors="coerce") if len(flight.gps) else pd.Series([])
            med = float(np.nanmedian(fix)) if len(fix) and np.isfinite(fix).any() else float("nan")
            gps_sigma = D.gps_sigma_for_fix(med, 1.27)
        res = float(getattr(alignment, "residual_s", float("nan")))
        budget = D.ErrorBudget(
            gps_sigma_m=gps_sigma,
            canopy_sigma_m=max(0.3, 0.2 * opts.canopy_height_m),
            sync_sigma_s=res if math.isfinite(res) and res > 0 else 0.05,
        )
        az_spec = grid_azimuth_spec(opts.grid_align)
        azimuth = (
            D.track_azimuth_rad(poses["north_m"].to_numpy(float), poses["east_m"].to_numpy(float))
            if az_spec == "track"
            else float(az_spec)
        )
        grid = D.GridSpec(cell_m=opts.cell_m, azimuth_rad=azimuth)
        ctx = FrameContext(
            camera=camera,
            origin=origin,
            budget=budget,
            grid=grid,
            set_names=tuple(s.name for s in sets),
            map_set=map_set,
            open_px=opts.open_px,
            min_area_px=opts.min_area_px,
            max_off_nadir_deg=opts.max_off_nadir_deg,
            canopy_radius_m=opts.canopy_radius_m,
            grid_min_area_m2=opts.grid_min_area_m2,
            project=RayCache(),
        )
        thin = opts.thin_cell_m
        if thin is None:
            from tarspot.geo.project import footprint

            h_med = float(np.nanmedian(agl[agl > 0])) if (agl > 0).any() else 10.0
            fp0 = footprint(camera, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, height_m=h_med)
            ext = np.ptp(np.asarray(fp0, float), axis=0)
            thin = 0.25 * float(np.min(ext)) if np.all(np.isfinite(ext)) else 0.0
        warm.join()
        if "error" in seg_box:
            raise seg_box["error"]
        seg = seg_box["seg"]
        thread_budget.cap_numba()  # the frames' LUT gathers run in this thread

        if records:
            log.info("resuming from checkpoint: %d candidate frames already done", start_pos)
        ckpt.open(records)

        thumbs: list[tuple[float, int, int, bytes]] = []  # min-heap of (quality, frame, blob, jpeg)
        for r in records:
            for item in r.get("thumbs", ()):
                _push_thumb(thumbs, item, opts.thumbnails * 4)
        window = max(3, int(round(opts.blur_window_s / max(np.median(np.diff(cand)) if len(cand) > 1 else 1.0, 1e-3))))
        baseline: deque[float] = deque((r_["blur_varlap"] for r in records for r_ in r["frames"]), maxlen=window)

        total = len(cand)
        done = start_pos
        if progress:
            progress(done, total, "frames")
        # one dict per candidate, built once (a DataFrame row lookup per frame costs more)
        pose_rows = [{str(k): v for k, v in r.items()} for r in poses.assign(_t=cand).to_dict("records")]
        pose_idx = {float(t): i for i, t in enumerate(cand)}
        bin_state: dict[str, Any] = {"key": None, "best": None, "rows": [], "pos": start_pos}

        def pose_row(t: float) -> tuple[int, dict[str, Any]]:
            i = pose_idx.get(float(t))
            if i is None:
                i = int(np.argmin(np.abs(cand - t)))
            return i, dict(pose_rows[i])

        # Kept frames are segmented on two threads (most of it is OpenCV and numpy, which release
        # the GIL): with keyframe-only decoding, or while the decoder waits on a full queue, the
        # segmentation is the critical path and one core would idle. Bins are checkpointed in
        # order; an interrupted run keeps only those, so a resume recomputes the rest.
        n_seg = 2 if threaded and (opts.threads is None or opts.threads >= 2) and (os.cpu_count() or 1) >= 2 else 0
        pool = ThreadPoolExecutor(max_workers=n_seg, thread_name_prefix="tarspot-segment") if n_seg else None
        pending: deque[tuple[dict[str, Any], dict[str, Any], Any]] = deque()

        def segment(image: np.ndarray, pose: Any, ratio: float) -> tuple[Any, ...]:
            scores, det, cells, fp = process_frame(image, seg.bits(image), pose, ctx, sharpness=ratio)
            crops = []
            if len(det) and opts.thumbnails:
                qual = D.view_quality(det["area_m2"], det["off_nadir_rad"], np.full(len(det), ratio))
                for k in np.argsort(-qual)[:3]:
                    crops.append((float(qual[k]), int(det["frame_index"].iloc[k]), int(det["blob"].iloc[k]),
                                  crop_thumbnail(image, det.iloc[k])))
            return scores, det, cells, fp, crops

        def complete(rec: dict[str, Any], row: dict[str, Any], result: tuple[Any, ...]) -> None:
            scores, det, cells, fp, crops = result
            row.update(scores)
            row["status"] = "kept"
            row["n_detections"] = len(det)
            rec.update(det=det, cells=cells, footprint=fp)
            for item in crops:
                rec["thumbs"].append(item)
                _push_thumb(thumbs, item, opts.thumbnails * 4)

        def drain(in_flight: int) -> None:
            """Checkpoint finished bins in order; wait while more than ``in_flight`` are pending."""
            while pending and (len(pending) > in_flight or pending[0][2] is None or pending[0][2].done()):
                rec, row, fut = pending.popleft()
                if fut is not None:
                    complete(rec, row, fut.result())
                ckpt.append(rec)
                records.append(rec)

        def finish_bin() -> None:
            best = bin_state["best"]
            rows: list[dict[str, Any]] = bin_state["rows"]
            if best is None:
                return
            fr, pose, ratio, row = best
            rec: dict[str, Any] = {"pos_end": bin_state["pos"], "frames": rows, "det": None, "cells": None,
                                   "footprint": None, "thumbs": []}
            fut = None
            if row["usable"]:
                if pool is None:
                    complete(rec, row, segment(fr.image, pose, ratio))
                else:
                    fut = pool.submit(segment, fr.image, pose, ratio)
            pending.append((rec, row, fut))
            drain(2 * n_seg)
            bin_state.update(key=None, best=None, rows=[])

        interrupted = True
        try:
            pos = start_pos
            while True:
                item = source.get()
                if item is None:
                    break
                fr, varlap = item
                i, prow = pose_row(fr.t_s)
                baseline.append(varlap)
                base = float(np.median(baseline)) if baseline else float("nan")
                ratio = varlap / base if base > 0 else float("nan")
                h = float(prow.get("agl_m", float("nan"))) - opts.canopy_height_m
                has_pose = math.isfinite(h) and h > 0 and math.isfinite(float(prow.get("north_m", float("nan"))))
                usable = bool(has_pose and (not math.isfinite(ratio) or ratio >= opts.max_blur))
                row = _frame_row(fr, prow, varlap, ratio, usable, has_pose, ctx.set_names)
                pose = D.ViewPose.from_row(prow, frame_index=fr.index, canopy_height_m=opts.canopy_height_m,
                                           attitude_known=attitude_known) if has_pose else None
                if thin and thin > 0 and has_pose:
                    ci, cj = D.GridSpec(cell_m=thin).cell_of(np.array([pose.north_m]), np.array([pose.east_m]))  # type: ignore[union-attr]
                    bkey: Any = (int(ci[0]), int(cj[0]))
                else:
                    bkey = ("frame", fr.index)
                if bin_state["key"] is not None and bkey != bin_state["key"]:
                    finish_bin()
                pos = max(pos, i + 1)
                bin_state["pos"] = pos
                bin_state["key"] = bkey
                bin_state["rows"].append(row)
                best = bin_state["best"]
                if usable and (best is None or not best[3]["usable"] or varlap > best[3]["blur_varlap"]):
                    if best is not None and best[3]["usable"]:
                        best[3]["status"] = "thinned"
                    bin_state["best"] = (fr, pose, ratio, row)
                elif best is None:
                    bin_state["best"] = (fr, pose, ratio, row)
                else:
                    row["status"] = "thinned" if usable else row["status"]
                done = pos
                if progress:
                    progress(done, total, "frames")
            finish_bin()
            drain(0)
            interrupted = False
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
            source.close()
            ckpt.close()
            if interrupted:
                log.info("interrupted: %d candidate frames checkpointed", bin_state["pos"])

        failed = int(getattr(video, "decode_errors", 0))
        result = _finish(
            records=records,
            thumbs=thumbs,
            flight=flight,
            video=video,
            alignment=alignment,
            reference=reference,
            origin=origin,
            grid=grid,
            ctx=ctx,
            opts=opts,
            out_dir=out_dir,
            vpath=vpath,
            lpath=lpath,
            warnings=warnings,
            frames_failed=failed,
            attitude_known=attitude_known,
            elapsed_s=time.monotonic() - t_start,
        )
        if opts.keep_checkpoint:  # e.g. a batch segment whose per-frame records a merge reads
            ckpt.close()
        else:
            ckpt.remove()
        return result
    finally:
        if source is not None:
            source.close()


def _push_thumb(heap: list[Any], item: tuple[float, int, int, bytes], cap: int) -> None:
    if cap <= 0 or not item[3]:
        return
    if len(heap) < cap:
        heapq.heappush(heap, item)
    elif item[0] > heap[0][0]:
        heapq.heapreplace(heap, item)


def _frame_row(
    fr: Any, prow: dict[str, Any], varlap: float, ratio: float, usable: bool, has_pose: bool,
    set_names: Sequence[str],
) -> dict[str, Any]:
    rate = math.sqrt(sum(float(prow.get(k, 0.0) or 0.0) ** 2 for k in ("p_rad_s", "q_rad_s", "r_rad_s")))
    row: dict[str, Any] = {
        "frame_index": int(fr.index),
        "t_video_s": float(fr.t_s),
        "t_log_s": float(prow.get("t_log_s", float("nan"))),
        "keyframe": bool(fr.keyframe),
    }
    for k in ("lat_deg", "lon_deg", "north_m", "east_m", "down_m", "agl_m", "roll_rad", "pitch_rad",
              "yaw_rad", "speed_m_s", "dt_nearest_s"):
        row[k] = float(prow.get(k, float("nan")))
    row.update(
        rate_rad_s=rate,
        blur_varlap=float(varlap),
        blur_ratio=float(ratio),
        usable=usable,
        status="no_pose" if not has_pose else ("usable" if usable else "blurred"),
        n_detections=0,
        veg_frac=float("nan"),
    )
    for n in set_names:
        row[f"score_{n}"] = float("nan")
    return row


def _finish(
    *,
    records: list[dict[str, Any]],
    thumbs: list[tuple[float, int, int, bytes]],
    flight: Any,
    video: Any,
    alignment: Any,
    reference: Q.Reference | None,
    origin: Origin,
    grid: D.GridSpec,
    ctx: FrameContext,
    opts: AnalyzeOptions,
    out_dir: Path,
    vpath: Path,
    lpath: Path,
    warnings: list[str],
    frames_failed: int,
    attitude_known: bool,
    elapsed_s: float,
) -> AnalyzeResult:
    from tarspot import export as X

    frames = pd.DataFrame([row for r in records for row in r["frames"]])
    if len(frames):
        frames = frames.sort_values("t_video_s", kind="stable").reset_index(drop=True)
        if "usable" in frames and not frames["usable"].any():
            msg = (
                f"no usable frame: all {len(frames)} sampled frames are below --max-blur "
                f"{opts.max_blur:g} x the rolling sharpness baseline or have no pose; the map is empty"
            )
            log.warning(msg)
            warnings.append(msg)
    dets = [r["det"] for r in records if r["det"] is not None and len(r["det"])]
    detections = (
        pd.concat(dets, ignore_index=True)
        if dets
        else pd.DataFrame({c: pd.Series(dtype=np.float64) for c in D.DETECTION_COLUMNS})
    )
    detections["utc"] = _utc_strings(detections["t_log_s"].to_numpy(float), flight.utc_offset_s)
    cells = [r["cells"] for r in records if r["cells"] is not None and len(r["cells"])]
    cell_df = pd.concat(cells, ignore_index=True) if cells else pd.DataFrame(columns=list(D.CELL_COLUMNS))
    footprints = [(r["frames"], r["footprint"]) for r in records if r["footprint"] is not None and len(r["footprint"]) >= 3]

    looks = []
    for r in records:
        if r["footprint"] is None or len(r["footprint"]) < 3:
            continue
        kept = next((row for row in r["frames"] if row.get("status") == "kept"), None)
        if kept is None:
            continue
        h = float(kept["agl_m"]) - opts.canopy_height_m
        looks.append(D.Look(int(kept["frame_index"]), r["footprint"], (float(kept["north_m"]), float(kept["east_m"])),
                            h * math.tan(math.radians(opts.max_off_nadir_deg))))
    suspects = D.aggregate(
        detections,
        looks=looks,
        origin=origin,
        options=D.ClusterOptions(max_link_m=opts.link_max_m, min_frames=opts.min_frames_confirmed,
                                 gps_sigma_m=ctx.budget.gps_sigma_m),
    )
    suspects["first_seen_utc"] = _utc_strings(suspects["first_t_log_s"].to_numpy(float), flight.utc_offset_s)
    sev = D.SeverityClasses(tuple(opts.severity_limits),  # type: ignore[arg-type]
                            background_k=opts.severity_background_k)
    grid_df = D.severity_grid(cell_df, grid, origin=origin, classes=sev, suspects=suspects,
                              full_looks_only=opts.full_looks_only)
    fq = Q.assess(
        flight,
        reference=reference,
        frames=frames if len(frames) else None,
        footprints=[fp for _, fp in footprints],
        alignment=alignment,
        frames_failed=frames_failed,
        max_blur=opts.max_blur,
        t_range_s=opts.tracking_window_s,
    )

    # ---------------------------------------------------------------- write
    out_dir.mkdir(parents=True, exist_ok=True)
    ow = True  # existence was checked before any work; stale files from an interrupted run go
    files: list[Path] = []
    files.append(
        X.points_geojson(suspects, out_dir / "suspects.geojson", id_col="suspect_id", overwrite=ow, name="suspects")
    )
    rings = []
    if len(grid_df):
        corners = grid.corners(grid_df["cell_i"].to_numpy(), grid_df["cell_j"].to_numpy())
        rings = _rings_ll([np.asarray(c, float) for c in corners], origin)
    gprops = grid_df.drop(columns=["lat_deg", "lon_deg"]).assign(
        cell_m=grid.cell_m, azimuth_deg=math.degrees(grid.azimuth_rad),
        centre_lat_deg=grid_df["lat_deg"], centre_lon_deg=grid_df["lon_deg"],
    )
    gprops.insert(0, "cell_id", [f"{i}_{j}" for i, j in zip(grid_df["cell_i"], grid_df["cell_j"])])
    files.append(X.polygons_geojson(rings, gprops, out_dir / "grid.geojson", id_col="cell_id", overwrite=ow, name="grid"))
    pos = flight.position
    if len(pos) >= 2:
        step = max(1, len(pos) // 5000)
        tl = _to_ll(pos["north_m"].to_numpy(float)[::step], pos["east_m"].to_numpy(float)[::step], origin)
        track_lat, track_lon = tl[0], tl[1]
    else:
        track_lat = frames["lat_deg"].to_numpy(float) if len(frames) else np.zeros(0)
        track_lon = frames["lon_deg"].to_numpy(float) if len(frames) else np.zeros(0)
    files.append(
        X.track_geojson(track_lon, track_lat, out_dir / "track.geojson", overwrite=ow,
                        properties={"source": str(lpath.name), "duration_s": fq.duration_s,
                                    "distance_m": fq.distance_m})
    )
    fp_rings, fp_props = _rings_ll([np.asarray(fp, float) for _, fp in footprints], origin), []
    for rows, _fp in footprints:
        kept = next((r for r in rows if r.get("status") == "kept"), rows[-1])
        fp_props.append({"frame_index": kept["frame_index"], "t_video_s": kept["t_video_s"],
                         "blur_ratio": kept["blur_ratio"], "n_detections": kept["n_detections"],
                         f"score_{ctx.map_set}": kept.get(f"score_{ctx.map_set}")})
    files.append(X.polygons_geojson(fp_rings, pd.DataFrame(fp_props), out_dir / "footprints.geojson",
                                    id_col="frame_index" if fp_props else None, overwrite=ow, name="footprints"))
    files.append(X.points_csv(suspects, out_dir / "suspects.csv", overwrite=ow))
    files.append(X.points_csv(detections, out_dir / "detections.csv", overwrite=ow))
    files.append(X.table_csv(frames, out_dir / "frames.csv", overwrite=ow))
    files.append(
        X.suspects_kml(suspects, out_dir / "suspects.kml", name=f"tarspot: {vpath.name}",
                       description=f"log {lpath.name}; map set {ctx.map_set}", overwrite=ow)
    )
    summary = _summary(
        suspects=suspects, grid_df=grid_df, fq=fq, frames=frames, detections=detections, out_dir=out_dir,
        opts=opts, ctx=ctx, alignment=alignment, warnings=warnings, flight=flight, video=video,
        attitude_known=attitude_known, elapsed_s=elapsed_s, vpath=vpath, lpath=lpath,
    )
    qdoc = {"summary": summary, "quality": fq.to_dict(), "tables": Q.quality_tables(fq),
            "flight": flight.summary(), "options": dataclasses.asdict(opts)}
    files.append(X.write_json(qdoc, out_dir / "quality.json", overwrite=ow))
    if opts.report:
        from tarspot.report import write_report

        best = sorted(thumbs, reverse=True)
        thumb_map = {(f, b): jpg for _, f, b, jpg in best}
        files.append(
            write_report(
                out_dir / "report.html",
                summary=summary,
                quality=fq,
                suspects=suspects,
                detections=detections,
                grid_df=grid_df,
                grid=grid,
                origin=origin,
                frames=frames,
                footprints=[fp for _, fp in footprints],
                flight=flight,
                reference=reference,
                thumbnails=thumb_map,
                n_thumbnails=opts.thumbnails,
                map_set=ctx.map_set,
                overwrite=ow,
            )
        )
    return AnalyzeResult(out_dir=out_dir, files=tuple(files), summary=summary, suspects=suspects,
                         grid=grid_df, quality=fq)


def _rings_ll(rings_ne: Sequence[np.ndarray], origin: Origin) -> list[np.ndarray]:
    """(K, 2) ``north_m, east_m`` rings -> (K, 2) ``lon, lat`` rings, in one conversion."""
    if not rings_ne:
        return []
    allp = np.concatenate(rings_ne, axis=0)
    lat, lon, _ = _to_ll(allp[:, 0], allp[:, 1], origin)
    ll = np.column_stack([lon, lat])
    return np.split(ll, np.cumsum([len(r) for r in rings_ne])[:-1])


def _to_ll(n: np.ndarray, e: np.ndarray, origin: Origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from tarspot.geo.earth import ned_to_geodetic

    n = np.asarray(n, float)
    return ned_to_geodetic(n, np.asarray(e, float), np.zeros_like(n), origin)


def _utc_strings(t_log: np.ndarray, utc_offset_s: float | None) -> list[str]:
    if utc_offset_s is None:
        return [""] * len(t_log)
    out = []
    for t in t_log:
        if not math.isfinite(t):
            out.append("")
            continue
        out.append(
            time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t + utc_offset_s))
            + f".{int(((t + utc_offset_s) % 1) * 1000):03d}Z"
        )
    return out


def _summary(**k: Any) -> dict[str, Any]:
    suspects, grid_df, fq = k["suspects"], k["grid_df"], k["fq"]
    frames, out_dir, opts = k["frames"], k["out_dir"], k["opts"]
    alignment, flight = k["alignment"], k["flight"]
    infected = int((grid_df["severity"] >= 1).sum()) if len(grid_df) else 0
    status_counts = suspects["status"].value_counts().to_dict() if len(suspects) else {}
    utc = flight.utc_span()
    return {
        "video": str(k["vpath"]),
        "log": str(k["lpath"]),
        "out_dir": str(out_dir),
        "flight_utc_start": _utc_strings(np.array([flight.time_span_s[0]]), flight.utc_offset_s)[0] if utc else "",
        "flight_date": (_utc_strings(np.array([flight.time_span_s[0]]), flight.utc_offset_s)[0][:10] if utc else ""),
        "map_set": k["ctx"].map_set,
        "camera": str(k["ctx"].camera.name),
        "frames_sampled": int(len(frames)),
        "frames_kept": int((frames["status"] == "kept").sum()) if len(frames) else 0,
        "frames_blurred": int((frames["status"] == "blurred").sum()) if len(frames) else 0,
        "frames_failed": fq.frames_failed,
        "detections": int(len(k["detections"])),
        "suspects": int(len(suspects)),
        "suspects_confirmed": int(status_counts.get("confirmed", 0)),
        "grid_cells": int(len(grid_df)),
        "infected_cells": infected,
        "severity_class1_limit": float(grid_df.attrs.get("class1_limit", opts.severity_limits[0])),
        "cell_m": opts.cell_m,
        "max_blur": opts.max_blur,
        "coverage_m2": round(fq.coverage_m2, 1),
        "quality_headline": fq.headline(),
        "iae_m_s": {a.axis: round(a.iae_m_s, 4) for a in fq.tracking},
        "sync": {"method": str(getattr(alignment, "method", "")),
                 "offset_s": float(getattr(alignment, "b", float("nan"))),
                 "residual_s": float(getattr(alignment, "residual_s", float("nan")))},
        "attitude": "logged" if k["attitude_known"] else "assumed nadir",
        "warnings": list(k["warnings"]) + list(getattr(flight.meta, "warnings", ()))[:10],
        "elapsed_s": round(k["elapsed_s"], 2),
        "files": [f for f in OUTPUT_FILES if opts.report or f != "report.html"],
    }


def iter_records(out_dir: Path) -> Iterator[dict[str, Any]]:
    """Records of an unfinished run's checkpoint (any fingerprint), for diagnostics."""
    d = Path(out_dir) / CHECKPOINT_DIR
    for p in sorted(d.glob("*.pkl")):
        yield from Checkpoint(Path(out_dir), p.stem).load()
