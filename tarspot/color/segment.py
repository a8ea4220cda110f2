"""Mask post-processing (opening, minimum area), RGB vegetation indices and per-frame scores.

Vegetation indices use chromatic coordinates r, g, b = R/(R+G+B), G/(R+G+B), B/(R+G+B) (black
pixels count as 0) unless the formula is defined on raw values:

======  ================================  ==========================  ===================
index   formula                           vegetation where            source
======  ================================  ==========================  ===================
exg     2g - r - b                        > 0.1 (default threshold)   Woebbecke et al. 1995
exgr    ExG - (1.4r - g)                  > 0                         Meyer & Neto 2008
cive    0.441R - 0.811G + 0.385B + 18.787 < 18.787 (i.e. greener)     Kataoka et al. 2003
ngrdi   (G - R) / (G + R)                 > 0.05                      Tucker 1979
vari    (G - R) / (G + R - B)             > 0.05                      Gitelson et al. 2002
gli     (2G - R - B) / (2G + R + B)       > 0.05                      Louhaichi et al. 2001
======  ================================  ==========================  ===================

Green indices find *healthy canopy*: dry (tan) leaves score low, like soil. So "fraction of
vegetation" below is ``dry / (dry | green)``: the share of plant pixels that are dry, where plant =
green canopy plus the dry pixels themselves, and ``canopy_mask`` (a closing of the green mask)
can restrict dry masks to the neighbourhood of plants, which drops most bare soil and residue
between rows.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

VEG_INDICES: Final[dict[str, float]] = {
    "exg": 0.1,
    "exgr": 0.0,
    "cive": 0.0,  # on CIVE - 18.78745: vegetation where negative (see vegetation_index)
    "ngrdi": 0.05,
    "vari": 0.05,
    "gli": 0.05,
}
"""Supported indices and their default vegetation thresholds (``index > threshold``)."""


def _disc(radius_px: int) -> NDArray[np.uint8]:
    import cv2

    d = 2 * int(radius_px) + 1
    return np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d)), dtype=np.uint8)


def postprocess(
    mask: NDArray[np.bool_],
    *,
    open_px: int = 1,
    min_area_px: int = 0,
    min_area_m2: float | None = None,
    gsd_m: float | None = None,
    within: NDArray[np.bool_] | None = None,
) -> NDArray[np.bool_]:
    """Clean a dry-leaf mask.

    Parameters
    ----------
    mask : (H, W) bool
    open_px : int
        Radius (pixels) of the disc used for a morphological opening; removes specks and
        one-pixel lines. 0 disables it.
    min_area_px : int
        Drop 8-connected blobs smaller than this many pixels (after the opening).
    min_area_m2, gsd_m : float
        Alternatively a minimum blob area in square metres, with the ground sample distance in
        metres per pixel; the larger of the two minimum areas applies.
    within : (H, W) bool, optional
        Keep only pixels inside this region (e.g. :func:`canopy_mask`), applied first.

    Returns
    -------
    (H, W) bool
        A new array; ``mask`` is not modified.
    """
    import cv2

    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"expected an (H, W) mask, got shape {m.shape}")
    if open_px < 0 or min_area_px < 0:
        raise ValueError("open_px and min_area_px must be >= 0")
    if within is not None:
        m = m & np.asarray(within, dtype=bool)
    u8: NDArray[Any] = np.ascontiguousarray(m).view(np.uint8)
    if open_px > 0:
        u8 = cv2.morphologyEx(u8, cv2.MORPH_OPEN, _disc(open_px))
    min_px = int(min_area_px)
    if min_area_m2 is not None:
        if gsd_m is None or not gsd_m > 0:
            raise ValueError("min_area_m2 needs a positive gsd_m (metres per pixel)")
        min_px = max(min_px, int(np.ceil(min_area_m2 / (gsd_m * gsd_m))))
    if min_px > 1:
        return _blobs_at_least(u8, min_px)
    return u8.astype(bool)


def _blobs_at_least(u8: NDArray[np.uint8], min_px: int) -> NDArray[np.bool_]:
    """Pixels of the 8-connected blobs of ``u8`` (0/1) with at least ``min_px`` pixels.

    16-bit labels (OpenCV labels several times faster than into 32 bits) mapped by a
    65536-entry ``cv2.LUT`` (a numpy gather would first widen the labels to 64-bit indices):
    about 3x faster on a 720p frame. More than 65535 blobs make OpenCV raise: 32-bit labels.
    """
    import cv2

    try:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(u8, connectivity=8, ltype=cv2.CV_16U)
    except cv2.error:  # label overflow
        n, labels, stats, _ = cv2.connectedComponentsWithStats(u8, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= min_px
        keep[0] = False
        out: NDArray[np.bool_] = keep[labels]
        return out
    table = np.zeros(65536, np.uint8)
    table[:n] = stats[:, cv2.CC_STAT_AREA] >= min_px
    table[0] = 0
    return cv2.LUT(labels, table).view(bool)


def vegetation_index(image: NDArray[np.uint8], *, index: str = "exg") -> NDArray[np.float32]:
    """An RGB vegetation index per pixel (see the module table), float32 (H, W).

    ``cive`` is returned as ``-(CIVE - 18.78745)`` so that, like the others, larger = greener.
    Denominators that vanish (black pixels, VARI's G + R = B) give 0.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {img.dtype} {img.shape}")
    key = index.lower()
    if key not in VEG_INDICES:
        raise ValueError(f"unknown vegetation index {index!r} (one of {', '.join(VEG_INDICES)})")
    f = img.astype(np.float32)
    R, G, B = f[..., 0], f[..., 1], f[..., 2]

    def ratio(num: NDArray[np.float32], den: NDArray[np.float32]) -> NDArray[np.float32]:
        out = np.zeros_like(num)
        np.divide(num, den, out=out, where=np.abs(den) > 1e-6)
        return out

    if key in ("exg", "exgr"):
        s = R + G + B
        r, g, b = ratio(R, s), ratio(G, s), ratio(B, s)
        exg = 2 * g - r - b
        return exg if key == "exg" else exg - (1.4 * r - g)
    if key == "cive":
        return -(0.441 * R - 0.811 * G + 0.385 * B)
    if key == "ngrdi":
        return ratio(G - R, G + R)
    if key == "vari":
        return ratio(G - R, G + R - B)
    return ratio(2 * G - R - B, 2 * G + R + B)  # gli


_VEG_LUTS: dict[tuple[str, float], NDArray[np.uint8]] = {}
_VEG_LUT_MIN_PX: Final = 1 << 20


def _veg_lut(index: str, t: float) -> NDArray[np.uint8]:
    """0/1 per colour ``r | g << 8 | b << 16``: the same float32 index evaluated on the cube."""
    key = (index, t)
    lut = _VEG_LUTS.get(key)
    if lut is None:
        from tarspot.color.lut import N_COLOURS, colours

        lut = np.empty(N_COLOURS, dtype=np.uint8)
        step = 1 << 22
        for start in range(0, N_COLOURS, step):
            cube = colours(start, start + step).reshape(1, -1, 3)
            lut[start : start + step] = (vegetation_index(cube, index=index) > t)[0]
        lut.setflags(write=False)
        if len(_VEG_LUTS) >= 4:
            _VEG_LUTS.pop(next(iter(_VEG_LUTS)))
        _VEG_LUTS[key] = lut
    return lut


def vegetation_mask(
    image: NDArray[np.uint8], *, index: str = "exg", threshold: float | None = None
) -> NDArray[np.bool_]:
    """Green-vegetation mask: ``vegetation_index(image, index) > threshold`` (H, W) bool.

    The default threshold per index is in :data:`VEG_INDICES` (ExG > 0.1). Large images go
    through a per-colour table of the same computation (built once per index and threshold,
    ~1 s), so the result is identical and a 4K frame costs one lookup.
    """
    key = index.lower()
    if key not in VEG_INDICES:
        raise ValueError(f"unknown vegetation index {index!r} (one of {', '.join(VEG_INDICES)})")
    t = VEG_INDICES[key] if threshold is None else float(threshold)
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[0] * img.shape[1] >= _VEG_LUT_MIN_PX and img.dtype == np.uint8:
        from tarspot.color.lut import lookup

        return lookup(img, _veg_lut(key, t)).view(np.bool_)
    return vegetation_index(img, index=key) > t


def canopy_mask(vegetation: NDArray[np.bool_], *, radius_px: int = 15) -> NDArray[np.bool_]:
    """Plant neighbourhood: the green mask closed with a disc of ``radius_px`` and then dilated
    by it, so dry leaves inside or beside green plants fall in, open soil between rows does not."""
    import cv2

    u8: NDArray[Any] = np.ascontiguousarray(vegetation, dtype=bool).view(np.uint8)
    k = _disc(radius_px)
    u8 = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, k)
    return cv2.dilate(u8, k).astype(bool)


def frame_scores(
    masks: Mapping[str, NDArray[np.bool_]],
    image: NDArray[np.uint8] | None = None,
    *,
    vegetation: NDArray[np.bool_] | None = None,
    index: str = "exg",
) -> dict[str, Any]:
    """Per-frame dry-leaf scores.

    Parameters
    ----------
    masks : {name: (H, W) bool}
        Dry-leaf masks per set (e.g. from a :class:`~tarspot.color.lut.Segmenter`).
    image : (H, W, 3) uint8 RGB, optional
        Used to compute the green-vegetation mask when ``vegetation`` is not given.
    vegetation : (H, W) bool, optional
        Green-vegetation mask.

    Returns
    -------
    dict
        ``n_px``; ``veg_frac`` (green share of the frame, when known); for every set name
        ``<name>_px`` (dry pixel count), ``<name>_frac`` (dry share of the frame) and, when
        vegetation is known, ``<name>_veg_frac`` = dry / (dry or green), the dry share of plant
        pixels. Floats are NaN when undefined (no plant pixels).
    """
    if not masks:
        raise ValueError("no masks given")
    shapes = {np.shape(m) for m in masks.values()}
    if len(shapes) != 1:
        raise ValueError(f"masks have different shapes: {sorted(shapes)}")
    shape = shapes.pop()
    n = int(np.prod(shape))
    veg = vegetation
    if veg is None and image is not None:
        if np.shape(image)[:2] != shape:
            raise ValueError(f"image shape {np.shape(image)} does not match masks {shape}")
        veg = vegetation_mask(image, index=index)
    out: dict[str, Any] = {"n_px": n}
    if veg is not None:
        out["veg_frac"] = float(np.count_nonzero(veg)) / n if n else float("nan")
    for name, m in masks.items():
        dry = int(np.count_nonzero(m))
        out[f"{name}_px"] = dry
        out[f"{name}_frac"] = dry / n if n else float("nan")
        if veg is not None:
            plant = int(np.count_nonzero(np.logical_or(m, veg)))
            out[f"{name}_veg_frac"] = dry / plant if plant else float("nan")
    return out
