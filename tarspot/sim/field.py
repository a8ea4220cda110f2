"""Procedural, seeded maize field: TOML config, raster tiles generated on demand, disease truth.

The field is a rectangle of maize rows in the local NED frame of the simulation (ground at
``down_m = 0``). Nothing is stored for the whole field: every plant, weed, residue piece and
soil texel is a pure function of ``(seed, its integer index)``, so any window can be rasterised
independently and neighbouring windows agree texel for texel. Outside the rectangle is bare soil
(headland).

Two layers are rasterised (north-up arrays, row ``y`` = north, column ``x`` = east):

* **canopy** - maize leaves at the canopy plane (``Crop.canopy_plane_m`` above the ground):
  RGB + coverage alpha, plus (optionally) a class map (``CLASS_*``) and the diseased-plant id.
* **soil** - bare soil with moisture-dependent colour and clod texture, crop residue (straw
  pieces from last season) and weeds, darkened under the canopy (ambient shade).

Colours are sRGB uint8 under a neutral sky; sun, clouds and white balance are applied by the
renderer (:mod:`tarspot.sim.render`). Dry (diseased) tissue colours are drawn in CIE Lab from a
straw-to-tan distribution that straddles the paper's Lab box, so the paper's thresholds work
imperfectly (Lab best, RGB poor, residue/soil partly caught) - see ``docs/field_and_render.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import threading
import tomllib
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numba
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from tarspot.errors import FormatError, InputError

log = logging.getLogger(__name__)

CLASS_NONE = 0
CLASS_GREEN = 1
CLASS_DRY = 2
CLASS_SPECK = 3  # tar spot stroma on green tissue
CLASS_DRY_SPECK = 4  # stroma on dry tissue (part of the dry-leaf area, but black)

#: Built-in field files under ``tarspot/sim/fields/``.
BUILTIN_FIELDS = ("default", "small", "large")

# growth stage -> (canopy height m, visible leaves, longest leaf m, leaf width m, greenness)
_STAGES: dict[str, tuple[float, int, float, float, float]] = {
    "V6": (0.45, 6, 0.45, 0.060, 1.00),
    "V8": (0.70, 8, 0.55, 0.070, 1.00),
    "V10": (1.00, 10, 0.65, 0.080, 1.00),
    "V12": (1.30, 11, 0.75, 0.085, 1.00),
    "V14": (1.60, 12, 0.80, 0.090, 0.98),
    "VT": (2.20, 13, 0.85, 0.095, 0.97),
    "R1": (2.30, 13, 0.85, 0.095, 0.96),
    "R2": (2.30, 13, 0.85, 0.095, 0.95),
    "R3": (2.30, 13, 0.85, 0.095, 0.93),
    "R4": (2.30, 13, 0.85, 0.095, 0.90),
    "R5": (2.30, 13, 0.85, 0.095, 0.85),
}


# ---------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class Layout:
    """Where the field is and how it is planted.

    ``center_north_m/center_east_m``: field centre, local NED metres; ``length_m`` along the
    rows, ``width_m`` across; ``row_azimuth_deg`` row direction clockwise from north;
    ``row_spacing_m`` (0.76 m = 30 in); ``plant_spacing_m`` within a row; ``gap_frac`` missing
    plants.
    """

    center_north_m: float = 0.0
    center_east_m: float = 0.0
    length_m: float = 120.0
    width_m: float = 60.0
    row_azimuth_deg: float = 0.0
    row_spacing_m: float = 0.76
    plant_spacing_m: float = 0.18
    gap_frac: float = 0.03


@dataclass(frozen=True)
class Crop:
    """Plant size from the growth stage (``V6`` .. ``R5``); any value may be overridden."""

    growth_stage: str = "R2"
    canopy_height_m: float | None = None
    leaves: int | None = None
    leaf_length_m: float | None = None
    leaf_width_m: float | None = None

    def _stage(self) -> tuple[float, int, float, float, float]:
        return _STAGES[self.growth_stage]

    @property
    def height_m(self) -> float:
        """Canopy (plant) height, metres."""
        return self._stage()[0] if self.canopy_height_m is None else self.canopy_height_m

    @property
    def canopy_plane_m(self) -> float:
        """Height of the plane the visible leaves are rendered on (0.8 x plant height)."""
        return 0.8 * self.height_m

    @property
    def n_leaves(self) -> int:
        return self._stage()[1] if self.leaves is None else self.leaves

    @property
    def max_leaf_m(self) -> float:
        return self._stage()[2] if self.leaf_length_m is None else self.leaf_length_m

    @property
    def leaf_w_m(self) -> float:
        return self._stage()[3] if self.leaf_width_m is None else self.leaf_width_m


@dataclass(frozen=True)
class Soil:
    """Soil colour (dry, sRGB), ``moisture`` 0 dry .. 1 wet (darker), clod ``roughness`` 0..1."""

    color_rgb: tuple[float, float, float] = (147.0, 116.0, 83.0)
    moisture: float = 0.25
    roughness: float = 0.5


@dataclass(frozen=True)
class Weeds:
    """Broadleaf weeds between rows: count per m^2, size, fraction yellowed (false positives)."""

    density_m2: float = 0.3
    size_m: float = 0.12
    senescent_frac: float = 0.25


@dataclass(frozen=True)
class Residue:
    """Last season's crop residue on the soil: area fraction covered and piece length."""

    cover_frac: float = 0.04
    piece_length_m: float = 0.25


@dataclass(frozen=True)
class Illumination:
    """Sun, cloud shadows and camera white balance (applied by the renderer).

    ``cloud_cover`` 0..1 fraction of ground in cloud shadow, ``cloud_scale_m`` typical shadow
    size, clouds drift at ``cloud_speed_m_s`` toward ``cloud_direction_deg``;
    ``cloud_shadow`` = brightness lost in a shadow; ``white_balance_rgb`` per-channel gains of
    the camera's white balance error, slowly wandering by ``wb_drift`` (relative);
    ``exposure`` overall gain.
    """

    sun_elevation_deg: float = 55.0
    sun_azimuth_deg: float = 150.0
    cloud_cover: float = 0.3
    cloud_scale_m: float = 40.0
    cloud_speed_m_s: float = 3.0
    cloud_direction_deg: float = 60.0
    cloud_shadow: float = 0.45
    white_balance_rgb: tuple[float, float, float] = (1.04, 1.0, 0.95)
    wb_drift: float = 0.02
    exposure: float = 1.0


@dataclass(frozen=True)
class Disease:
    """Tar spot: ``n_plants`` diseased plants in ``n_patches`` patches of ``patch_radius_m``
    (``scattered_frac`` of them anywhere), severity ~ N(mean, sd) clipped to [0.05, 1]
    (fraction of the plant's leaf area dried, from the bottom leaves up), ``speck_density``
    fraction of diseased tissue texels showing black stromata at severity 1.
    """

    n_plants: int = 40
    n_patches: int = 3
    patch_radius_m: float = 5.0
    scattered_frac: float = 0.15
    severity_mean: float = 0.5
    severity_sd: float = 0.2
    speck_density: float = 0.12


@dataclass(frozen=True)
class FieldConfig:
    """A whole field description (the TOML file's tables)."""

    name: str = "field"
    seed: int = 1
    layout: Layout = field(default_factory=Layout)
    crop: Crop = field(default_factory=Crop)
    soil: Soil = field(default_factory=Soil)
    weeds: Weeds = field(default_factory=Weeds)
    residue: Residue = field(default_factory=Residue)
    illumination: Illumination = field(default_factory=Illumination)
    disease: Disease = field(default_factory=Disease)

    @classmethod
    def load(cls, spec: str | os.PathLike[str] | FieldConfig | None = None) -> FieldConfig:
        """A built-in name (``"default"``, ``"small"``, ``"large"``), a TOML path, or a config."""
        if spec is None:
            spec = "default"
        if isinstance(spec, FieldConfig):
            return spec
        text = str(spec)
        if text in BUILTIN_FIELDS and not Path(text).exists():
            ref = Path(__file__).with_name("fields") / f"{text}.toml"
            return cls.from_dict(tomllib.loads(ref.read_text(encoding="utf-8")), f"field {text}")
        path = Path(text)
        if not path.exists():
            raise InputError(
                f"field {text!r}: no such file and not a built-in field ({', '.join(BUILTIN_FIELDS)})"
            )
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read field file {path}: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise FormatError(f"field file {path}: not valid TOML: {exc}") from exc
        return cls.from_dict(data, f"field file {path}")

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "field") -> FieldConfig:
        """Validate a mapping shaped like the TOML file; errors name the offending key."""
        top = dict(data.get("field", {})) if isinstance(data.get("field"), dict) else {}
        if "field" in data and not isinstance(data["field"], dict):
            raise FormatError(f"{where}: key 'field' must be a table")
        sections = {
            "layout": Layout,
            "crop": Crop,
            "soil": Soil,
            "weeds": Weeds,
            "residue": Residue,
            "illumination": Illumination,
            "disease": Disease,
        }
        unknown = sorted(set(data) - set(sections) - {"field"})
        if unknown:
            raise FormatError(f"{where}: unknown table {unknown[0]!r}")
        for key in list(top):
            if key not in ("name", "seed"):
                raise FormatError(f"{where}: unknown key 'field.{key}' (allowed: name, seed)")
        name = top.get("name", "field")
        if not isinstance(name, str):
            raise FormatError(f"{where}: key 'field.name' must be a string")
        seed = top.get("seed", 1)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise FormatError(f"{where}: key 'field.seed' must be a non-negative integer")
        parts: dict[str, Any] = {}
        for sec, klass in sections.items():
            raw = data.get(sec, {})
            if not isinstance(raw, dict):
                raise FormatError(f"{where}: key {sec!r} must be a table")
            parts[sec] = _build_section(klass, raw, f"{where}: key '{sec}.", where)
        cfg = cls(name=name, seed=seed, **parts)
        cfg.validate(where)
        return cfg

    def validate(self, where: str = "field") -> None:
        """Range checks; raise :class:`FormatError` naming the key."""
        lay, crop, d = self.layout, self.crop, self.disease

        def need(ok: bool, key: str, what: str) -> None:
            if not ok:
                raise FormatError(f"{where}: key {key!r} {what}")

        need(lay.length_m > 0 and lay.width_m > 0, "layout.length_m", "and width_m must be > 0")
        need(lay.length_m * lay.width_m <= 400_000, "layout.length_m", "x width_m must be <= 40 ha")
        need(0.3 <= lay.row_spacing_m <= 2.0, "layout.row_spacing_m", "must be in 0.3..2.0 m")
        need(0.05 <= lay.plant_spacing_m <= 1.0, "layout.plant_spacing_m", "must be in 0.05..1 m")
        need(0 <= lay.gap_frac < 1, "layout.gap_frac", "must be in [0, 1)")
        need(
            crop.growth_stage in _STAGES,
            "crop.growth_stage",
            f"must be one of {', '.join(_STAGES)}",
        )
        need(0.1 <= crop.height_m <= 4.0, "crop.canopy_height_m", "must be in 0.1..4 m")
        need(2 <= crop.n_leaves <= 24, "crop.leaves", "must be in 2..24")
        need(0.1 <= crop.max_leaf_m <= 1.5, "crop.leaf_length_m", "must be in 0.1..1.5 m")
        need(0.01 <= crop.leaf_w_m <= 0.2, "crop.leaf_width_m", "must be in 0.01..0.2 m")
        need(len(self.soil.color_rgb) == 3, "soil.color_rgb", "must be 3 numbers 0..255")
        need(all(0 <= c <= 255 for c in self.soil.color_rgb), "soil.color_rgb", "must be 0..255")
        need(0 <= self.soil.moisture <= 1, "soil.moisture", "must be in 0..1")
        need(0 <= self.soil.roughness <= 1, "soil.roughness", "must be in 0..1")
        need(0 <= self.weeds.density_m2 <= 20, "weeds.density_m2", "must be in 0..20")
        need(0.01 <= self.weeds.size_m <= 1, "weeds.size_m", "must be in 0.01..1 m")
        need(0 <= self.weeds.senescent_frac <= 1, "weeds.senescent_frac", "must be in 0..1")
        need(0 <= self.residue.cover_frac <= 0.5, "residue.cover_frac", "must be in 0..0.5")
        need(
            0.02 <= self.residue.piece_length_m <= 1,
            "residue.piece_length_m",
            "must be in 0.02..1 m",
        )
        il = self.illumination
        need(5 <= il.sun_elevation_deg <= 90, "illumination.sun_elevation_deg", "must be in 5..90")
        need(0 <= il.cloud_cover <= 1, "illumination.cloud_cover", "must be in 0..1")
        need(il.cloud_scale_m > 1, "illumination.cloud_scale_m", "must be > 1 m")
        need(0 <= il.cloud_shadow < 1, "illumination.cloud_shadow", "must be in [0, 1)")
        need(len(il.white_balance_rgb) == 3, "illumination.white_balance_rgb", "must be 3 gains")
        need(
            all(0.5 <= g <= 2 for g in il.white_balance_rgb),
            "illumination.white_balance_rgb",
            "gains must be in 0.5..2",
        )
        need(0 <= il.wb_drift <= 0.3, "illumination.wb_drift", "must be in 0..0.3")
        need(0.2 <= il.exposure <= 3, "illumination.exposure", "must be in 0.2..3")
        need(0 <= d.n_plants <= 100_000, "disease.n_plants", "must be in 0..100000")
        need(d.n_patches >= 0, "disease.n_patches", "must be >= 0")
        need(d.patch_radius_m > 0, "disease.patch_radius_m", "must be > 0")
        need(0 <= d.scattered_frac <= 1, "disease.scattered_frac", "must be in 0..1")
        need(0 < d.severity_mean <= 1, "disease.severity_mean", "must be in (0, 1]")
        need(d.severity_sd >= 0, "disease.severity_sd", "must be >= 0")
        need(0 <= d.speck_density <= 1, "disease.speck_density", "must be in 0..1")

    def to_dict(self) -> dict[str, Any]:
        """TOML-ready mapping (``None`` overrides omitted)."""
        out: dict[str, Any] = {"field": {"name": self.name, "seed": self.seed}}
        for sec in ("layout", "crop", "soil", "weeds", "residue", "illumination", "disease"):
            d = dataclasses.asdict(getattr(self, sec))
            out[sec] = {
                k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None
            }
        return out


def _build_section(klass: type, raw: dict[str, Any], prefix: str, where: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(klass)}
    kwargs: dict[str, Any] = {}
    for key, val in raw.items():
        if key not in fields:
            raise FormatError(f"{prefix}{key}' is unknown (allowed: {', '.join(fields)})")
        default = fields[key].default
        if isinstance(default, tuple):
            if not isinstance(val, list) or not all(_is_num(x) for x in val):
                raise FormatError(f"{prefix}{key}' must be a list of numbers, got {val!r}")
            kwargs[key] = tuple(float(x) for x in val)
        elif isinstance(default, str):
            if not isinstance(val, str):
                raise FormatError(f"{prefix}{key}' must be a string, got {val!r}")
            kwargs[key] = val
        elif isinstance(default, bool):
            raise AssertionError("no boolean keys")
        elif isinstance(default, int) and not isinstance(default, bool) and klass is not Crop:
            if isinstance(val, bool) or not isinstance(val, int):
                raise FormatError(f"{prefix}{key}' must be an integer, got {val!r}")
            kwargs[key] = val
        elif key == "leaves":
            if isinstance(val, bool) or not isinstance(val, int):
                raise FormatError(f"{prefix}{key}' must be an integer, got {val!r}")
            kwargs[key] = val
        else:
            if not _is_num(val):
                raise FormatError(f"{prefix}{key}' must be a number, got {val!r}")
            kwargs[key] = float(val)
    return klass(**kwargs)


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


# ---------------------------------------------------------------------- hashing / noise

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """splitmix64 finaliser (vectorised, wrapping uint64 arithmetic)."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * _M1
        x = (x ^ (x >> np.uint64(27))) * _M2
        return x ^ (x >> np.uint64(31))


def _hash(*keys: Any) -> NDArray[np.uint64]:
    """Hash integer arrays (broadcast) to uint64; order-sensitive, deterministic."""
    arrs = np.broadcast_arrays(*[np.asarray(k).astype(np.int64).view(np.uint64) for k in keys])
    h = np.full(arrs[0].shape, np.uint64(0x9E3779B97F4A7C15))
    with np.errstate(over="ignore"):
        for a in arrs:
            h = _mix(h ^ (a + np.uint64(0x9E3779B97F4A7C15)))
    return h


def _uniform(*keys: Any) -> NDArray[np.float64]:
    """Uniform [0, 1) floats from integer keys."""
    return (_hash(*keys) >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def _interp_weights(
    coords: NDArray[Any], lattice0: int
) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]:
    """Smoothstep interpolation: lower lattice node (from ``lattice0``) and the two weights."""
    i = np.floor(coords).astype(np.int64)
    f = coords - i
    w = f * f * (3 - 2 * f)
    return i - lattice0, (1 - w).astype(np.float32), w.astype(np.float32)


def value_noise(
    north0: float,
    east0: float,
    ny: int,
    nx: int,
    texel_m: float,
    scale_m: float,
    seed: int,
    salt: int,
) -> NDArray[np.float32]:
    """Smooth noise in [-1, 1] on a north-up texel grid; seamless across windows.

    Lattice spacing ``scale_m``; lattice values hashed from (seed, salt, node index).
    """
    yc = (north0 + (np.arange(ny) + 0.5) * texel_m) / scale_m
    xc = (east0 + (np.arange(nx) + 0.5) * texel_m) / scale_m
    y0, x0 = int(np.floor(yc[0])), int(np.floor(xc[0]))
    ly = int(np.floor(yc[-1])) - y0 + 2
    lx = int(np.floor(xc[-1])) - x0 + 2
    iy = np.arange(y0, y0 + ly)[:, None]
    ix = np.arange(x0, x0 + lx)[None, :]
    lat = (_uniform(seed, salt, iy, ix) * 2 - 1).astype(np.float32)
    # separable smoothstep interpolation between the two neighbouring lattice nodes (a gather,
    # not a product with the dense weight matrices: multithreaded BLAS on those thin matrices
    # spent more time spinning than computing)
    ky, wy0, wy1 = _interp_weights(yc, y0)
    kx, wx0, wx1 = _interp_weights(xc, x0)
    rows = lat[ky] * wy0[:, None] + lat[ky + 1] * wy1[:, None]
    out: NDArray[np.float32] = np.asarray(rows[:, kx] * wx0 + rows[:, kx + 1] * wx1, np.float32)
    return out


def value_noise_points(
    north: NDArray[np.float64], east: NDArray[np.float64], scale_m: float, seed: int, salt: int
) -> NDArray[np.float64]:
    """:func:`value_noise` evaluated at arbitrary points (same field)."""
    y = np.asarray(north, dtype=np.float64) / scale_m - 0.0
    x = np.asarray(east, dtype=np.float64) / scale_m - 0.0
    iy, ix = np.floor(y), np.floor(x)
    fy, fx = y - iy, x - ix
    wy = fy * fy * (3 - 2 * fy)
    wx = fx * fx * (3 - 2 * fx)
    iy_i, ix_i = iy.astype(np.int64), ix.astype(np.int64)

    def lat(a: Any, b: Any) -> NDArray[np.float64]:
        return _uniform(seed, salt, a, b) * 2 - 1

    return (
        lat(iy_i, ix_i) * (1 - wy) * (1 - wx)
        + lat(iy_i + 1, ix_i) * wy * (1 - wx)
        + lat(iy_i, ix_i + 1) * (1 - wy) * wx
        + lat(iy_i + 1, ix_i + 1) * wy * wx
    )


def _lab_to_srgb(lab: NDArray[np.float64]) -> NDArray[np.float64]:
    """CIE Lab (D65) -> sRGB 0..255 float (clipped), inverse of MATLAB's rgb2lab maths."""
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[..., 0] + 16) / 116
    fx = fy + lab[..., 1] / 500
    fz = fy - lab[..., 2] / 200
    d = 6 / 29

    def finv(t: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.where(t > d, t**3, 3 * d * d * (t - 4 / 29))

    white = np.array([0.95047, 1.0, 1.08883])
    xyz = np.stack([finv(fx), finv(fy), finv(fz)], -1) * white
    m = np.array(
        [
            [0.4124564391, 0.3575760776, 0.1804374833],
            [0.2126728514, 0.7151521553, 0.0721749933],
            [0.0193338956, 0.1191920259, 0.9503040785],
        ]
    )
    lin = np.clip(xyz @ np.linalg.inv(m).T, 0, 1)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return np.clip(srgb * 255.0, 0, 255)


# ---------------------------------------------------------------------- rasters


@dataclass(frozen=True)
class Raster:
    """A rasterised window of the field (north-up: row 0 is the SOUTH edge, y grows north).

    Attributes
    ----------
    north0_m, east0_m : float
        South-west corner of texel (0, 0), local metres.
    texel_m : float
        Texel size, metres.
    canopy_rgba : ndarray (H, W, 4) uint8
        Leaves at the canopy plane; alpha 255 = leaf.
    soil_rgb : ndarray (H, W, 3) uint8
        Soil, residue and weeds at the ground.
    canopy_class : ndarray (H, W) uint8 or None
        ``CLASS_NONE/GREEN/DRY/SPECK/DRY_SPECK`` of the top leaf (with ``labels=True``).
    plant_id : ndarray (H, W) int32 or None
        Index into :attr:`Field.diseased` of the diseased plant owning the texel, else -1.
    soil_class : ndarray (H, W) uint8 or None
        0 soil, 1 residue, 2 green weed, 3 yellowed weed.
    """

    north0_m: float
    east0_m: float
    texel_m: float
    canopy_rgba: NDArray[np.uint8]
    soil_rgb: NDArray[np.uint8]
    canopy_class: NDArray[np.uint8] | None = None
    plant_id: NDArray[np.int32] | None = None
    soil_class: NDArray[np.uint8] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.soil_rgb.shape[0]), int(self.soil_rgb.shape[1])


_SALT_PLANT = 11
_SALT_LEAF = 12
_SALT_WEED = 21
_SALT_RESIDUE = 31
_SALT_SOIL = 41
_SALT_TEXEL = 51
_SALT_DISEASE = 61
_SALT_CLOUD = 71
_CELL_M = 4.0  # weeds / residue are generated per 4 m x 4 m cell
_NOISE_N = 1024
_SHADE_SIGMA_M = 0.12  # under-canopy ambient shade blur


class Field:
    """A procedural maize field (see the module docstring).

    Parameters
    ----------
    config : FieldConfig, path, built-in name or None
        ``None`` = the built-in ``"default"`` field.
    cache_tiles : int
        Rasterised tiles kept in memory (LRU).
    """

    TILE_PX = 512

    def __init__(
        self, config: FieldConfig | str | os.PathLike[str] | None = None, *, cache_tiles: int = 96
    ):
        self.config = FieldConfig.load(config)
        self.cache_tiles = int(cache_tiles)
        self._tiles: OrderedDict[tuple[int, int, float], Raster] = OrderedDict()
        # tiles may be generated ahead in another thread (SurveyRenderer's prefetch): the cache
        # and the set of tiles being generated are guarded by a lock
        self._tiles_lock = threading.Lock()
        self._tiles_pending: dict[tuple[int, int, float], threading.Event] = {}
        self._noise_tables: dict[int, NDArray[np.float32]] = {}
        self._smooth_tables: dict[tuple[int, int], NDArray[np.float32]] = {}
        lay = self.config.layout
        az = math.radians(lay.row_azimuth_deg)
        self._along = np.array([math.cos(az), math.sin(az)])  # (north, east) unit along rows
        self._across = np.array([-math.sin(az), math.cos(az)])  # to the right of the rows
        self._corner = (
            np.array([lay.center_north_m, lay.center_east_m])
            - self._along * lay.length_m / 2
            - self._across * lay.width_m / 2
        )
        self.n_rows = max(1, int(lay.width_m // lay.row_spacing_m))
        self.n_per_row = max(1, int(lay.length_m // lay.plant_spacing_m))
        self.diseased = self._place_disease()
        self._disease_index = {
            (int(r), int(j)): k
            for k, (r, j) in enumerate(zip(self.diseased["row"], self.diseased["index"]))
        }

    # ---------------------------------------------------------------- geometry

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def canopy_plane_m(self) -> float:
        """Height above ground of the plane the leaves are rendered on, metres."""
        return self.config.crop.canopy_plane_m

    def to_field(self, north: Any, east: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Local NE -> field coordinates (s along the rows from the field edge, c across)."""
        dn = np.asarray(north, dtype=np.float64) - self._corner[0]
        de = np.asarray(east, dtype=np.float64) - self._corner[1]
        return dn * self._along[0] + de * self._along[1], dn * self._across[0] + de * self._across[
            1
        ]

    def to_ne(self, s: Any, c: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Field coordinates -> local NE."""
        s = np.asarray(s, dtype=np.float64)
        c = np.asarray(c, dtype=np.float64)
        n = self._corner[0] + s * self._along[0] + c * self._across[0]
        e = self._corner[1] + s * self._along[1] + c * self._across[1]
        return n, e

    def contains(self, north: Any, east: Any, *, margin_m: float = 0.0) -> NDArray[np.bool_]:
        """True where (north, east) lies inside the planted rectangle (grown by ``margin_m``)."""
        s, c = self.to_field(north, east)
        lay = self.config.layout
        return (
            (s >= -margin_m)
            & (s <= lay.length_m + margin_m)
            & (c >= -margin_m)
            & (c <= lay.width_m + margin_m)
        )

    def outline_ne(self) -> NDArray[np.float64]:
        """The field rectangle's corners (4, 2) as (north, east), counter-clockwise on a map."""
        lay = self.config.layout
        s = np.array([0, lay.length_m, lay.length_m, 0])
        c = np.array([0, 0, lay.width_m, lay.width_m])
        n, e = self.to_ne(s, c)
        pts = np.stack([n, e], -1)
        # counter-clockwise in (east, north) map axes
        x, y = pts[:, 1], pts[:, 0]
        if np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) < 0:
            pts = pts[::-1]
        return pts

    def plants(self, rows: NDArray[np.int64], idx: NDArray[np.int64]) -> dict[str, NDArray[Any]]:
        """Per-plant attributes for (row, index) pairs: position, presence, size, orientation."""
        seed = self.seed
        lay = self.config.layout
        u = functools.partial(_uniform, seed, _SALT_PLANT, rows, idx)
        s = (idx + 0.5 + (u(0) - 0.5) * 0.5) * lay.plant_spacing_m
        c = (rows + 0.5) * lay.row_spacing_m + (u(1) - 0.5) * 0.04
        present = u(2) >= lay.gap_frac
        vigour = 0.85 + 0.3 * u(3)
        phase = u(4) * 2 * math.pi
        n, e = self.to_ne(s, c)
        return {
            "s": s,
            "c": c,
            "north": n,
            "east": e,
            "present": present,
            "vigour": vigour,
            "phase": phase,
        }

    # ---------------------------------------------------------------- disease

    def _place_disease(self) -> pd.DataFrame:
        d = self.config.disease
        lay = self.config.layout
        rng = np.random.default_rng([self.seed, _SALT_DISEASE])
        cols = ["row", "index", "north_m", "east_m", "severity", "patch"]
        if d.n_plants == 0:
            return pd.DataFrame({k: pd.Series(dtype=np.float64) for k in cols}).astype(
                {"row": np.int64, "index": np.int64, "patch": np.int64}
            )
        margin = min(d.patch_radius_m, lay.length_m / 4, lay.width_m / 4)
        centers = np.stack(
            [
                rng.uniform(margin, lay.length_m - margin, max(d.n_patches, 1)),
                rng.uniform(margin, lay.width_m - margin, max(d.n_patches, 1)),
            ],
            -1,
        )
        chosen: dict[tuple[int, int], tuple[float, int]] = {}
        attempts = 0
        while len(chosen) < d.n_plants and attempts < d.n_plants * 50:
            attempts += 1
            if d.n_patches == 0 or rng.random() < d.scattered_frac:
                s, c, patch = rng.uniform(0, lay.length_m), rng.uniform(0, lay.width_m), -1
            else:
                patch = int(rng.integers(0, d.n_patches))
                r = d.patch_radius_m * math.sqrt(rng.random())
                a = rng.uniform(0, 2 * math.pi)
                s, c = centers[patch] + r * np.array([math.cos(a), math.sin(a)])
            row = int(np.clip(math.floor(c / lay.row_spacing_m), 0, self.n_rows - 1))
            j = int(np.clip(math.floor(s / lay.plant_spacing_m), 0, self.n_per_row - 1))
            if (row, j) in chosen:
                continue
            p = self.plants(np.array([row]), np.array([j]))
            if not p["present"][0]:
                continue
            sev = float(np.clip(rng.normal(d.severity_mean, d.severity_sd), 0.05, 1.0))
            chosen[(row, j)] = (sev, patch)
        keys = sorted(chosen)
        rows = np.array([k[0] for k in keys], np.int64)
        idx = np.array([k[1] for k in keys], np.int64)
        p = self.plants(rows, idx)
        return pd.DataFrame(
            {
                "row": rows,
                "index": idx,
                "north_m": p["north"],
                "east_m": p["east"],
                "severity": [chosen[k][0] for k in keys],
                "patch": np.array([chosen[k][1] for k in keys], np.int64),
            }
        )

    # ---------------------------------------------------------------- rasterising

    def tile(self, ty: int, tx: int, texel_m: float) -> Raster:
        """Tile ``(ty, tx)`` of :attr:`TILE_PX` texels (cached); tile (0, 0) starts at NE (0, 0)."""
        key = (ty, tx, float(texel_m))
        with self._tiles_lock:
            hit = self._tiles.get(key)
            if hit is not None:
                self._tiles.move_to_end(key)
                return hit
            busy = self._tiles_pending.get(key)
            if busy is None:
                self._tiles_pending[key] = threading.Event()
        if busy is not None:  # another thread is generating it: wait for that one
            busy.wait()
            with self._tiles_lock:
                hit = self._tiles.get(key)
            if hit is not None:
                return hit
            # (it failed, or was evicted already: generate it here)
        size = self.TILE_PX * texel_m
        try:
            r = self.render_window(ty * size, tx * size, self.TILE_PX, self.TILE_PX, texel_m)
        except BaseException:
            if busy is None:
                with self._tiles_lock:
                    self._tiles_pending.pop(key).set()
            raise
        with self._tiles_lock:
            self._tiles[key] = r
            while len(self._tiles) > self.cache_tiles:
                self._tiles.popitem(last=False)
            if busy is None:
                self._tiles_pending.pop(key).set()
        return r

    def put_tile(self, ty: int, tx: int, texel_m: float, raster: Raster) -> None:
        """Cache tile ``(ty, tx)`` made elsewhere (e.g. by a worker process from the same config)."""
        with self._tiles_lock:
            self._tiles[(ty, tx, float(texel_m))] = raster
            self._tiles.move_to_end((ty, tx, float(texel_m)))
            while len(self._tiles) > self.cache_tiles:
                self._tiles.popitem(last=False)

    def has_tile(self, ty: int, tx: int, texel_m: float) -> bool:
        """Whether tile ``(ty, tx)`` is cached or being generated."""
        key = (ty, tx, float(texel_m))
        with self._tiles_lock:
            return key in self._tiles or key in self._tiles_pending

    def render_window(
        self,
        north0_m: float,
        east0_m: float,
        ny: int,
        nx: int,
        texel_m: float,
        *,
        labels: bool = False,
    ) -> Raster:
        """Rasterise the window ``[north0, north0 + ny*texel) x [east0, east0 + nx*texel)``."""
        pad = int(math.ceil(3 * _SHADE_SIGMA_M / texel_m)) + 1  # room for the shade blur (3 sigma)
        n0, e0 = north0_m - pad * texel_m, east0_m - pad * texel_m
        py, px = ny + 2 * pad, nx + 2 * pad
        canopy_id, table = self._draw_canopy(n0, e0, py, px, texel_m)
        # ambient shade under the canopy needs the coverage around the window (the pad); colours
        # and soil are only computed inside it
        sigma = _SHADE_SIGMA_M / texel_m
        k = 2 * int(math.ceil(3 * sigma)) + 1
        cover_full = cv2.GaussianBlur(
            (canopy_id > 0).astype(np.float32), (k, k), sigmaX=sigma, sigmaY=sigma,
            borderType=cv2.BORDER_REFLECT,
        )  # fmt: skip
        sl = (slice(pad, pad + ny), slice(pad, pad + nx))
        ids = np.ascontiguousarray(canopy_id[sl])
        rgba, cls, pid = self._colour_canopy(ids, table, north0_m, east0_m, texel_m)
        soil, soil_cls = self._soil(north0_m, east0_m, ny, nx, texel_m, cover_full[sl])
        return Raster(
            north0_m=north0_m,
            east0_m=east0_m,
            texel_m=texel_m,
            canopy_rgba=rgba,
            soil_rgb=soil,
            canopy_class=cls if labels else None,
            plant_id=pid if labels else None,
            soil_class=soil_cls if labels else None,
        )

    def _plants_in_window(
        self, n0: float, e0: float, n1: float, e1: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        lay = self.config.layout
        reach = self.config.crop.max_leaf_m + 0.1
        corners_s, corners_c = self.to_field(np.array([n0, n0, n1, n1]), np.array([e0, e1, e0, e1]))
        s_lo, s_hi = corners_s.min() - reach, corners_s.max() + reach
        c_lo, c_hi = corners_c.min() - reach, corners_c.max() + reach
        r0 = max(0, int(math.floor(c_lo / lay.row_spacing_m)))
        r1 = min(self.n_rows - 1, int(math.floor(c_hi / lay.row_spacing_m)))
        j0 = max(0, int(math.floor(s_lo / lay.plant_spacing_m)) - 1)
        j1 = min(self.n_per_row - 1, int(math.floor(s_hi / lay.plant_spacing_m)) + 1)
        if r1 < r0 or j1 < j0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        rr, jj = np.meshgrid(np.arange(r0, r1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        return rr.ravel(), jj.ravel()

    def _draw_canopy(
        self, n0: float, e0: float, ny: int, nx: int, texel: float
    ) -> tuple[NDArray[np.int32], dict[str, Any]]:
        """Leaf polygons -> id map (0 = none, k = segment k-1 of the returned table)."""
        crop = self.config.crop
        dis = self.config.disease
        rows, idx = self._plants_in_window(n0, e0, n0 + ny * texel, e0 + nx * texel)
        ids = np.zeros((ny, nx), np.int32)
        empty: dict[str, Any] = {
            "rgb": np.zeros((0, 3)),
            "cls": np.zeros(0, np.uint8),
            "plant": np.zeros(0, np.int32),
            "speck": np.zeros(0),
        }
        if len(rows) == 0:
            return ids, empty
        p = self.plants(rows, idx)
        keep = p["present"]
        rows, idx = rows[keep], idx[keep]
        p = {k: v[keep] for k, v in p.items()}
        if len(rows) == 0:
            return ids, empty
        nl = crop.n_leaves
        greenness = _STAGES[crop.growth_stage][4]
        npl = len(rows)
        lvl = np.arange(nl)
        # leaf k: 0 = bottom (drawn first). Middle leaves are longest.
        R = rows[:, None]
        J = idx[:, None]
        u = functools.partial(_uniform, self.seed, _SALT_LEAF, R, J, lvl[None, :])
        rel = lvl / max(nl - 1, 1)
        length = (
            crop.max_leaf_m
            * (0.55 + 0.45 * np.sin(np.pi * (0.25 + 0.7 * rel)))[None, :]
            * p["vigour"][:, None]
            * (0.9 + 0.2 * u(0))
        )
        length = length * (0.8 - 0.25 * rel[None, :])  # projected length: upper leaves stand up
        width = crop.leaf_w_m * (0.8 + 0.3 * u(1)) * (1.0 - 0.3 * rel[None, :])
        # distichous phyllotaxy, leaves alternate ~180 deg, fan slightly, twisted per plant
        az_row = math.radians(self.config.layout.row_azimuth_deg)
        # plants twist by up to +-60 deg from across-row; leaves spiral a little up the stem
        azim = (
            (p["phase"][:, None] / math.pi - 1.0) * 1.05
            + az_row
            + math.pi / 2
            + np.pi * (lvl[None, :] % 2)
            + 0.12 * lvl[None, :]
            + (u(2) - 0.5) * 1.3
        )
        curv = (u(3) - 0.5) * 0.25
        # dryness: severity s dries the bottom leaves first; fraction of each leaf dry from the tip
        plant_key = np.array(
            [self._disease_index.get((int(a), int(b)), -1) for a, b in zip(rows, idx)], np.int32
        )
        sev_all = self.diseased["severity"].to_numpy(dtype=np.float64)
        sev = np.where(
            plant_key >= 0, sev_all[np.maximum(plant_key, 0)] if len(sev_all) else 0.0, 0.0
        )
        front = sev[:, None] * nl * 1.25 - lvl[None, :]
        dry = np.clip(front / (0.35 * nl) + 0.15 * (u(4) - 0.5), 0.0, 1.0) * (sev[:, None] > 0)
        # colours
        # lower leaves sit in the canopy's shade; a leaf sloping toward the sun is lit more
        il = self.config.illumination
        sun_az, sun_el = math.radians(il.sun_azimuth_deg), math.radians(il.sun_elevation_deg)
        facing = 1.0 + 0.15 * math.cos(sun_el) * np.cos(azim - sun_az)
        shade = (0.7 + 0.3 * rel[None, :]) * (0.88 + 0.22 * u(5)) * facing
        g_lab = np.stack(
            [
                (46 + 10 * u(6) + 6 * rel[None, :]),
                (-20 - 9 * u(7)) * greenness,
                (30 + 12 * u(8)) * (0.9 + 0.3 * (1 - greenness)),
            ],
            -1,
        )
        d_lab = np.stack(
            [
                np.clip(62 + 9 * _gauss(u(9), u(10)), 35, 90),
                np.clip(4 + 4 * _gauss(u(11), u(12)), -6, 16),
                np.clip(27 + 8 * _gauss(u(13), u(14)), 8, 50),
            ],
            -1,
        )
        green_rgb = _lab_to_srgb(g_lab) * shade[..., None]
        dry_rgb = _lab_to_srgb(d_lab) * (0.75 + 0.25 * shade[..., None])
        # polygons for every leaf at once: (plants, levels, points, xy) in fixed-point texels
        scale = 16.0 / texel  # cv2 fixed-point shift 4
        # cv2 vertex coordinates are texel centres: texel 0's centre is half a texel from n0
        base_y = (p["north"] - n0 - 0.5 * texel)[:, None, None]
        base_x = (p["east"] - e0 - 0.5 * texel)[:, None, None]
        dn, de = np.cos(azim)[..., None], np.sin(azim)[..., None]
        pn, pe = -de, dn
        L, W, cv = length[..., None], width[..., None], curv[..., None]

        def outline(tt: NDArray[np.float64]) -> NDArray[np.int32]:
            half = (
                0.5
                * W
                * (0.5 + 0.5 * np.sin(np.pi * np.clip(tt, 0, 1) ** 0.7 + 0.35))
                * (1 - tt**6)
            )
            along = L * tt
            bend = cv * L * tt * tt
            yn = base_y + along * dn + bend * pn
            xe = base_x + along * de + bend * pe
            left = np.stack([(xe + half * pe) * scale, (yn + half * pn) * scale], -1)
            right = np.stack([(xe - half * pe) * scale, (yn - half * pn) * scale], -1)
            return np.concatenate([left, right[:, :, ::-1]], axis=2).round().astype(np.int32)

        green_poly = outline(np.broadcast_to(np.linspace(0, 1, 9), length.shape + (9,)))
        dry_t = (1 - dry)[..., None] + dry[..., None] * np.linspace(0, 1, 6)
        dry_poly = outline(dry_t)
        has_dry = dry > 0.02
        speck = dis.speck_density * sev
        seg_rgb: list[NDArray[np.float64]] = []
        seg_cls: list[int] = []
        seg_plant: list[int] = []
        seg_speck: list[float] = []
        n_seg = 0
        for k in range(nl):
            for i in range(npl):
                n_seg += 1
                cv2.fillPoly(ids, [green_poly[i, k]], n_seg, lineType=cv2.LINE_8, shift=4)
                seg_rgb.append(green_rgb[i, k])
                seg_cls.append(CLASS_GREEN)
                seg_plant.append(int(plant_key[i]))
                seg_speck.append(0.4 * float(speck[i]))
                if has_dry[i, k]:
                    n_seg += 1
                    cv2.fillPoly(ids, [dry_poly[i, k]], n_seg, lineType=cv2.LINE_8, shift=4)
                    seg_rgb.append(dry_rgb[i, k])
                    seg_cls.append(CLASS_DRY)
                    seg_plant.append(int(plant_key[i]))
                    seg_speck.append(float(speck[i]))
        table = {
            "rgb": np.asarray(seg_rgb, np.float64).reshape(-1, 3),
            "cls": np.asarray(seg_cls, np.uint8),
            "plant": np.asarray(seg_plant, np.int32),
            "speck": np.asarray(seg_speck, np.float64),
        }
        return ids, table

    def _texel_noise(
        self, n0: float, e0: float, ny: int, nx: int, texel: float, salt: int
    ) -> NDArray[np.float64]:
        """Per-texel uniform noise, a function of the global texel index (seamless).

        A periodic 1024 x 1024 table per salt (period ~10 m at 1 cm texels: invisible) instead of
        hashing every texel, which dominated tile generation.
        """
        table = self._noise_tables.get(salt)
        if table is None:
            rng = np.random.default_rng([self.seed, salt])
            table = rng.random((_NOISE_N, _NOISE_N), dtype=np.float32)
            self._noise_tables[salt] = table
        iy = (int(math.floor(n0 / texel + 0.5)) + np.arange(ny)) % _NOISE_N
        ix = (int(math.floor(e0 / texel + 0.5)) + np.arange(nx)) % _NOISE_N
        out: NDArray[Any] = table[np.ix_(iy, ix)]
        return out

    def _colour_canopy(
        self,
        ids: NDArray[np.int32],
        table: dict[str, NDArray[Any]],
        n0: float,
        e0: float,
        texel: float,
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.int32]]:
        ny, nx = ids.shape
        rgba = np.zeros((ny, nx, 4), np.uint8)
        cls = np.zeros((ny, nx), np.uint8)
        pid = np.full((ny, nx), -1, np.int32)
        leaf = ids > 0
        if not leaf.any():
            return rgba, cls, pid
        noise = self._texel_noise(n0, e0, ny, nx, texel, _SALT_TEXEL)
        speck_u = self._texel_noise(n0, e0, ny, nx, texel, _SALT_TEXEL + 1)
        _colour_texels(
            ids,
            np.ascontiguousarray(noise, np.float32),
            np.ascontiguousarray(speck_u, np.float32),
            np.ascontiguousarray(table["rgb"], np.float64),
            np.ascontiguousarray(table["cls"], np.uint8),
            np.ascontiguousarray(table["plant"], np.int32),
            np.ascontiguousarray(table["speck"], np.float64),
            rgba,
            cls,
            pid,
        )
        return rgba, cls, pid

    def _soil(
        self, n0: float, e0: float, ny: int, nx: int, texel: float, cover: NDArray[Any]
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        soil_cfg = self.config.soil
        seed = self.seed
        base = np.asarray(soil_cfg.color_rgb, np.float64)
        wet = soil_cfg.moisture
        # moisture darkens and desaturates (water fills pores)
        grey = base.mean()
        base = (base * (1 - 0.25 * wet) + grey * 0.25 * wet) * (1 - 0.42 * wet)
        big = value_noise(n0, e0, ny, nx, texel, 6.0, seed, _SALT_SOIL)
        mid = value_noise(n0, e0, ny, nx, texel, 0.6, seed, _SALT_SOIL + 1)
        fine = self._fine_noise(n0, e0, ny, nx, texel, _SALT_SOIL + 2)
        rough = soil_cfg.roughness
        # brightness 1 + 0.10 big + 0.08 rough mid + 0.12 rough fine; drier crust patches are
        # lighter and yellower (+ (big + 0.5 mid) x (0.05, 0.02, -0.05))
        soil = _soil_base(
            np.ascontiguousarray(big, np.float32),
            np.ascontiguousarray(mid, np.float32),
            np.ascontiguousarray(fine, np.float32),
            base.astype(np.float32),
            np.float32(0.08 * rough),
            np.float32(0.12 * rough),
        )
        cls = np.zeros((ny, nx), np.uint8)
        self._draw_residue_and_weeds(soil, cls, n0, e0, texel)
        # ambient shade under the canopy: soil between closed rows sits in shadow
        # a low sun leaves the soil between the rows darker
        el = math.radians(self.config.illumination.sun_elevation_deg)
        out = _soil_shade(
            soil, np.ascontiguousarray(cover, np.float32), np.float32(0.42 + 0.25 * math.cos(el))
        )
        return out, cls

    def _fine_noise(
        self, n0: float, e0: float, ny: int, nx: int, texel: float, salt: int
    ) -> NDArray[np.float32]:
        """Clod-scale (5 cm) noise in about [-1, 1]: a smoothed periodic texel table.

        Periodic every 1024 texels (~9 m at 9 mm), invisible at this feature size, and ~10x
        cheaper than lattice noise at 5 cm.
        """
        key = (salt, round(texel * 1e6))
        table = self._smooth_tables.get(key)
        if table is None:
            raw = self._texel_noise(0.0, 0.0, _NOISE_N, _NOISE_N, texel, salt).astype(np.float32)
            sigma = max(0.05 / texel / 2.0, 0.5)
            r = int(math.ceil(3 * sigma))
            wrapped = np.pad(raw, r, mode="wrap")
            sm = cv2.GaussianBlur(wrapped, (2 * r + 1, 2 * r + 1), sigmaX=sigma, sigmaY=sigma)
            sm = sm[r:-r, r:-r]
            table = ((sm - sm.mean()) / (3.0 * sm.std() + 1e-9)).astype(np.float32)
            self._smooth_tables[key] = table
        iy = (int(math.floor(n0 / texel + 0.5)) + np.arange(ny)) % _NOISE_N
        ix = (int(math.floor(e0 / texel + 0.5)) + np.arange(nx)) % _NOISE_N
        out: NDArray[np.float32] = table[np.ix_(iy, ix)]
        return out

    def _items_in_window(
        self, n0: float, e0: float, n1: float, e1: float, reach: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        cy0 = int(math.floor((n0 - reach) / _CELL_M))
        cy1 = int(math.floor((n1 + reach) / _CELL_M))
        cx0 = int(math.floor((e0 - reach) / _CELL_M))
        cx1 = int(math.floor((e1 + reach) / _CELL_M))
        yy, xx = np.meshgrid(np.arange(cy0, cy1 + 1), np.arange(cx0, cx1 + 1), indexing="ij")
        return yy.ravel(), xx.ravel()

    def _draw_residue_and_weeds(
        self, soil: NDArray[np.float32], cls: NDArray[np.uint8], n0: float, e0: float, texel: float
    ) -> None:
        ny, nx = cls.shape
        n1, e1 = n0 + ny * texel, e0 + nx * texel
        seed = self.seed
        scale = 16.0 / texel
        res = self.config.residue
        weeds = self.config.weeds
        reach = max(res.piece_length_m, weeds.size_m) + 0.1
        cy, cx = self._items_in_window(n0, e0, n1, e1, reach)
        ids = np.zeros((ny, nx), np.int32)
        colours: list[NDArray[np.float64]] = []
        classes: list[int] = []
        # residue: straw pieces (thin bleached strips)
        piece_area = res.piece_length_m * 0.025
        n_res = int(round(res.cover_frac * _CELL_M * _CELL_M / piece_area))
        if n_res > 0:
            k = np.arange(n_res)[None, :]
            u = functools.partial(_uniform, seed, _SALT_RESIDUE, cy[:, None], cx[:, None], k)
            pn = (cy[:, None] + u(0)) * _CELL_M
            pe = (cx[:, None] + u(1)) * _CELL_M
            ang = u(2) * math.pi
            ln = res.piece_length_m * (0.4 + 1.2 * u(3))
            wd = 0.015 + 0.02 * u(4)
            lab = np.stack(
                [
                    np.clip(66 + 8 * _gauss(u(5), u(6)), 40, 90),
                    np.clip(2.5 + 2.5 * _gauss(u(7), u(8)), -4, 10),
                    np.clip(18 + 6 * _gauss(u(9), u(10)), 5, 40),
                ],
                -1,
            )
            rgb = _lab_to_srgb(lab)
            inside = (pn > n0 - reach) & (pn < n1 + reach) & (pe > e0 - reach) & (pe < e1 + reach)
            for a, b in zip(*np.nonzero(inside)):
                poly = _strip_polygon(
                    pn[a, b], pe[a, b], ang[a, b], ln[a, b], wd[a, b], n0, e0, scale
                )
                colours.append(rgb[a, b])
                classes.append(1)
                cv2.fillPoly(ids, [poly], len(colours), lineType=cv2.LINE_8, shift=4)
        n_weed_mean = weeds.density_m2 * _CELL_M * _CELL_M
        if n_weed_mean > 0:
            kmax = int(math.ceil(n_weed_mean * 2 + 3))
            k = np.arange(kmax)[None, :]
            u = functools.partial(_uniform, seed, _SALT_WEED, cy[:, None], cx[:, None], k)
            count = np.floor(n_weed_mean * 2 * _uniform(seed, _SALT_WEED, cy, cx, -1) + 0.5)
            pn = (cy[:, None] + u(0)) * _CELL_M
            pe = (cx[:, None] + u(1)) * _CELL_M
            size = weeds.size_m * (0.5 + u(2))
            sen = u(3) < weeds.senescent_frac
            lab_green = np.stack([42 + 8 * u(4), -24 - 8 * u(5), 24 + 10 * u(6)], -1)
            lab_yellow = np.stack([58 + 10 * u(4), -8 + 10 * u(5), 38 + 12 * u(6)], -1)
            rgb = _lab_to_srgb(np.where(sen[..., None], lab_yellow, lab_green))
            rot = u(7) * 2 * math.pi
            inside = (
                (k < count[:, None])
                & (pn > n0 - reach)
                & (pn < n1 + reach)
                & (pe > e0 - reach)
                & (pe < e1 + reach)
            )
            for a, b in zip(*np.nonzero(inside)):
                for leaf in range(5):  # a rosette of 5 broad leaves
                    ang = rot[a, b] + leaf * 2 * math.pi / 5
                    ln = size[a, b] * 0.5
                    cn = pn[a, b] + 0.5 * ln * math.cos(ang)
                    ce = pe[a, b] + 0.5 * ln * math.sin(ang)
                    poly = _strip_polygon(cn, ce, ang, ln, ln * 0.55, n0, e0, scale, ellipse=True)
                    colours.append(rgb[a, b] * (0.9 + 0.04 * leaf))
                    classes.append(3 if sen[a, b] else 2)
                    cv2.fillPoly(ids, [poly], len(colours), lineType=cv2.LINE_8, shift=4)
        if colours:
            sel = ids > 0
            k_sel = ids[sel] - 1
            soil[sel] = (
                np.asarray(colours)[k_sel]
                * (0.92 + 0.16 * self._texel_noise(n0, e0, ny, nx, texel, _SALT_TEXEL + 2)[sel])[
                    :, None
                ]
            )
            cls[sel] = np.asarray(classes, np.uint8)[k_sel]

    # ---------------------------------------------------------------- truth

    def truth(
        self, *, texel_m: float = 0.005, cell_m: float = 5.0
    ) -> tuple[pd.DataFrame, pd.DataFrame]:
        """Ground truth of the disease: one row per diseased plant, one per grid cell.

        Dry-leaf area is what a nadir view sees: texels of the plant's dry (or speckled dry)
        tissue on top of the canopy at ``texel_m`` resolution.

        Returns
        -------
        plants : DataFrame
            ``plant_id, row, index, north_m, east_m, severity, patch, dry_area_m2,
            leaf_area_m2`` (visible, metres^2), ``height_m`` (canopy plane).
        cells : DataFrame
            Every ``cell_m`` cell (north-aligned, anchored at local (0, 0)) overlapping the field:
            ``north0_m, east0_m`` (south-west corner), ``cell_m``, ``dry_area_m2``,
            ``dry_frac`` (dry area / cell area), ``n_diseased``.
        """
        d = self.diseased
        dry_area = np.zeros(len(d))
        leaf_area = np.zeros(len(d))
        cell_dry: dict[tuple[int, int], float] = {}
        reach = self.config.crop.max_leaf_m + 0.05
        n_px = int(math.ceil(2 * reach / texel_m))
        tex_area = texel_m * texel_m
        for k, (pn, pe) in enumerate(zip(d["north_m"], d["east_m"])):
            # snap the window to the texel grid so truth texels coincide with the render's
            wn = math.floor((pn - reach) / texel_m) * texel_m
            we = math.floor((pe - reach) / texel_m) * texel_m
            ids, table = self._draw_canopy(wn, we, n_px, n_px, texel_m)
            leaf = ids > 0
            if not leaf.any():
                continue
            seg = ids[leaf] - 1
            mine = table["plant"][seg] == k
            is_dry = table["cls"][seg] == CLASS_DRY
            leaf_area[k] = mine.sum() * tex_area
            dry_mask = mine & is_dry
            dry_area[k] = dry_mask.sum() * tex_area
            yy, xx = np.nonzero(leaf)
            ys, xs = yy[dry_mask], xx[dry_mask]
            cn = np.floor((wn + (ys + 0.5) * texel_m) / cell_m).astype(np.int64)
            ce = np.floor((we + (xs + 0.5) * texel_m) / cell_m).astype(np.int64)
            if len(cn):
                keys, counts = np.unique(np.stack([cn, ce], -1), axis=0, return_counts=True)
                for (a, b), cnt in zip(keys, counts):
                    cell_dry[(int(a), int(b))] = (
                        cell_dry.get((int(a), int(b)), 0.0) + cnt * tex_area
                    )
        plants = d.copy()
        plants.insert(0, "plant_id", np.arange(len(d), dtype=np.int64))
        plants["dry_area_m2"] = dry_area
        plants["leaf_area_m2"] = leaf_area
        plants["height_m"] = self.canopy_plane_m
        # cells overlapping the field rectangle
        out = self.outline_ne()
        cn0 = int(math.floor(out[:, 0].min() / cell_m))
        cn1 = int(math.floor(out[:, 0].max() / cell_m))
        ce0 = int(math.floor(out[:, 1].min() / cell_m))
        ce1 = int(math.floor(out[:, 1].max() / cell_m))
        gy, gx = np.meshgrid(np.arange(cn0, cn1 + 1), np.arange(ce0, ce1 + 1), indexing="ij")
        gy, gx = np.ravel(gy), np.ravel(gx)  # type: ignore[assignment]
        centre_in = self.contains((gy + 0.5) * cell_m, (gx + 0.5) * cell_m, margin_m=cell_m * 0.71)
        gy, gx = gy[centre_in], gx[centre_in]
        dcn = np.floor(d["north_m"].to_numpy() / cell_m).astype(np.int64)
        dce = np.floor(d["east_m"].to_numpy() / cell_m).astype(np.int64)
        n_dis: dict[tuple[int, int], int] = {}
        for a, b in zip(dcn, dce):
            n_dis[(int(a), int(b))] = n_dis.get((int(a), int(b)), 0) + 1
        dry_cells = np.array([cell_dry.get((int(a), int(b)), 0.0) for a, b in zip(gy, gx)])
        cells = pd.DataFrame(
            {
                "north0_m": gy * cell_m,
                "east0_m": gx * cell_m,
                "cell_m": float(cell_m),
                "dry_area_m2": dry_cells,
                "dry_frac": dry_cells / (cell_m * cell_m),
                "n_diseased": np.array(
                    [n_dis.get((int(a), int(b)), 0) for a, b in zip(gy, gx)], np.int64
                ),
            }
        )
        return plants, cells


@numba.njit(cache=True, nogil=True)
def _soil_base(
    big: NDArray[np.float32],
    mid: NDArray[np.float32],
    fine: NDArray[np.float32],
    base: NDArray[np.float32],
    k_mid: np.float32,
    k_fine: np.float32,
) -> NDArray[np.float32]:  # pragma: no cover - compiled
    """Soil colour before residue, weeds and shade (float32, the NumPy expression's order)."""
    ny, nx = big.shape
    out = np.empty((ny, nx, 3), np.float32)
    yellow = (np.float32(0.05), np.float32(0.02), np.float32(-0.05))
    for y in range(ny):
        for x in range(nx):
            b = big[y, x]
            m = mid[y, x]
            light = np.float32(1.0) + np.float32(0.1) * b + k_mid * m + k_fine * fine[y, x]
            crust = b + np.float32(0.5) * m
            for c in range(3):
                out[y, x, c] = base[c] * (light + crust * yellow[c])
    return out


@numba.njit(cache=True, nogil=True)
def _soil_shade(
    soil: NDArray[np.float32], cover: NDArray[np.float32], k: np.float32
) -> NDArray[np.uint8]:  # pragma: no cover - compiled
    """``soil * (1 - k cover)`` clipped to uint8 (float32, as the NumPy expression)."""
    ny, nx = cover.shape
    out = np.empty((ny, nx, 3), np.uint8)
    for y in range(ny):
        for x in range(nx):
            f = np.float32(1.0) - k * cover[y, x]
            for c in range(3):
                v = soil[y, x, c] * f
                out[y, x, c] = np.uint8(min(max(v, np.float32(0.0)), np.float32(255.0)))
    return out


@numba.njit(cache=True, nogil=True)
def _colour_texels(
    ids: NDArray[np.int32],
    noise: NDArray[np.float32],
    speck_u: NDArray[np.float32],
    seg_rgb: NDArray[np.float64],
    seg_cls: NDArray[np.uint8],
    seg_plant: NDArray[np.int32],
    seg_speck: NDArray[np.float64],
    rgba: NDArray[np.uint8],
    cls: NDArray[np.uint8],
    pid: NDArray[np.int32],
) -> None:  # pragma: no cover - compiled
    """Leaf texels: segment colour x (0.94 + 0.12 noise), or a black stroma speck where the
    second noise is below the segment's speck density; class and plant id. One pass, the same
    float32/float64 arithmetic as the NumPy expressions it replaced (bit-identical tiles)."""
    speck_rgb = (38.0, 32.0, 24.0)
    for y in range(ids.shape[0]):
        for x in range(ids.shape[1]):
            i = ids[y, x]
            if i <= 0:
                continue
            k = i - 1
            nz = noise[y, x]
            c = seg_cls[k]
            is_speck = np.float64(speck_u[y, x]) < seg_speck[k]
            if is_speck:
                f = np.float64(np.float32(0.8) + np.float32(0.4) * nz)
                c = CLASS_DRY_SPECK if c == CLASS_DRY else CLASS_SPECK
            else:
                f = np.float64(np.float32(0.94) + np.float32(0.12) * nz)
            for ch in range(3):
                base = speck_rgb[ch] if is_speck else seg_rgb[k, ch]
                v = base * f
                v = min(max(v, 0.0), 255.0)
                rgba[y, x, ch] = np.uint8(v)
            rgba[y, x, 3] = 255
            cls[y, x] = c
            pid[y, x] = seg_plant[k]


def _strip_polygon(
    cn: float,
    ce: float,
    ang: float,
    length: float,
    width: float,
    n0: float,
    e0: float,
    scale: float,
    *,
    ellipse: bool = False,
) -> NDArray[np.int32]:
    """Rectangle (or ellipse) centred at (cn, ce), long axis at azimuth ``ang``; cv2 fixed point."""
    dn, de = math.cos(ang), math.sin(ang)
    if ellipse:
        t = np.linspace(0, 2 * math.pi, 12, endpoint=False)
        a = 0.5 * length * np.cos(t)
        b = 0.5 * width * np.sin(t)
    else:
        a = np.array([-0.5, 0.5, 0.5, -0.5]) * length
        b = np.array([-0.5, -0.5, 0.5, 0.5]) * width
    yn = cn + a * dn - b * de
    xe = ce + a * de + b * dn
    # cv2 vertex coordinates are texel centres: texel 0's centre is half a texel from n0
    half = 8.0  # 0.5 texel in 1/16 units
    return (
        np.stack([(xe - e0) * scale - half, (yn - n0) * scale - half], -1).round().astype(np.int32)
    )


def _gauss(u1: NDArray[np.float64], u2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Standard normal from two uniforms (Box-Muller)."""
    return np.sqrt(-2 * np.log(np.maximum(u1, 1e-12))) * np.cos(2 * np.pi * u2)
