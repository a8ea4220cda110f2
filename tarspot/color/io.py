"""File side of the colour commands: reading images, label masks, LabelMe JSON and video frames.

Kept apart from the array code (spaces, lut, segment, calibrate) so those stay file-free.
"""

from __future__ import annotations

import base64
import json
import logging
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from tarspot.errors import FormatError, InputError

log = logging.getLogger(__name__)

VIDEO_EXTS: Final = frozenset({".mp4", ".mov", ".m4v", ".lrv", ".mkv", ".avi", ".webm", ".360"})
IMAGE_EXTS: Final = frozenset(
    {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp", ".jp2", ".pgm", ".ppm", ".pnm"}
)
_FRAME_SUFFIX: Final = re.compile(r"^(?P<path>.+)@(?P<index>\d+)$")


def _check_file(p: Path) -> None:
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a file")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: file is empty")


def is_video(path: str | Path) -> bool:
    """True for an MP4/MOV-family container (by content) or a known video extension."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(12)
    except OSError:
        return p.suffix.lower() in VIDEO_EXTS
    if len(head) >= 8 and head[4:8] in (b"ftyp", b"moov", b"mdat", b"free", b"wide", b"skip"):
        return True
    if head[:4] == b"\x1a\x45\xdf\xa3" or head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return True
    return p.suffix.lower() in VIDEO_EXTS


def decode_image(data: bytes, *, what: str) -> NDArray[np.uint8]:
    """Decode encoded image bytes (PNG, JPEG, TIFF, ...) to (H, W, 3) uint8 RGB."""
    import cv2

    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise FormatError(f"{what}: not a readable image")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def read_image(path: str | Path) -> NDArray[np.uint8]:
    """Read an image file as (H, W, 3) uint8 RGB (16-bit images are scaled to 8 bits by OpenCV,
    alpha is dropped, gray is expanded)."""
    p = Path(path)
    _check_file(p)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read: {e.strerror}") from None
    return decode_image(data, what=str(p))


def check_image_readable(path: str | Path) -> None:
    """Cheap up-front check (exists, non-empty, a format OpenCV can decode)."""
    import cv2

    p = Path(path)
    _check_file(p)
    if not cv2.haveImageReader(str(p)):
        raise FormatError(f"{p}: not a readable image (unknown or damaged format)")


def read_label_mask(path: str | Path, *, shape: tuple[int, int] | None = None) -> NDArray[np.bool_]:
    """A label mask image: nonzero (any channel) = positive (dry leaf). (H, W) bool."""
    import cv2

    p = Path(path)
    _check_file(p)
    buf = np.frombuffer(p.read_bytes(), dtype=np.uint8)
    m = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if m is None:
        raise FormatError(f"{p}: not a readable mask image")
    if m.ndim == 3:
        if m.shape[2] == 4:
            # RGBA masks: a transparent pixel is unlabelled background.
            m = np.where(m[..., 3:4] > 0, m[..., :3], 0)
        m = m.max(axis=2)
    mask = m > 0
    if shape is not None and mask.shape != shape:
        raise InputError(
            f"{p}: mask is {mask.shape[1]}x{mask.shape[0]} but its image is {shape[1]}x{shape[0]}"
        )
    return mask


@dataclass(frozen=True)
class LabelMe:
    """A LabelMe annotation rasterised: positives, pixels to ignore, and the image it labels."""

    image: NDArray[np.uint8]
    positive: NDArray[np.bool_]
    valid: NDArray[np.bool_]
    image_ref: str


def read_labelme(
    path: str | Path,
    *,
    positive_labels: Sequence[str] = (
        "dry",
        "dry_leaf",
        "dryleaf",
        "tarspot",
        "tar_spot",
        "positive",
    ),
    ignore_labels: Sequence[str] = ("ignore", "_ignore", "unlabelled", "unlabeled"),
) -> LabelMe:
    """Rasterise a LabelMe JSON file (polygons, rectangles, circles, lines, points).

    Shapes whose label is in ``positive_labels`` (case-insensitive) are dry leaf; shapes labelled
    with ``ignore_labels`` are left out of training; every other pixel is negative. The image is
    the embedded ``imageData`` if present, else ``imagePath`` relative to the JSON file (which may
    be ``video.mp4@FRAME``).
    """
    import cv2

    p = Path(path)
    _check_file(p)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FormatError(f"{p}: not valid LabelMe JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("shapes"), list):
        raise FormatError(f"{p}: not a LabelMe file (no 'shapes' list)")
    ref = str(doc.get("imagePath") or "")
    if doc.get("imageData"):
        try:
            raw = base64.b64decode(doc["imageData"], validate=False)
        except (ValueError, TypeError):
            raise FormatError(f"{p}: 'imageData' is not base64") from None
        image = decode_image(raw, what=f"{p} (imageData)")
    elif ref:
        cand = p.parent / ref
        if not split_frame_ref(str(cand))[0].exists():
            # LabelMe files made on Windows or another machine: look beside the JSON.
            alt = p.parent / Path(ref.replace("\\", "/")).name
            if split_frame_ref(str(alt))[0].exists():
                cand = alt
        image = read_frame_or_image(str(cand))
    else:
        raise FormatError(f"{p}: LabelMe file has neither imageData nor imagePath")
    h, w = image.shape[:2]
    for key, n in (("imageHeight", h), ("imageWidth", w)):
        if isinstance(doc.get(key), int) and doc[key] != n:
            raise InputError(f"{p}: {key} = {doc[key]} but the image is {w}x{h}")
    pos_set = {s.lower() for s in positive_labels}
    ign_set = {s.lower() for s in ignore_labels}
    pos = np.zeros((h, w), dtype=np.uint8)
    ign = np.zeros((h, w), dtype=np.uint8)
    for i, sh in enumerate(doc["shapes"]):
        if not isinstance(sh, dict):
            raise FormatError(f"{p}: shapes[{i}] is not an object")
        label = str(sh.get("label", "")).lower()
        target = pos if label in pos_set else ign if label in ign_set else None
        if target is None:
            continue
        try:
            pts = np.asarray(sh.get("points", []), dtype=np.float64).reshape(-1, 2)
        except (ValueError, TypeError):
            raise FormatError(f"{p}: shapes[{i}] has malformed points") from None
        kind = sh.get("shape_type") or "polygon"
        ip = np.round(pts).astype(np.int32)
        if kind == "polygon" and len(ip) >= 3:
            cv2.fillPoly(target, [ip], 1)
        elif kind == "rectangle" and len(ip) == 2:
            (x0, y0), (x1, y1) = ip
            cv2.rectangle(
                target,
                (int(min(x0, x1)), int(min(y0, y1))),
                (int(max(x0, x1)), int(max(y0, y1))),
                1,
                -1,
            )
        elif kind == "circle" and len(pts) == 2:
            r = float(np.hypot(*(pts[1] - pts[0])))
            cv2.circle(target, (int(ip[0][0]), int(ip[0][1])), int(round(r)), 1, -1)
        elif kind in ("line", "linestrip") and len(ip) >= 2:
            cv2.polylines(target, [ip], False, 1, 1)
        elif kind == "point" and len(ip) == 1:
            target[int(np.clip(ip[0][1], 0, h - 1)), int(np.clip(ip[0][0], 0, w - 1))] = 1
        else:
            raise FormatError(
                f"{p}: shapes[{i}] ({kind}) has {len(pts)} points, which is not a valid {kind}"
            )
    positive = pos.astype(bool)
    valid = ~(ign.astype(bool) & ~positive)
    return LabelMe(image=image, positive=positive, valid=valid, image_ref=ref or "(embedded)")


def split_frame_ref(spec: str) -> tuple[Path, int | None]:
    """``"clip.mp4@120"`` -> (clip.mp4, 120); a plain path -> (path, None)."""
    p = Path(spec)
    if p.exists():
        return p, None
    m = _FRAME_SUFFIX.match(spec)
    if m and Path(m.group("path")).exists():
        return Path(m.group("path")), int(m.group("index"))
    return p, None


def read_frame_or_image(spec: str | Path) -> NDArray[np.uint8]:
    """An image file, or one frame of a video given as ``VIDEO@INDEX`` (or a video's first frame)."""
    path, index = split_frame_ref(str(spec))
    _check_file(path)
    if index is not None or is_video(path):
        frames = list(iter_video(path, indices=[index or 0]))
        if not frames:
            raise InputError(f"{path}: has no frame {index or 0}")
        return frames[0][2]
    return read_image(path)


def iter_video(
    path: str | Path,
    *,
    every_s: float | None = None,
    indices: Sequence[int] | None = None,
) -> Iterator[tuple[int, float, NDArray[np.uint8]]]:
    """``(index, t_s, image RGB)`` of sampled video frames via the team's reader."""
    from tarspot.video.reader import open_video

    video = open_video(path)
    kwargs: dict[str, Any] = {}
    if indices is not None:
        kwargs["indices"] = list(indices)
    elif every_s is not None:
        kwargs["every_s"] = every_s
    for fr in video.frames(**kwargs):
        yield int(fr.index), float(fr.t_s), fr.image


def parse_frame_list(text: str) -> list[int]:
    """``"0,30,60"`` / ``"100-200"`` / ``"100-200:10"`` (inclusive) -> sorted unique indices."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+)(?:\s*:\s*(\d+))?)?", part)
        if not m:
            raise InputError(f"--frames: cannot read {part!r} (use e.g. 0,30,60 or 100-200:10)")
        a = int(m.group(1))
        if m.group(2) is None:
            out.add(a)
            continue
        b, step = int(m.group(2)), int(m.group(3) or 1)
        if b < a or step < 1:
            raise InputError(f"--frames: bad range {part!r} (need start <= end, step >= 1)")
        out.update(range(a, b + 1, step))
    if not out:
        raise InputError("--frames: no frame indices given")
    return sorted(out)
