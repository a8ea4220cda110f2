"""Frame sharpness: variance of the Laplacian, judged against a rolling per-scene baseline.

Absolute sharpness values vary ~30x between scenes (texture, resolution, compression), so a fixed
"varLap < 100 => blurry" rule misjudges. Use :func:`blur_ratio`: each frame's value divided by
the rolling median of its neighbours; e.g. flag frames below 0.5. See docs/color.md.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def variance_of_laplacian(image_rgb: NDArray[np.uint8], *, crop: float = 1.0) -> float:
    """Variance of the 4-neighbour Laplacian of the gray image (Pech-Pacheco et al. 2000).

    Parameters
    ----------
    image_rgb : (H, W, 3) uint8 RGB, or (H, W) uint8 gray
    crop : float
        Use only a central crop of this fraction of width and height (0 < crop <= 1).

    Returns
    -------
    float
        Variance in gray-level^2 units. Computed with a CV_16S Laplacian (exact: |value| <= 1020)
        and ``cv2.meanStdDev``: ~4 ms per 4K frame.
    """
    import cv2

    img = np.asarray(image_rgb)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ValueError(
            f"expected (H, W, 3) RGB or (H, W) gray uint8, got {img.dtype} {img.shape}"
        )
    if not 0 < crop <= 1:
        raise ValueError("crop must be in (0, 1]")
    if crop < 1:
        h, w = img.shape[:2]
        ch, cw = max(3, int(round(h * crop))), max(3, int(round(w * crop)))
        y0, x0 = (h - ch) // 2, (w - cw) // 2
        img = img[y0 : y0 + ch, x0 : x0 + cw]
    gray = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    if gray.shape[0] < 3 or gray.shape[1] < 3:
        return float("nan")
    lap = cv2.Laplacian(np.ascontiguousarray(gray), cv2.CV_16S)
    _, std = cv2.meanStdDev(lap)
    return float(std[0, 0]) ** 2


def blur_ratio(values: ArrayLike, window: int, *, center: bool = True) -> NDArray[np.float64]:
    """Each value divided by the rolling median of its window (the per-scene baseline).

    Parameters
    ----------
    values : (N,) float
        Sharpness per frame in time order (e.g. :func:`variance_of_laplacian`); NaN = unknown.
    window : int
        Window length in samples (>= 1), e.g. the number of frames in 2-5 s.
    center : bool
        Centred window (offline analysis, default) or trailing window (the last ``window``
        values up to and including the current one, for streaming use).

    Returns
    -------
    (N,) float64
        ``value / baseline``; 1 = as sharp as the neighbourhood, < 0.5 suggests blur. NaN where
        the value or the whole window is NaN, or the baseline is 0.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if window < 1:
        raise ValueError("window must be >= 1")
    n = v.size
    if n == 0:
        return np.empty(0, dtype=np.float64)
    w = int(min(window, n)) if not center else int(window)
    if center:
        before = (w - 1) // 2
        after = w - 1 - before
    else:
        before, after = w - 1, 0
    padded = np.concatenate([np.full(before, np.nan), v, np.full(after, np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(padded, before + after + 1)
    with np.errstate(all="ignore"):
        valid = ~np.isnan(win)
        base = np.full(n, np.nan)
        ok = valid.any(axis=1)
        if ok.any():
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                base[ok] = np.nanmedian(win[ok], axis=1)
        ratio = v / base
    ratio[~np.isfinite(ratio)] = np.nan
    return ratio
