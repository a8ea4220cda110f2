"""Colour maths, threshold sets, createMask.m round trips and the LUT segmenter vs the reference."""

from __future__ import annotations

import dataclasses
import os
import stat
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tarspot.color import LutSegmenter, ReferenceSegmenter, ThresholdSet, paper_sets, resolve_sets
from tarspot.color.lut import N_COLOURS, clear_memory_cache, colours, get_lut, lookup, lut_key
from tarspot.color.spaces import SRGB_TO_XYZ, convert, rgb2hsv, rgb2lab, rgb2ycbcr
from tarspot.color.thresholds import (
    ThresholdError,
    dumps_toml,
    load_thresholds,
    parse_createmask,
    parse_toml,
    to_createmask,
)
from tarspot.errors import FormatError, TarspotError

RNG_SEED = 20240611


def shared_lut_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One LUT cache dir for the whole run, shared by xdist workers (their base temps are siblings)."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    d = base / "lutcache-shared"
    d.mkdir(exist_ok=True)
    return d


@pytest.fixture(scope="session")
def lut_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_lut_cache(tmp_path_factory)


def shared_segmenter(cache: Path) -> LutSegmenter:
    """The paper-set LUT from ``cache``, built by the first worker only (others wait on a lock)."""
    import fcntl

    with open(cache / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not list(cache.glob(f"lut-v*-{lut_key(paper_sets())}.npz")):
                # a table an earlier test left in memory (from another cache dir) would be
                # returned without ever being written here, and the disk-cache tests need the file
                clear_memory_cache()
            return LutSegmenter(paper_sets(), cache_dir=cache)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def seg(lut_cache: Path) -> LutSegmenter:
    """One LUT of the paper's four sets per test run (built once, ~4 s)."""
    return shared_segmenter(lut_cache)


def real_looking(h: int = 480, w: int = 640, seed: int = 1) -> np.ndarray:
    """A smooth field-like image: green canopy, tan/brown dry patches, soil, sky, shading."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    base = np.zeros((h, w, 3))
    base[:] = (70, 120, 45)  # canopy green
    for _ in range(25):
        cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(8, 60)
        col = rng.choice(
            [(190, 160, 90), (150, 110, 60), (120, 95, 70), (210, 190, 120), (95, 80, 60)]
        )
        m = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        base[m] = col
    shade = 0.6 + 0.5 * (np.sin(xx / 37.0) * np.cos(yy / 23.0) + 1) / 2
    noise = rng.normal(0, 12, (h, w, 3))
    img = base * shade[..., None] + noise
    return np.clip(img, 0, 255).astype(np.uint8)


# --- golden conversion values ---------------------------------------------------------------


def test_lab_golden_values() -> None:
    got = rgb2lab(
        np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255], [0, 0, 0]], np.uint8)
    )
    expect = [
        (53.2408, 80.0925, 67.2032),  # MATLAB rgb2lab([1 0 0])
        (87.7347, -86.1827, 83.1793),
        (32.2970, 79.1875, -107.8602),
    ]
    np.testing.assert_allclose(got[:3], expect, atol=5e-5)
    assert tuple(got[3]) == (100.0, 0.0, 0.0)  # white is exact
    assert tuple(got[4]) == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(
        SRGB_TO_XYZ[0], [0.4124564391, 0.3575760776, 0.1804374833], atol=1e-10
    )
    np.testing.assert_allclose(SRGB_TO_XYZ.sum(axis=1), [0.95047, 1.0, 1.08883], atol=1e-12)


def test_hsv_golden_values() -> None:
    rgb = np.array(
        [
            [255, 0, 0],
            [0, 255, 0],
            [0, 0, 255],
            [255, 255, 0],
            [128, 128, 128],
            [0, 0, 0],
            [255, 0, 255],
            [10, 20, 200],
        ],
        np.uint8,
    )
    got = rgb2hsv(rgb)
    expect = [
        (0, 1, 1),
        (1 / 3, 1, 1),
        (2 / 3, 1, 1),
        (1 / 6, 1, 1),
        (0, 0, 128 / 255),
        (0, 0, 0),
        (5 / 6, 1, 1),
        ((4 + (10 - 20) / 190) / 6, 190 / 200, 200 / 255),
    ]
    np.testing.assert_allclose(got, expect, atol=1e-15)


def test_ycbcr_golden_values() -> None:
    rgb = np.array([[255, 255, 255], [0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    got = rgb2ycbcr(rgb)
    assert got.dtype == np.uint8
    # BT.601 studio range: Y 16..235, chroma 16..240
    assert got.tolist() == [
        [235, 128, 128],
        [16, 128, 128],
        [81, 90, 240],
        [145, 54, 34],
        [41, 240, 110],
    ]


def test_reference_agrees_with_skimage_where_the_notes_say() -> None:
    import skimage.color as sc

    rng = np.random.default_rng(RNG_SEED)
    x = rng.integers(0, 256, (20000, 3), dtype=np.uint8)
    assert np.abs(sc.rgb2lab(x) - rgb2lab(x)).max() < 0.006  # skimage's older matrix/constants
    assert np.abs(sc.rgb2hsv(x) - rgb2hsv(x)).max() < 1e-12
    ref = rgb2ycbcr(x).astype(np.int64)
    sk = np.floor(sc.rgb2ycbcr(x) + 0.5).astype(np.int64)
    assert np.abs(ref - sk).max() <= 1 and np.mean(ref != sk) < 1e-3  # only the .5 ties differ


def test_conversion_is_shape_independent() -> None:
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    for space in ("hsv", "ycbcr", "lab"):
        whole = convert(img, space)
        flat = convert(img.reshape(-1, 3), space).reshape(whole.shape)
        one = np.stack(
            [
                convert(img[i : i + 1, j : j + 1], space)[0, 0]
                for i, j in [(0, 0), (36, 52), (10, 20)]
            ]
        )
        assert np.array_equal(whole, flat)
        assert np.array_equal(one, np.stack([whole[0, 0], whole[36, 52], whole[10, 20]]))


# --- LUT vs reference ----------------------------------------------------------------------


def test_lut_counts_match_notes(seg: LutSegmenter) -> None:
    """Colours inside each paper set over the whole cube (measured independently in the notes)."""
    counts = [int(np.count_nonzero(seg.lut & (1 << i))) for i in range(4)]
    assert counts[1:] == [651_080, 827_353, 657_955]
    assert counts[0] == 130 * 152 * 81  # RGB box: R 126..255, G 104..255, B 0..80


def test_lut_equals_reference_whole_cube_ycbcr_rgb(seg: LutSegmenter) -> None:
    """All 2**24 colours as an image through the lookup kernel == the reference, for RGB/YCbCr."""
    rgb_set, _, ycc_set, _ = seg.sets
    step = 1 << 22
    for start in range(0, N_COLOURS, step):
        img = colours(start, start + step).reshape(1024, -1, 3)
        bits = seg.bits(img)
        assert np.array_equal((bits & 4) != 0, ycc_set.mask(img))
        assert np.array_equal((bits & 1) != 0, rgb_set.mask(img))


def test_lut_equals_reference_on_random_and_real_looking(seg: LutSegmenter) -> None:
    ref = ReferenceSegmenter(paper_sets())
    rng = np.random.default_rng(RNG_SEED)
    images = [rng.integers(0, 256, (300, 500, 3), dtype=np.uint8), real_looking()]
    # a non-contiguous view (e.g. a crop of a decoded frame)
    images.append(real_looking(seed=3)[::2, 10:-10])
    for img in images:
        a, b = seg.masks(img), ref.masks(img)
        assert list(a) == ["rgb", "hsv", "ycbcr", "lab"]
        for name in a:
            assert a[name].dtype == bool and a[name].shape == img.shape[:2]
            assert np.array_equal(a[name], b[name]), name
    # the real-looking image must exercise the masks, not be trivially empty
    m = seg.masks(images[1])
    assert all(0.001 < m[n].mean() < 0.9 for n in ("hsv", "ycbcr", "lab"))


def test_lut_lab_hsv_random_cube_samples(seg: LutSegmenter) -> None:
    rng = np.random.default_rng(7)
    keys = rng.integers(0, N_COLOURS, 2_000_000)
    rgb = np.stack([keys & 255, (keys >> 8) & 255, keys >> 16], axis=-1).astype(np.uint8)
    img = rgb.reshape(1000, 2000, 3)
    bits = seg.bits(img)
    _, hsv_set, _, lab_set = seg.sets
    assert np.array_equal((bits & 2) != 0, hsv_set.mask(img))
    assert np.array_equal((bits & 8) != 0, lab_set.mask(img))


def test_segmenters_satisfy_the_protocol(seg: LutSegmenter) -> None:
    from tarspot.color import Segmenter

    ref = ReferenceSegmenter(paper_sets())
    img = real_looking(64, 80)
    for s in (seg, ref):
        assert isinstance(s, Segmenter)
        before = img.copy()
        m = s.masks(img)
        assert tuple(m) == s.names == ("rgb", "hsv", "ycbcr", "lab")
        assert np.array_equal(img, before)  # input untouched
    bits = seg.bits(img)
    assert bits.dtype == np.uint8 and bits.shape == img.shape[:2]
    for i, n in enumerate(seg.names):
        assert np.array_equal((bits >> i) & 1 == 1, ref.masks(img)[n])
    with pytest.raises(ValueError, match="uint8 RGB"):
        seg.masks(img.astype(np.float32))


def test_numpy_lookup_matches_numba(seg: LutSegmenter) -> None:
    from tarspot.color.lut import _lookup_numpy

    img = real_looking(seed=5)
    assert np.array_equal(_lookup_numpy(img, seg.lut), lookup(img, seg.lut))


def test_lut_disk_cache_keyed_by_content(
    lut_cache: Path, seg: LutSegmenter, tmp_path: Path
) -> None:

    files = list(lut_cache.glob(f"lut-v*-{seg.key}.npz"))
    assert len(files) == 1
    clear_memory_cache()
    renamed = [s.with_name(f"x{s.name}") for s in paper_sets()]  # names do not change the key
    assert lut_key(renamed) == seg.key
    t0 = time.perf_counter()
    again = LutSegmenter(renamed, cache_dir=lut_cache)
    assert time.perf_counter() - t0 < 1.5  # cache hit, not a rebuild
    assert again.names == ("xrgb", "xhsv", "xycbcr", "xlab")
    assert np.array_equal(again.lut, seg.lut)
    assert len(list(lut_cache.glob(f"lut-v*-{seg.key}.npz"))) == 1
    # a subset of a table in memory is re-packed from it, bits in the new order
    lab_rgb = LutSegmenter([paper_sets()[3], paper_sets()[0]], cache_dir=tmp_path)
    assert np.array_equal(lab_rgb.lut, ((seg.lut >> 3) & 1) | ((seg.lut & 1) << 1))
    # a corrupt cache file is rebuilt, not trusted
    tiny = [ThresholdSet("g", "rgb", (0, 200, 0), (100, 255, 100))]
    get_lut(tiny, cache_dir=tmp_path)
    (f,) = tmp_path.glob(f"lut-v*-{lut_key(tiny)}.npz")
    f.write_bytes(b"not a zip")
    clear_memory_cache()
    lut = get_lut(tiny, cache_dir=tmp_path)
    assert int(np.count_nonzero(lut)) == 101 * 56 * 101
    with np.load(f) as z:  # and the cache was rewritten
        assert z["lut"].shape == (N_COLOURS,)


def test_segmenter_pickles_without_its_table(seg: LutSegmenter) -> None:
    import pickle

    blob = pickle.dumps(seg)
    assert len(blob) < 100_000  # the sets, not the 16 MiB table
    back = pickle.loads(blob)
    assert back.names == seg.names and np.array_equal(back.lut, seg.lut)
    img = real_looking(120, 160)
    assert all(np.array_equal(back.masks(img)[n], seg.masks(img)[n]) for n in seg.names)


def test_lut_unwritable_cache_dir_still_works(tmp_path: Path) -> None:
    if os.geteuid() == 0:
        # root ignores permissions: use a path under a regular file instead
        blocker = tmp_path / "file"
        blocker.write_text("x")
        cache = blocker / "sub"
    else:
        cache = tmp_path / "ro"
        cache.mkdir()
        cache.chmod(stat.S_IRUSR | stat.S_IXUSR)
    s = ThresholdSet("tiny", "rgb", (0, 0, 0), (10, 10, 10))
    clear_memory_cache()
    seg = LutSegmenter([s], cache_dir=cache)
    img = np.array([[[5, 5, 5], [11, 0, 0]]], np.uint8)
    assert seg.masks(img)["tiny"].tolist() == [[True, False]]


# --- threshold semantics ---------------------------------------------------------------------


def test_inclusive_bounds_at_the_edges() -> None:
    s = paper_sets()[0]  # R >= 126, G >= 104, B <= 80
    img = np.array([[[126, 104, 80], [125, 104, 80], [126, 103, 80], [126, 104, 81]]], np.uint8)
    assert s.mask(img).tolist() == [[True, False, False, False]]


def test_hue_wrap_and_invert(lut_cache: Path) -> None:
    red = ThresholdSet("red", "hsv", (0.9, 0.5, 0.3), (0.1, 1.0, 1.0), hue_wrap=True)
    not_red = dataclasses.replace(red, name="notred", invert=True)
    img = np.array(
        [[[255, 0, 0], [255, 0, 60], [255, 60, 0], [0, 255, 0], [128, 128, 128], [255, 0, 200]]],
        np.uint8,
    )
    # hues: 0, 0.961, 0.039, 0.333, gray(0 but S=0), 0.869
    expect = [True, True, True, False, False, False]
    assert red.mask(img)[0].tolist() == expect
    assert not_red.mask(img)[0].tolist() == [not e for e in expect]
    seg = LutSegmenter([red, not_red], cache_dir=lut_cache)
    m = seg.masks(img)
    assert m["red"][0].tolist() == expect and m["notred"][0].tolist() == [not e for e in expect]
    rng = np.random.default_rng(3)
    big = rng.integers(0, 256, (200, 300, 3), dtype=np.uint8)
    ref = ReferenceSegmenter([red, not_red]).masks(big)
    got = seg.masks(big)
    assert np.array_equal(got["red"], ref["red"]) and np.array_equal(got["notred"], ~ref["red"])


def _widen(
    lo: float, hi: float, d1: float, d2: float, rng: tuple[float, float]
) -> tuple[float, float]:
    return max(rng[0], lo - d1), min(rng[1], hi + d2)


_SPACE_RANGES = {
    "rgb": [(0, 255)] * 3,
    "hsv": [(0, 1)] * 3,
    "ycbcr": [(0, 255)] * 3,
    "lab": [(0, 100), (-128, 128), (-128, 128)],
}
_PROBE = np.random.default_rng(11).integers(0, 256, (4000, 3), dtype=np.uint8)
_PROBE_VALUES = {s: convert(_PROBE, s) for s in _SPACE_RANGES}


@settings(max_examples=150, deadline=None)
@given(
    space=st.sampled_from(sorted(_SPACE_RANGES)),
    fr=st.lists(st.floats(0, 1), min_size=6, max_size=6),
    dl=st.lists(st.floats(0, 1), min_size=6, max_size=6),
    wrap=st.booleans(),
)
def test_widening_bounds_never_removes_pixels(space, fr, dl, wrap) -> None:
    rngs = _SPACE_RANGES[space]
    lo, hi, lo2, hi2 = [], [], [], []
    for k in range(3):
        a, b = rngs[k]
        x, y = sorted((a + fr[2 * k] * (b - a), a + fr[2 * k + 1] * (b - a)))
        use_wrap = wrap and space == "hsv" and k == 0
        if use_wrap:
            x, y = y, x  # lo >= hi: range through red
            nx, ny = max(a, x - dl[2 * k] * 0.3), min(b, y + dl[2 * k + 1] * 0.3)
            if nx < ny:  # widened past each other: the full circle
                nx, ny = ny, ny
        else:
            nx, ny = _widen(x, y, dl[2 * k] * (b - a), dl[2 * k + 1] * (b - a), (a, b))
        lo.append(x), hi.append(y), lo2.append(nx), hi2.append(ny)
    w = wrap and space == "hsv"
    narrow = ThresholdSet("n", space, tuple(lo), tuple(hi), hue_wrap=w)
    wide = ThresholdSet("w", space, tuple(lo2), tuple(hi2), hue_wrap=w)
    v = _PROBE_VALUES[space]
    a_m, b_m = narrow.mask_values(v), wide.mask_values(v)
    assert not np.any(a_m & ~b_m)


# --- TOML schema -----------------------------------------------------------------------------


def test_paper_sets_as_published() -> None:
    rgb, hsv, ycc, lab = paper_sets()
    assert (rgb.lo, rgb.hi) == ((126, 104, 0), (255, 255, 80))
    assert (hsv.lo, hsv.hi) == ((0.096, 0.243, 0.222), (0.153, 0.944, 0.944))
    assert (ycc.lo, ycc.hi) == ((70, 72, 136), (225, 109, 163))
    assert (lab.lo, lab.hi) == ((38.49, -10.353, 19.622), (100, 19.622, 55.531))
    assert "19.622" in lab.provenance and all(s.provenance for s in (rgb, hsv, ycc, lab))
    assert resolve_sets(None) == resolve_sets("paper") == paper_sets()
    assert resolve_sets("rgb,lab") == (rgb, lab)


def test_toml_round_trip_and_errors(tmp_path: Path) -> None:
    for s in paper_sets():
        back = parse_toml(dumps_toml(s), source=s.source)
        assert back == s
    good = dumps_toml(paper_sets()[3])
    cases = {
        "L = [38.49, 100]": ("L = [38.49, 101]", "outside [0, 100]"),
        'space = "lab"': ('space = "xyz"', "space"),
        "a = [-10.353, 19.622]": ("a = [19.7, 19.622]", "min 19.7 > max 19.622"),
        "b = [19.622, 55.531]": ('b = [19.622, "x"]', "bounds.b"),
        "invert = false": ("invert = false\ncolour = 1", "unknown key 'colour'"),
    }
    for old, (new, needle) in cases.items():
        p = tmp_path / "bad.toml"
        p.write_text(good.replace(old, new))
        with pytest.raises(ThresholdError) as e:
            load_thresholds(p)
        assert str(p) in str(e.value) and needle in str(e.value), str(e.value)
    p = tmp_path / "missing.toml"
    p.write_text(good.replace("b = [19.622, 55.531]\n", ""))
    with pytest.raises(ThresholdError, match=r"missing key 'bounds\.b'"):
        load_thresholds(p)
    p.write_text("name = [")
    with pytest.raises(ThresholdError, match="not valid TOML"):
        load_thresholds(p)
    with pytest.raises(ThresholdError, match="hue_wrap"):
        ThresholdSet("h", "hsv", (0.9, 0, 0), (0.1, 1, 1))
    with pytest.raises(ThresholdError, match="only meaningful"):
        ThresholdSet("h", "lab", (50, 0, 0), (40, 1, 1), hue_wrap=True)
    with pytest.raises(ThresholdError, match="unique"):
        resolve_sets([paper_sets()[0], paper_sets()[0]])


# --- createMask.m ----------------------------------------------------------------------------
# Fixtures written for these tests in the layout of the app's generated code (not MathWorks text).

GEN_LAB = """function [BW,maskedRGBImage] = createMask(RGB)
%createMask  Threshold RGB image using auto-generated code from colorThresholder app.
%  Test fixture written for tarspot in the generator's layout.
% Auto-generated by colorThresholder app on 02-Mar-2021
%------------------------------------------------------

% Convert RGB image to chosen color space
I = rgb2lab(RGB);

% Define thresholds for channel 1 based on histogram settings
channel1Min = 38.490;
channel1Max = 100.000;

% Define thresholds for channel 2 based on histogram settings
channel2Min = -10.353;
channel2Max = 19.622;

% Define thresholds for channel 3 based on histogram settings
channel3Min = 19.622;
channel3Max = 55.531;

% Create mask based on chosen histogram thresholds
sliderBW = (I(:,:,1) >= channel1Min ) & (I(:,:,1) <= channel1Max) & ...
    (I(:,:,2) >= channel2Min ) & (I(:,:,2) <= channel2Max) & ...
    (I(:,:,3) >= channel3Min ) & (I(:,:,3) <= channel3Max);
BW = sliderBW;

% Initialize output masked image based on input image.
maskedRGBImage = RGB;

% Set background pixels where BW is false to zero.
maskedRGBImage(repmat(~BW,[1 1 3])) = 0;

end
"""

GEN_HSV_WRAP_INVERT = """function [BW,maskedRGBImage] = createMask(RGB)
% fixture: hue range through red, inverted
I = rgb2hsv(RGB);
channel1Min = 0.964;
channel1Max = 0.042;
channel2Min = 0.300;
channel2Max = 1.000;
channel3Min = 0.250;
channel3Max = 1.000;
sliderBW = ( (I(:,:,1) >= channel1Min) | (I(:,:,1) <= channel1Max) ) & ...
    (I(:,:,2) >= channel2Min ) & (I(:,:,2) <= channel2Max) & ...
    (I(:,:,3) >= channel3Min ) & (I(:,:,3) <= channel3Max);
BW = sliderBW;

% Invert mask
BW = ~BW;
maskedRGBImage = RGB;
maskedRGBImage(repmat(~BW,[1 1 3])) = 0;
end
"""

OLD_STYLE_YCBCR = """function [BW,maskedRGBImage] = createMask(RGB)
%  The colorspace and minimum/maximum values for each channel were set in the App (fixture).
I = rgb2ycbcr(RGB);
channel1Min = 70.000;
channel1Max = 225.000;
channel2Min = 72.000;
channel2Max = 109.000;
channel3Min = 136.000;
channel3Max = 163.000;
BW = (I(:,:,1) >= channel1Min ) & (I(:,:,1) <= channel1Max) & ...
    (I(:,:,2) >= channel2Min ) & (I(:,:,2) <= channel2Max) & ...
    (I(:,:,3) >= channel3Min ) & (I(:,:,3) <= channel3Max);
maskedRGBImage = RGB;
maskedRGBImage(repmat(~BW,[1 1 3])) = 0;
"""

HAND_EDITED_TWO = """function [BW,maskedRGBImage] = createMaskRed(pic)
I = rgb2hsv(pic);
channel1MinR = 0.950;  % was 0.940
channel1MaxR = 0.050;
channel2MinR = 0.4;
channel2MaxR = 1;
channel3MinR = 0.2;
channel3MaxR = 1.000; %1.000
BW = ( (I(:,:,1) >= channel1MinR) | (I(:,:,1) <= channel1MaxR) ) & ...
    (I(:,:,2) >= channel2MinR ) & (I(:,:,2) <= channel2MaxR) & ...
    (I(:,:,3) >= channel3MinR ) & (I(:,:,3) <= channel3MaxR);
end

function [BW,maskedRGBImage] = dryRGB(originalImage)
I = originalImage;
channel1Min = 126;
channel1Max = 255;
channel2Min = 104.000;
channel2Max = 255.000;
channel3Min = 0;
channel3Max = 80;
BW = (I(:,:,1) > 125 ) & (I(:,:,1) <= channel1Max) & ...
    (I(:,:,2) >= channel2Min ) & (I(:,:,2) <= channel2Max) & ...
    (I(:,:,3) >= channel3Min ) & (I(:,:,3) < 81);
end
"""

DOUBLE_RGB = """function [BW,maskedRGBImage] = createMask(RGB)
RGB(isnan(RGB)) = 0;
RGB(RGB==Inf) = 1;
RGB(RGB==-Inf) = 0;
RGB = mat2gray(RGB);
I = RGB;
channel1Min = 0.494;
channel1Max = 1.000;
channel2Min = 0.408;
channel2Max = 1.000;
channel3Min = 0.000;
channel3Max = 0.314;
sliderBW = (I(:,:,1) >= channel1Min ) & (I(:,:,1) <= channel1Max) & ...
    (I(:,:,2) >= channel2Min ) & (I(:,:,2) <= channel2Max) & ...
    (I(:,:,3) >= channel3Min ) & (I(:,:,3) <= channel3Max);
BW = sliderBW;
"""

POLYGON = GEN_LAB.replace(
    "BW = sliderBW;",
    "I = double(I);\n[m,n,~] = size(I);\npolyBW = false([m,n]);\nJ = rotateColorSpace(I);\n"
    "polyBW = applyPolygons(J,polyBW);\nBW = sliderBW & polyBW;",
)


def test_createmask_generator_format() -> None:
    (s,) = parse_createmask(GEN_LAB, source="createMask.m")
    assert s.space == "lab" and s.lo == (38.49, -10.353, 19.622) and s.hi == (100, 19.622, 55.531)
    assert not s.hue_wrap and not s.invert
    assert s.mask_values is not None and s.key() == paper_sets()[3].key()


def test_createmask_wrap_invert_old_and_hand_edited() -> None:
    (h,) = parse_createmask(GEN_HSV_WRAP_INVERT)
    assert h.space == "hsv" and h.hue_wrap and h.invert and h.lo[0] == 0.964 and h.hi[0] == 0.042
    (y,) = parse_createmask(OLD_STYLE_YCBCR)
    assert y.key() == paper_sets()[2].key()
    red, rgb = parse_createmask(HAND_EDITED_TWO, source="mine.m")
    assert red.name == "createMaskRed" and red.hue_wrap and red.lo == (0.95, 0.4, 0.2)
    assert rgb.name == "dryRGB" and rgb.space == "rgb"
    assert rgb.key() == paper_sets()[0].key()  # "> 125" == ">= 126", "< 81" == "<= 80" on integers
    direct = "function BW = dryDirect(im)\nBW = im(:,:,1) >= 126 & im(:,:,1) <= 255 & im(:,:,2) >= 104 & ...\n"
    direct += "    im(:,:,2) <= 255 & im(:,:,3) >= 0 & im(:,:,3) <= 80;\nend\n"
    (dd,) = parse_createmask(direct)
    assert dd.name == "dryDirect" and dd.key() == paper_sets()[0].key()
    (d,) = parse_createmask(DOUBLE_RGB)
    assert d.space == "rgb"
    np.testing.assert_allclose(d.lo, (0.494 * 255, 0.408 * 255, 0))
    np.testing.assert_allclose(d.hi, (255, 255, 0.314 * 255))


def test_createmask_rejections() -> None:
    with pytest.raises(FormatError, match="polygon"):
        parse_createmask(POLYGON, source="poly.m")
    missing = GEN_LAB.replace("channel2Max = 19.622;\n", "")
    with pytest.raises(FormatError, match="channel2Max"):
        parse_createmask(missing, source="m.m")
    broken = GEN_LAB.replace("channel3Min = 19.622;", "channel3Min = ;")
    with pytest.raises(TarspotError, match="channel3Min"):
        parse_createmask(broken, source="m.m")
    no_wrap = GEN_HSV_WRAP_INVERT.replace(
        "( (I(:,:,1) >= channel1Min) | (I(:,:,1) <= channel1Max) )",
        "(I(:,:,1) >= channel1Min ) & (I(:,:,1) <= channel1Max)",
    )
    with pytest.raises(FormatError, match="wrap-around"):
        parse_createmask(no_wrap)
    with pytest.raises(FormatError):
        parse_createmask("x = 1;\n")


def test_createmask_round_trip(tmp_path: Path) -> None:
    """import -> export -> import gives the same sets, for every fixture form."""
    sets = [
        *parse_createmask(GEN_LAB),
        *parse_createmask(GEN_HSV_WRAP_INVERT),
        *parse_createmask(OLD_STYLE_YCBCR),
        *parse_createmask(HAND_EDITED_TWO, source="x.m"),
        *parse_createmask(DOUBLE_RGB),
        ThresholdSet("fine", "lab", (38.4918, -10.35, 19.6234567), (98.643, 19.62186, 55.526)),
    ]
    for s in sets:
        text = to_createmask(s)
        (back,) = parse_createmask(text)
        assert back.key() == s.key(), (s, back)
        assert (back.lo, back.hi, back.hue_wrap, back.invert) == (s.lo, s.hi, s.hue_wrap, s.invert)
        p = tmp_path / f"createMask_{s.name}.m"
        from tarspot.color.thresholds import save_createmask

        save_createmask(s, p)
        assert f"function [BW,maskedRGBImage] = createMask_{s.name}(RGB)" in p.read_text()
        assert load_thresholds(p).key() == s.key()
    assert "channel1Min = 38.490;" in to_createmask(paper_sets()[3])  # the app's 3 decimals


def test_resolve_sets_from_files_and_dirs(tmp_path: Path) -> None:
    (tmp_path / "a.m").write_text(GEN_LAB)
    (tmp_path / "b.toml").write_text(dumps_toml(paper_sets()[1].with_name("b")))
    sets = resolve_sets(tmp_path)
    assert [s.name for s in sets] == ["a", "b"]
    assert resolve_sets([tmp_path / "a.m", "rgb"])[1] == paper_sets()[0]
    with pytest.raises(TarspotError, match="no such file"):
        resolve_sets(tmp_path / "none.toml")
    with pytest.raises(ThresholdError, match="neither a file nor a shipped"):
        resolve_sets("xyz")
    with pytest.raises(ThresholdError, match="choose one"):
        (tmp_path / "two.m").write_text(HAND_EDITED_TWO)
        load_thresholds(tmp_path / "two.m")
    assert load_thresholds(tmp_path / "two.m", function="dryRGB").space == "rgb"


@st.composite
def threshold_sets(draw: st.DrawFn) -> ThresholdSet:
    space = draw(st.sampled_from(sorted(_SPACE_RANGES)))
    lo, hi = [], []
    for a, b in _SPACE_RANGES[space]:
        x = draw(st.floats(a, b, allow_nan=False))
        y = draw(st.floats(a, b, allow_nan=False))
        if space in ("rgb", "ycbcr") and draw(st.booleans()):
            x, y = float(round(x)), float(round(y))
        lo.append(min(x, y)), hi.append(max(x, y))
    wrap = space == "hsv" and draw(st.booleans())
    if wrap:
        lo[0], hi[0] = hi[0], lo[0]
    return ThresholdSet("s", space, tuple(lo), tuple(hi), hue_wrap=wrap, invert=draw(st.booleans()))


@settings(max_examples=200, deadline=None)
@given(s=threshold_sets())
@example(s=ThresholdSet("s", "rgb", (0.2, 0.0, 0.5), (0.8, 1.0, 0.9)))
@example(s=ThresholdSet("s", "lab", (0.0, 0.0, -0.0), (0.0, 0.0, -0.0)))  # -0.0 is 0.0
@example(
    s=ThresholdSet("s", "hsv", (0.964, 0.3, 0.25), (0.042, 1.0, 1.0), hue_wrap=True, invert=True)
)
def test_createmask_and_toml_round_trip_any_set(s: ThresholdSet) -> None:
    (back,) = parse_createmask(to_createmask(s))
    assert (back.space, back.lo, back.hi, back.hue_wrap, back.invert) == (
        s.space,
        s.lo,
        s.hi,
        s.hue_wrap,
        s.invert,
    )
    again = parse_toml(dumps_toml(s))
    assert again.key() == s.key()
