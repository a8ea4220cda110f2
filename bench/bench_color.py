"""Benchmark: dry-leaf masks in all four colour spaces per frame, three ways, side by side.

1. skimage-based reference: skimage conversions (+ round-half-up for YCbCr) and inclusive boxes;
2. tarspot's LutSegmenter (one 2**24-entry lookup for all four sets, MATLAB-exact);
3. OpenCV 8-bit conversions + ``cv2.inRange`` with the thresholds translated to 8-bit units
   (fast, inexact).

Pixel differences are counted against tarspot's float64 MATLAB reference
(``tarspot.color.ReferenceSegmenter``). Also reports the LUT build time, the disk-cache hit time
and the in-memory hit time.

Run:  python bench/bench_color.py            (4K, natural + random frame)
      python bench/bench_color.py --size 1080p --repeat 3
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from collections.abc import Callable

import cv2
import numpy as np

from tarspot.color import LutSegmenter, ReferenceSegmenter, paper_sets
from tarspot.color.lut import clear_memory_cache, get_lut

SIZES = {"4k": (2160, 3840), "1080p": (1080, 1920), "720p": (720, 1280)}


def natural_frame(h: int, w: int, seed: int = 1) -> np.ndarray:
    """A coherent field-like frame: canopy, tan/brown patches, soil, shading, sensor noise."""
    rng = np.random.default_rng(seed)
    sh, sw = h // 8, w // 8
    yy, xx = np.mgrid[0:sh, 0:sw].astype(np.float64)
    base = np.empty((sh, sw, 3))
    base[:] = (70, 120, 45)
    for _ in range(160):
        cy, cx, r = rng.uniform(0, sh), rng.uniform(0, sw), rng.uniform(3, 25)
        col = rng.choice(
            [
                (190, 160, 90),
                (150, 110, 60),
                (120, 95, 70),
                (210, 190, 120),
                (95, 80, 60),
                (40, 90, 30),
                (100, 150, 60),
            ]
        )
        base[(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] = col
    shade = 0.6 + 0.5 * (np.sin(xx / 17.0) * np.cos(yy / 11.0) + 1) / 2
    small = np.clip(base * shade[..., None], 0, 255).astype(np.uint8)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.int16)
    big += rng.integers(-8, 9, big.shape, dtype=np.int16)
    return np.clip(big, 0, 255).astype(np.uint8)


def skimage_masks(img: np.ndarray) -> dict[str, np.ndarray]:
    import skimage.color as sc

    rgb, hsv, ycc, lab = paper_sets()
    out = {"rgb": rgb.mask_values(img)}
    out["hsv"] = hsv.mask_values(sc.rgb2hsv(img))
    out["ycbcr"] = ycc.mask_values(np.floor(sc.rgb2ycbcr(img) + 0.5))
    out["lab"] = lab.mask_values(sc.rgb2lab(img))
    return out


def cv2_bounds() -> dict[str, tuple[tuple[int, ...], tuple[int, ...]]]:
    """The paper's sets in OpenCV 8-bit units (inclusive integer bounds)."""
    rgb, hsv, ycc, lab = paper_sets()

    def box(lo: list[float], hi: list[float]) -> tuple[tuple[int, ...], tuple[int, ...]]:
        return (
            tuple(max(0, math.ceil(v - 1e-9)) for v in lo),
            tuple(min(255, math.floor(v + 1e-9)) for v in hi),
        )

    hs = (180.0, 255.0, 255.0)
    # studio (MATLAB) -> OpenCV full range, channel order Y, Cr, Cb
    yf = [(v - 16) * 255 / 219 for v in (ycc.lo[0], ycc.hi[0])]
    cb = [(v - 128) * 255 / 224 + 128 for v in (ycc.lo[1], ycc.hi[1])]
    cr = [(v - 128) * 255 / 224 + 128 for v in (ycc.lo[2], ycc.hi[2])]
    return {
        "rgb": box(list(rgb.lo), list(rgb.hi)),
        "hsv": box([hsv.lo[k] * hs[k] for k in range(3)], [hsv.hi[k] * hs[k] for k in range(3)]),
        "ycbcr": box([yf[0], cr[0], cb[0]], [yf[1], cr[1], cb[1]]),
        "lab": box(
            [lab.lo[0] * 2.55, lab.lo[1] + 128, lab.lo[2] + 128],
            [lab.hi[0] * 2.55, lab.hi[1] + 128, lab.hi[2] + 128],
        ),
    }


_CV2 = cv2_bounds()


def cv2_masks(img: np.ndarray) -> dict[str, np.ndarray]:
    conv = {"hsv": cv2.COLOR_RGB2HSV, "ycbcr": cv2.COLOR_RGB2YCrCb, "lab": cv2.COLOR_RGB2Lab}
    out = {}
    for name, (lo, hi) in _CV2.items():
        src = img if name == "rgb" else cv2.cvtColor(img, conv[name])
        out[name] = cv2.inRange(src, np.array(lo, np.uint8), np.array(hi, np.uint8)) > 0
    return out


def timeit(fn: Callable[[np.ndarray], object], img: np.ndarray, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(img)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=sorted(SIZES), default="4k")
    ap.add_argument("--repeat", type=int, default=5, help="repeats of the fast methods (median)")
    ap.add_argument("--skimage-repeat", type=int, default=1)
    args = ap.parse_args()
    h, w = SIZES[args.size]
    print(f"frame {w}x{h}, cv2 threads {cv2.getNumThreads()}, sets: rgb hsv ycbcr lab (paper)")

    with tempfile.TemporaryDirectory() as cache:
        clear_memory_cache()
        t0 = time.perf_counter()
        get_lut(paper_sets(), cache_dir=cache)
        t_build = time.perf_counter() - t0
        clear_memory_cache()
        t0 = time.perf_counter()
        seg = LutSegmenter(paper_sets(), cache_dir=cache)
        t_disk = time.perf_counter() - t0
        t0 = time.perf_counter()
        LutSegmenter(paper_sets(), cache_dir=cache)
        t_mem = time.perf_counter() - t0
    print(
        f"LUT build {t_build:.2f} s | disk-cache hit {t_disk * 1e3:.0f} ms | "
        f"memory hit {t_mem * 1e3:.1f} ms"
    )

    ref_seg = ReferenceSegmenter(paper_sets())
    seg.masks(natural_frame(64, 64))  # compile the numba kernel outside the timings
    rng = np.random.default_rng(0)
    frames = {
        "natural": natural_frame(h, w),
        "random": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
    }
    for label, img in frames.items():
        t_ref = timeit(ref_seg.masks, img, 1)
        ref = ref_seg.masks(img)
        t_sk = timeit(skimage_masks, img, args.skimage_repeat)
        sk = skimage_masks(img)
        t_bits = timeit(seg.bits, img, args.repeat)
        t_lut = timeit(seg.masks, img, args.repeat)
        lut = seg.masks(img)
        t_cv = timeit(cv2_masks, img, args.repeat)
        cvm = cv2_masks(img)
        print(f"\n== {label} frame")
        print(f"{'method':<34}{'ms/frame':>10}   pixels != MATLAB reference (rgb hsv ycbcr lab)")
        rows = [
            ("tarspot float64 reference", t_ref, ref),
            ("skimage conversions + boxes", t_sk, sk),
            ("tarspot LUT (bits, all 4 sets)", t_bits, None),
            ("tarspot LUT (4 bool masks)", t_lut, lut),
            ("cv2 8-bit cvtColor + inRange", t_cv, cvm),
        ]
        for name, t, masks in rows:
            diff = (
                "  " + " ".join(f"{int(np.count_nonzero(masks[n] != ref[n])):>7}" for n in ref)
                if masks is not None
                else ""
            )
            print(f"{name:<34}{t * 1e3:>10.1f} {diff}")
        mask_px = " ".join(f"{int(ref[n].sum()):>7}" for n in ref)
        print(f"{'(reference mask pixels)':<34}{'':>10}   {mask_px}")
        print(
            f"skimage / LUT = {t_sk / t_lut:.1f}x (target >= 30x); LUT / cv2 8-bit = {t_lut / t_cv:.2f} "
            f"(target <= 2); LUT pixels different: {sum(int(np.count_nonzero(lut[n] != ref[n])) for n in ref)}"
        )


if __name__ == "__main__":
    main()
