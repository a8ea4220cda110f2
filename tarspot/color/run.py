"""``tarspot segment`` as a library call: images and sampled video frames -> masks, figures, CSV.

Outputs in ``out_dir`` per frame (``<label>`` = image stem, or ``<video stem>_f<index>``):

- ``<label>_<set>_mask.png``: 0/255 mask (8-bit gray PNG);
- ``<label>_<set>.<ext>``: the frame with pixels outside the mask black (the paper's Figures 16
  and 17);
- ``<label>_montage.<ext>``: the original and every set side by side, captioned with the dry share;

and ``scores.csv`` with one row per frame (columns in :data:`SCORE_COLUMNS` + per-set columns).
"""

from __future__ import annotations

import csv
import logging
import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from tarspot.atomic import atomic_open, write_bytes
from tarspot.color.blur import variance_of_laplacian
from tarspot.color.io import check_image_readable, is_video, iter_video, read_image
from tarspot.color.lut import LutSegmenter
from tarspot.color.segment import canopy_mask, frame_scores, postprocess, vegetation_mask
from tarspot.color.thresholds import ThresholdSet
from tarspot.errors import InputError, OutputExistsError
from tarspot.progress import ProgressFn

log = logging.getLogger(__name__)

SCORE_COLUMNS: Final = (
    "source",
    "frame_index",
    "t_s",
    "label",
    "width_px",
    "height_px",
    "varlap",
    "veg_frac",
)


@dataclass(frozen=True)
class SegmentOptions:
    """Options of :func:`segment_files` (all keyword, picklable)."""

    every_s: float | None = None
    frames: tuple[int, ...] | None = None
    open_px: int = 0
    min_area_px: int = 0
    min_area_m2: float | None = None
    gsd_m: float | None = None
    canopy_px: int | None = None
    veg_index: str = "exg"
    image_format: str = "jpg"
    write_images: bool = True
    montage_tile_px: int = 960
    overwrite: bool = False
    cache_dir: str | None = None


@dataclass
class SegmentSummary:
    out_dir: Path
    n_frames: int = 0
    files: list[Path] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)


def _safe(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", s) or "image"


def encode_image(rgb: NDArray[np.uint8], fmt: str) -> bytes:
    """PNG/JPEG bytes of an RGB (or gray) uint8 image."""
    import cv2

    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
    ext = ".jpg" if fmt in ("jpg", "jpeg") else ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, 92] if ext == ".jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {fmt} image")
    return buf.tobytes()


def masked_image(image: NDArray[np.uint8], mask: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """The paper's figure style: ``image`` where ``mask``, black elsewhere."""
    out = image.copy()
    out[~mask] = 0
    return out


def montage(
    image: NDArray[np.uint8],
    panels: Sequence[tuple[str, NDArray[np.uint8]]],
    *,
    tile_px: int = 960,
) -> NDArray[np.uint8]:
    """Original + captioned panels in a grid (3 columns from 5 tiles on), tiles <= ``tile_px`` wide."""
    import cv2

    tiles = [("original", image), *panels]
    h, w = image.shape[:2]
    scale = min(1.0, tile_px / w)
    tw, th = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    ncol = 1 if len(tiles) == 1 else 2 if len(tiles) <= 4 else 3
    nrow = math.ceil(len(tiles) / ncol)
    pad = 4
    canvas = np.full((nrow * (th + pad) + pad, ncol * (tw + pad) + pad, 3), 40, dtype=np.uint8)
    font_scale = max(0.5, th / 500)
    thick = max(1, int(round(font_scale * 2)))
    for i, (caption, tile) in enumerate(tiles):
        t = cv2.resize(tile, (tw, th), interpolation=cv2.INTER_AREA) if scale < 1 else tile
        r, c = divmod(i, ncol)
        y0, x0 = pad + r * (th + pad), pad + c * (tw + pad)
        canvas[y0 : y0 + th, x0 : x0 + tw] = t
        org = (x0 + 8, y0 + int(30 * font_scale) + 4)
        cv2.putText(
            canvas,
            caption,
            org,
            cv2.FONT_HERSHEY_SIMPLEX,
            font_scale,
            (0, 0, 0),
            thick + 2,
            cv2.LINE_AA,
        )
        cv2.putText(
            canvas,
            caption,
            org,
            cv2.FONT_HERSHEY_SIMPLEX,
            font_scale,
            (255, 255, 255),
            thick,
            cv2.LINE_AA,
        )
    return canvas


@dataclass(frozen=True)
class _Input:
    path: Path
    video: bool
    label: str


def _expand(paths: Sequence[str | Path]) -> list[Path]:
    """Paths as given; a directory stands for the images and videos directly inside it."""
    from tarspot.color.io import IMAGE_EXTS, VIDEO_EXTS

    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = sorted(
                f
                for f in p.iterdir()
                if f.is_file() and f.suffix.lower() in IMAGE_EXTS | VIDEO_EXTS
            )
            if not found:
                raise InputError(f"{p}: directory holds no images or videos")
            out += found
        else:
            out.append(p)
    return out


def _plan_inputs(paths: Sequence[str | Path]) -> list[_Input]:
    out: list[_Input] = []
    used: dict[str, int] = {}
    for p in _expand(paths):
        if not p.exists():
            raise InputError(f"{p}: no such file")
        if p.stat().st_size == 0:
            raise InputError(f"{p}: file is empty")
        video = is_video(p)
        if video:
            from tarspot.video.reader import open_video

            open_video(p)  # raises a clear FormatError for an unreadable video, before any output
        else:
            check_image_readable(p)
        label = _safe(p.stem)
        if label in used:
            used[label] += 1
            label = f"{label}-{used[label]}"
        else:
            used[label] = 1
        out.append(_Input(p, video, label))
    if not out:
        raise InputError("no input images or videos given")
    return out


def _frames(
    inp: _Input, opts: SegmentOptions
) -> Iterator[tuple[int | None, float | None, str, NDArray[np.uint8]]]:
    if not inp.video:
        yield None, None, inp.label, read_image(inp.path)
        return
    every = opts.every_s if opts.frames is None else None
    if opts.frames is None and every is None:
        every = 1.0
    n = 0
    for idx, t_s, img in iter_video(inp.path, every_s=every, indices=opts.frames):
        n += 1
        yield idx, t_s, f"{inp.label}_f{idx:06d}", img
    if n == 0:
        raise InputError(f"{inp.path}: no frames matched the sampling (--every/--frames)")


def segment_files(
    paths: Sequence[str | Path],
    sets: Sequence[ThresholdSet],
    out_dir: str | Path,
    options: SegmentOptions = SegmentOptions(),
    *,
    progress: ProgressFn | None = None,
    lut_progress: ProgressFn | None = None,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
) -> SegmentSummary:
    """Segment every image / sampled video frame of ``paths`` with ``sets``; write to ``out_dir``.

    All inputs are checked (existence, readable format) and the CSV target for existence before
    anything is written, so bad input leaves ``out_dir`` untouched. ``progress`` counts frames,
    ``lut_progress`` the colour-table build (only when the table is not cached yet).
    """
    opts = options
    if opts.image_format not in ("jpg", "jpeg", "png"):
        raise InputError(f"image format {opts.image_format!r}: use jpg or png")
    if opts.every_s is not None and not opts.every_s > 0:
        raise InputError(f"--every must be > 0 s (got {opts.every_s})")
    if opts.every_s is not None and opts.frames is not None:
        raise InputError("give either --every or --frames, not both")
    if opts.min_area_m2 is not None and not (opts.gsd_m is not None and opts.gsd_m > 0):
        raise InputError("--min-area-m2 needs --gsd-m (ground sample distance, metres per pixel)")
    inputs = _plan_inputs(paths)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    csv_path = out / "scores.csv"
    if csv_path.exists() and not opts.overwrite:
        raise OutputExistsError(f"{csv_path} exists (use --overwrite to replace it)")
    ext = "jpg" if opts.image_format in ("jpg", "jpeg") else "png"
    if not opts.overwrite:
        for inp in inputs:
            if inp.video:
                continue
            for s in sets:
                for f in (
                    out / f"{inp.label}_{s.name}_mask.png",
                    out / f"{inp.label}_{s.name}.{ext}",
                ):
                    if f.exists():
                        raise OutputExistsError(f"{f} exists (use --overwrite to replace it)")

    seg = LutSegmenter(list(sets), cache_dir=opts.cache_dir, progress=lut_progress)
    summary = SegmentSummary(out_dir=out)
    done = 0
    for inp in inputs:
        for idx, t_s, label, image in _frames(inp, opts):
            bits = seg.bits(image)
            raw = seg.split(bits)
            veg = vegetation_mask(image, index=opts.veg_index)
            within = canopy_mask(veg, radius_px=opts.canopy_px) if opts.canopy_px else None
            if opts.open_px or opts.min_area_px or opts.min_area_m2 or within is not None:
                masks = {
                    n: postprocess(
                        m,
                        open_px=opts.open_px,
                        min_area_px=opts.min_area_px,
                        min_area_m2=opts.min_area_m2,
                        gsd_m=opts.gsd_m,
                        within=within,
                    )
                    for n, m in raw.items()
                }
            else:
                masks = raw
            sc = frame_scores(masks, vegetation=veg)
            row: dict[str, Any] = {
                "source": str(inp.path),
                "frame_index": idx if idx is not None else "",
                "t_s": round(t_s, 6) if t_s is not None else "",
                "label": label,
                "width_px": image.shape[1],
                "height_px": image.shape[0],
                "varlap": round(variance_of_laplacian(image), 3),
                "veg_frac": sc["veg_frac"],
            }
            for n in seg.names:
                row[f"{n}_frac"] = sc[f"{n}_frac"]
                row[f"{n}_veg_frac"] = sc[f"{n}_veg_frac"]
                row[f"{n}_px"] = sc[f"{n}_px"]
            summary.rows.append(row)
            if opts.write_images:
                panels = []
                for n, m in masks.items():
                    mp = out / f"{label}_{n}_mask.png"
                    write_bytes(
                        mp,
                        encode_image(m.astype(np.uint8) * np.uint8(255), "png"),
                        overwrite=opts.overwrite,
                    )
                    mi = masked_image(image, m)
                    ip = out / f"{label}_{n}.{ext}"
                    write_bytes(ip, encode_image(mi, ext), overwrite=opts.overwrite)
                    summary.files += [mp, ip]
                    panels.append((f"{n}: {100 * sc[f'{n}_frac']:.1f}% dry", mi))
                mo = out / f"{label}_montage.{ext}"
                write_bytes(
                    mo,
                    encode_image(montage(image, panels, tile_px=opts.montage_tile_px), ext),
                    overwrite=opts.overwrite,
                )
                summary.files.append(mo)
            done += 1
            summary.n_frames = done
            if on_frame is not None:
                on_frame(row)
            if progress is not None:
                progress(done, None, "frames")
    columns = list(SCORE_COLUMNS) + [
        f"{n}_{k}" for n in seg.names for k in ("frac", "veg_frac", "px")
    ]
    with atomic_open(csv_path, "w", overwrite=opts.overwrite) as fh:
        w = csv.DictWriter(fh, fieldnames=columns, lineterminator="\n")
        w.writeheader()
        for r in summary.rows:
            w.writerow({k: _fmt(v) for k, v in r.items()})
    summary.files.append(csv_path)
    return summary


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return v


# --- calibrate ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class LabelSource:
    """One labelled image: ``image`` (file or ``VIDEO@INDEX``) + ``mask`` PNG, or a LabelMe JSON."""

    image: str | None = None
    mask: str | None = None
    labelme: str | None = None

    def describe(self) -> str:
        return self.labelme or f"{self.image} + {self.mask}"


def load_labelled(
    sources: Sequence[LabelSource],
    *,
    positive_labels: Sequence[str] | None = None,
) -> Any:
    """Read label sources into :class:`~tarspot.color.calibrate.LabelledPixels` (None if empty).

    Raises a clear error for an unreadable image, a mask of another size, or a source without
    positive pixels.
    """
    from tarspot.color.calibrate import LabelError, LabelledPixels
    from tarspot.color.io import read_frame_or_image, read_label_mask, read_labelme

    if not sources:
        return None
    items = []
    names = []
    for src in sources:
        if src.labelme is not None:
            kw = {"positive_labels": tuple(positive_labels)} if positive_labels else {}
            lm = read_labelme(src.labelme, **kw)  # type: ignore[arg-type]
            image, pos, valid = lm.image, lm.positive, lm.valid
        else:
            assert src.image is not None and src.mask is not None
            image = read_frame_or_image(src.image)
            pos = read_label_mask(src.mask, shape=image.shape[:2])
            valid = None
        if not pos.any():
            raise LabelError(f"{src.describe()}: the labels contain no positive (dry-leaf) pixels")
        items.append((image, pos, valid))
        names.append(src.describe())
    return LabelledPixels.from_images(items, names=names)


@dataclass
class CalibrateSummary:
    fits: list[Any] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)


def calibrate_files(
    train: Sequence[LabelSource],
    out_dir: str | Path,
    *,
    validate: Sequence[LabelSource] = (),
    import_path: str | Path | None = None,
    spaces: Sequence[str] = ("rgb", "hsv", "ycbcr", "lab"),
    metric: str = "f1",
    name: str = "calibrated",
    positive_labels: Sequence[str] | None = None,
    write_createmask: bool = False,
    write: bool = True,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
) -> CalibrateSummary:
    """Fit (or import) threshold sets, score them, write ``<out_dir>/<name>[_<space>].toml``.

    With ``import_path`` (a ``createMask.m`` or ``.toml``) nothing is fitted: the imported sets
    are scored on the labels (if any) and converted. Everything is read and fitted before the
    first file is written; existing outputs need ``overwrite``.
    """
    from tarspot.color.calibrate import SpaceFit, calibrate, evaluate
    from tarspot.color.thresholds import load_all, save_createmask, save_toml

    if import_path is None and not train:
        raise InputError(
            "nothing to calibrate from: give labelled images (--pair / --labelme) or --import"
        )
    out = Path(out_dir)
    if write and not overwrite and import_path is None:
        # the fitted names are known up front: refuse before the (long) fit, not after it
        names = [name] if len(spaces) == 1 else [f"{name}_{sp}" for sp in spaces]
        planned = [out / f"{nm}.toml" for nm in names]
        if write_createmask:
            planned += [out / f"createMask_{nm}.m" for nm in names]
        for p in planned:
            if p.exists():
                raise OutputExistsError(f"{p} exists (use --overwrite to replace it)")
    tr = load_labelled(train, positive_labels=positive_labels)
    va = load_labelled(validate, positive_labels=positive_labels)
    fits: list[SpaceFit] = []
    if import_path is not None:
        sets = list(load_all(import_path))
        if len(sets) == 1 and name != "calibrated":
            sets = [sets[0].with_name(name)]
        for s in sets:
            fits.append(
                SpaceFit(
                    set=s,
                    train=evaluate(s, tr) if tr is not None else None,  # type: ignore[arg-type]
                    validate=evaluate(s, va) if va is not None else None,
                )
            )
    else:
        prov = f"tarspot calibrate ({metric}) on " + "; ".join(
            Path(s.describe()).name if s.labelme else s.describe() for s in train
        )
        fits = list(
            calibrate(
                tr,
                spaces=spaces,
                metric=metric,
                name=name,
                validate=va,
                provenance=prov,
                progress=progress,
            )
        )
    targets: list[tuple[Any, Path, str]] = []
    for f in fits:
        targets.append((f.set, out / f"{f.set.name}.toml", "toml"))
        if write_createmask:
            targets.append((f.set, out / f"createMask_{f.set.name}.m", "m"))
    if write:
        if not overwrite:
            for _, p, _ in targets:
                if p.exists():
                    raise OutputExistsError(f"{p} exists (use --overwrite to replace it)")
        for s, p, kind in targets:
            if kind == "toml":
                save_toml(s, p, overwrite=overwrite)
            else:
                save_createmask(s, p, overwrite=overwrite)
    return CalibrateSummary(fits=fits, files=[p for _, p, _ in targets] if write else [])
