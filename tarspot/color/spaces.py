"""MATLAB-exact colour conversions (rgb2hsv, rgb2ycbcr, rgb2lab) for uint8 RGB, in float64 numpy.

These are the *reference* maths every faster path (the LUT) is checked against. They follow
MATLAB's documented algorithms and, where it matters for values that land exactly on a threshold,
MATLAB's order of floating-point operations (uint8 is first scaled to [0, 1] by ``/255``, as
``im2double`` does). All functions are elementwise: a colour's result never depends on the shape of
the array it sits in, which is what makes a per-colour lookup table exact.

Units of the results (the units MATLAB's Color Thresholder shows and exports for a uint8 image):

========  ===========================  ============================================
space     channels                     range
========  ===========================  ============================================
rgb       R, G, B                      0..255 (the uint8 values themselves)
hsv       H, S, V                      [0, 1] each; gray (max == min) has H = S = 0
ycbcr     Y, Cb, Cr                    uint8, studio range: Y 16..235, Cb/Cr 16..240
lab       L*, a*, b*                   L* [0, 100], a*/b* about [-108, 98] (sRGB, D65)
========  ===========================  ============================================
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

SPACES: Final[tuple[str, ...]] = ("rgb", "hsv", "ycbcr", "lab")
"""Colour spaces supported, in the paper's order."""

CHANNELS: Final[dict[str, tuple[str, str, str]]] = {
    "rgb": ("R", "G", "B"),
    "hsv": ("H", "S", "V"),
    "ycbcr": ("Y", "Cb", "Cr"),
    "lab": ("L", "a", "b"),
}
"""Channel names per space, in MATLAB's channel order (channel1, channel2, channel3)."""

CHANNEL_RANGES: Final[dict[str, tuple[tuple[float, float], ...]]] = {
    "rgb": ((0.0, 255.0),) * 3,
    "hsv": ((0.0, 1.0),) * 3,
    "ycbcr": ((0.0, 255.0),) * 3,
    # a*/b* of sRGB colours lie in about [-86.2, 98.3] and [-107.9, 94.5]; the app's sliders and
    # hand-edited files stay within +-128, the common 8-bit Lab encoding range.
    "lab": ((0.0, 100.0), (-128.0, 128.0), (-128.0, 128.0)),
}
"""Allowed threshold bounds per channel (MATLAB units for a uint8 image)."""

INTEGER_SPACES: Final[frozenset[str]] = frozenset({"rgb", "ycbcr"})
"""Spaces whose channel values are integers (so a strict bound ``> x`` equals ``>= floor(x)+1``)."""

# --- YCbCr (BT.601 studio range, Poynton eq. 9.6), exact rational form for uint8 ---------------
_YCBCR_T: Final = np.array(
    [[65.481, 128.553, 24.966], [-37.797, -74.203, 112.000], [112.000, -93.786, -18.214]]
)
_YCBCR_OFFSET: Final = np.array([16.0, 128.0, 128.0])
# MATLAB computes round(T/255 . rgb + offset) for uint8 input. Multiplying by 255000 makes every
# term an integer: n = 255000*offset + 1000*T . rgb, so round-half-up is (n + 127500) // 255000.
_YCBCR_TI: Final = np.array(
    [[65481, 128553, 24966], [-37797, -74203, 112000], [112000, -93786, -18214]], dtype=np.int64
)
_YCBCR_OI: Final = np.array([4080000, 32640000, 32640000], dtype=np.int64)

# --- Lab (sRGB, D65) ----------------------------------------------------------------------------
D65: Final = np.array([0.95047, 1.0, 1.08883])
"""MATLAB's ``whitepoint('d65')`` (XYZ, Y = 1)."""


def _srgb_to_xyz_matrix() -> NDArray[np.float64]:
    """RGB->XYZ from the sRGB primaries and MATLAB's D65 white (rows sum to the white point)."""
    xy = np.array([[0.64, 0.33], [0.30, 0.60], [0.15, 0.06]])
    p = np.stack([xy[:, 0] / xy[:, 1], np.ones(3), (1 - xy[:, 0] - xy[:, 1]) / xy[:, 1]])
    scale = np.linalg.solve(p, D65)
    return p * scale[None, :]


SRGB_TO_XYZ: Final = _srgb_to_xyz_matrix()
"""3x3 linear-sRGB -> XYZ matrix (0.4124564391, 0.3575760776, ...)."""

_LAB_EPS: Final = (6.0 / 29.0) ** 3  # 216/24389
_LAB_KAPPA: Final = 24389.0 / 27.0


def _srgb_linear_table() -> NDArray[np.float64]:
    u = np.arange(256, dtype=np.float64) / 255.0
    return np.where(u < 0.04045, u / 12.92, ((u + 0.055) / 1.055) ** 2.4)


_LINEAR: Final = _srgb_linear_table()


def _as_rgb_u8(rgb: NDArray[np.generic]) -> NDArray[np.uint8]:
    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        raise TypeError(f"expected a uint8 RGB array, got dtype {a.dtype}")
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"expected an array with 3 channels in the last axis, got shape {a.shape}")
    return a


def rgb2hsv(rgb: NDArray[np.uint8]) -> NDArray[np.float64]:
    """MATLAB ``rgb2hsv`` of uint8 RGB.

    Parameters
    ----------
    rgb : (..., 3) uint8
        RGB colours.

    Returns
    -------
    (..., 3) float64
        H, S, V in [0, 1]. Gray pixels get H = 0 and S = 0; black gets S = 0.
    """
    a = _as_rgb_u8(rgb)
    f = a.astype(np.float64) / 255.0  # im2double
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    v = np.maximum(np.maximum(r, g), b)
    s = v - np.minimum(np.minimum(r, g), b)
    z = s == 0
    s = s + z  # avoid 0/0; those pixels are zeroed below
    h = np.zeros_like(v)
    # Later matches overwrite earlier ones, as in MATLAB's sequence of find() assignments.
    k = r == v
    h[k] = (g[k] - b[k]) / s[k]
    k = g == v
    h[k] = 2.0 + (b[k] - r[k]) / s[k]
    k = b == v
    h[k] = 4.0 + (r[k] - g[k]) / s[k]
    h = h / 6.0
    k = h < 0
    h[k] = h[k] + 1.0
    h[z] = 0.0
    sat = np.zeros_like(v)
    k = (v != 0) & ~z
    sat[k] = s[k] / v[k]
    out = np.empty(a.shape, dtype=np.float64)
    out[..., 0] = h
    out[..., 1] = sat
    out[..., 2] = v
    return out


def rgb2ycbcr(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """MATLAB ``rgb2ycbcr`` of uint8 RGB: BT.601 studio range, rounded to uint8.

    Computed exactly in integers, rounding half up. MATLAB rounds a double result, so at the 206
    channel values (of 3 * 2**24) that are exact .5 ties it could round either way; see
    docs/color.md.

    Returns
    -------
    (..., 3) uint8
        Y in 16..235, Cb and Cr in 16..240.
    """
    a = _as_rgb_u8(rgb).astype(np.int64)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    out = np.empty(a.shape, dtype=np.uint8)
    for c in range(3):
        t = _YCBCR_TI[c]
        n = _YCBCR_OI[c] + t[0] * r + t[1] * g + t[2] * b
        out[..., c] = np.clip((n + 127500) // 255000, 0, 255)
    return out


def _lab_f(t: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.empty_like(t)
    hi = t > _LAB_EPS
    out[hi] = np.power(t[hi], 1.0 / 3.0)
    lo = ~hi
    out[lo] = (_LAB_KAPPA * t[lo] + 16.0) / 116.0
    return out


def rgb2lab(rgb: NDArray[np.uint8]) -> NDArray[np.float64]:
    """MATLAB ``rgb2lab`` of uint8 RGB (``'ColorSpace','srgb'``, ``'WhitePoint','d65'``).

    Returns
    -------
    (..., 3) float64
        L* in [0, 100], a*, b*. White is exactly (100, 0, 0); pure red is
        (53.2408, 80.0925, 67.2032).
    """
    a = _as_rgb_u8(rgb)
    lin = _LINEAR[a]  # exact per-value sRGB decoding
    r, g, b = lin[..., 0], lin[..., 1], lin[..., 2]
    m = SRGB_TO_XYZ
    # Explicit elementwise sums (not a matmul) so the rounding is the same for every array shape.
    fx = _lab_f((m[0, 0] * r + m[0, 1] * g + m[0, 2] * b) / D65[0])
    fy = _lab_f((m[1, 0] * r + m[1, 1] * g + m[1, 2] * b) / D65[1])
    fz = _lab_f((m[2, 0] * r + m[2, 1] * g + m[2, 2] * b) / D65[2])
    out = np.empty(a.shape, dtype=np.float64)
    out[..., 0] = 116.0 * fy - 16.0
    out[..., 1] = 500.0 * (fx - fy)
    out[..., 2] = 200.0 * (fy - fz)
    return out


def rgb2rgb(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The identity (the Color Thresholder's RGB space thresholds the uint8 values directly)."""
    return _as_rgb_u8(rgb)


def convert(rgb: NDArray[np.uint8], space: str) -> NDArray[Any]:
    """Convert (..., 3) uint8 RGB to ``space`` ("rgb", "hsv", "ycbcr" or "lab"), MATLAB units."""
    try:
        fn = _CONVERTERS[space]
    except KeyError:
        raise ValueError(
            f"unknown colour space {space!r} (expected one of {', '.join(SPACES)})"
        ) from None
    return fn(rgb)


_CONVERTERS: Final[dict[str, Any]] = {
    "rgb": rgb2rgb,
    "hsv": rgb2hsv,
    "ycbcr": rgb2ycbcr,
    "lab": rgb2lab,
}
