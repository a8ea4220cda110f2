"""Procedural field: config errors, determinism, seamless tiles, disease clustering, truth, colours."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from scipy.spatial import cKDTree

from tarspot.color import paper_sets
from tarspot.errors import FormatError, InputError
from tarspot.sim.field import (
    BUILTIN_FIELDS,
    CLASS_DRY,
    CLASS_GREEN,
    Disease,
    Field,
    FieldConfig,
    Layout,
)


@pytest.fixture(scope="module")
def small() -> Field:
    return Field("small")


def test_builtin_fields_load_and_round_trip(tmp_path) -> None:
    import tomli_w

    for name in BUILTIN_FIELDS:
        cfg = FieldConfig.load(name)
        assert cfg.name == name
        f = tmp_path / f"{name}.toml"
        f.write_text(tomli_w.dumps(cfg.to_dict()))
        assert FieldConfig.load(f) == cfg
    assert FieldConfig.load(None) == FieldConfig.load("default")
    assert FieldConfig.load("default").layout.row_spacing_m == 0.76


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[layout]\nrow_spacing_m = 'wide'\n", "layout.row_spacing_m"),
        ("[layout]\nrow_spacing_m = 5.0\n", "layout.row_spacing_m"),
        ("[layout]\nrows = 3\n", "layout.rows"),
        ("[crop]\ngrowth_stage = 'R9'\n", "crop.growth_stage"),
        ("[soil]\ncolor_rgb = [1, 2]\n", "soil.color_rgb"),
        ("[soil]\nmoisture = 1.5\n", "soil.moisture"),
        ("[disease]\nn_plants = 2.5\n", "disease.n_plants"),
        ("[illumination]\nwhite_balance_rgb = [1, 'x', 1]\n", "illumination.white_balance_rgb"),
        ("[field]\nseed = -1\n", "field.seed"),
        ("[field]\ncolour = 1\n", "field.colour"),
        ("[lighting]\nsun = 3\n", "lighting"),
        ("layout = 3\n", "layout"),
        ("[layout\n", "TOML"),
    ],
)
def test_malformed_field_toml_names_the_key(tmp_path, text: str, key: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(FormatError, match=key.replace(".", r"\.")):
        FieldConfig.load(f)


def test_missing_field_file() -> None:
    with pytest.raises(InputError, match="built-in"):
        Field("/nonexistent/field.toml")


def test_deterministic_and_seeded(small: Field) -> None:
    a = small.render_window(-3.0, -2.0, 160, 140, 0.01, labels=True)
    b = Field("small").render_window(-3.0, -2.0, 160, 140, 0.01, labels=True)
    np.testing.assert_array_equal(a.canopy_rgba, b.canopy_rgba)
    np.testing.assert_array_equal(a.soil_rgb, b.soil_rgb)
    other = Field(dataclasses.replace(small.config, seed=small.seed + 1))
    c = other.render_window(-3.0, -2.0, 160, 140, 0.01)
    assert (c.canopy_rgba != a.canopy_rgba).mean() > 0.1
    pd_a, pd_c = small.diseased, other.diseased
    assert not np.allclose(pd_a["north_m"].to_numpy()[:5], pd_c["north_m"].to_numpy()[:5])


def test_tiles_are_seamless(small: Field) -> None:
    """A window across tile borders equals the stitched tiles (no seams, order independent)."""

    class SmallTiles(Field):
        TILE_PX = 160

    tex = 0.02
    t = SmallTiles.TILE_PX
    size = t * tex
    f = SmallTiles("small")
    tiles = [[f.tile(ty, tx, tex) for tx in (-1, 0)] for ty in (-1, 0)]
    canopy = np.concatenate([np.concatenate([x.canopy_rgba for x in row], 1) for row in tiles], 0)
    soil = np.concatenate([np.concatenate([x.soil_rgb for x in row], 1) for row in tiles], 0)
    win = small.render_window(-size, -size, 2 * t, 2 * t, tex)
    diff_c = np.abs(win.canopy_rgba.astype(int) - canopy.astype(int))
    diff_s = np.abs(win.soil_rgb.astype(int) - soil.astype(int))
    assert (diff_c.max(-1) > 2).mean() < 0.002
    assert (diff_s.max(-1) > 2).mean() < 0.002
    assert (canopy[..., 3] > 0).mean() > 0.5  # the field is planted here


def test_canopy_rows_follow_layout() -> None:
    cfg = FieldConfig.load("small")
    cfg = dataclasses.replace(cfg, crop=dataclasses.replace(cfg.crop, growth_stage="V6"))
    f = Field(cfg)
    w = f.render_window(-2.0, -3.04, 200, 600, 0.01)
    cover_by_east = (w.canopy_rgba[..., 3] > 0).mean(axis=0)
    spectrum = np.abs(np.fft.rfft(cover_by_east - cover_by_east.mean()))
    freqs = np.fft.rfftfreq(len(cover_by_east), d=0.01)
    assert freqs[np.argmax(spectrum)] == pytest.approx(1 / 0.76, rel=0.08)
    # outside the field: bare soil, no canopy
    out = f.render_window(100.0, 100.0, 64, 64, 0.01)
    assert out.canopy_rgba[..., 3].max() == 0
    assert not f.contains(100.0, 100.0) and f.contains(0.0, 0.0)


def test_disease_placement_is_clustered_in_field() -> None:
    cfg = FieldConfig(
        layout=Layout(length_m=120.0, width_m=80.0),
        disease=Disease(n_plants=150, n_patches=3, patch_radius_m=5.0, scattered_frac=0.0),
    )
    f = Field(cfg)
    d = f.diseased
    assert len(d) == 150 and not d.duplicated(["row", "index"]).any()
    assert f.contains(d["north_m"], d["east_m"]).all()
    assert set(d["patch"]) <= {0, 1, 2}
    pts = d[["north_m", "east_m"]].to_numpy()
    nn = cKDTree(pts).query(pts, k=2)[0][:, 1].mean()
    rng = np.random.default_rng(0)
    unif = np.stack([rng.uniform(-60, 60, 150), rng.uniform(-40, 40, 150)], -1)
    nn_unif = cKDTree(unif).query(unif, k=2)[0][:, 1].mean()
    assert nn < 0.4 * nn_unif
    assert d["severity"].between(0.05, 1.0).all()


def test_truth_areas_and_cells(small: Field) -> None:
    plants, cells = small.truth(texel_m=0.008)
    assert len(plants) == len(small.diseased) == 12
    assert (plants["dry_area_m2"] > 0).mean() > 0.8
    assert (plants["dry_area_m2"] <= plants["leaf_area_m2"] + 1e-12).all()
    rho = np.corrcoef(plants["severity"].rank(), plants["dry_area_m2"].rank())[0, 1]
    assert rho > 0.5
    assert cells["dry_area_m2"].sum() == pytest.approx(plants["dry_area_m2"].sum(), rel=1e-6)
    np.testing.assert_allclose(cells["dry_frac"], cells["dry_area_m2"] / 25.0)
    assert cells["n_diseased"].sum() == len(plants)
    # the grid covers the field: 30 m x 20 m -> at least 6 x 4 cells
    assert len(cells) >= 24 and (cells["cell_m"] == 5.0).all()


def test_colours_straddle_the_paper_thresholds() -> None:
    """Dry tissue: Lab catches most, RGB little; green canopy almost never; residue fools HSV."""
    f = Field("default")
    sets = {s.name: s for s in paper_sets()}
    dry, green, residue = [], [], []
    for k in range(8):
        r = f.diseased.iloc[k]
        w = f.render_window(r.north_m - 0.8, r.east_m - 0.8, 160, 160, 0.01, labels=True)
        assert w.canopy_class is not None and w.soil_class is not None
        rgb = w.canopy_rgba[..., :3]
        dry.append(rgb[w.canopy_class == CLASS_DRY])
        green.append(rgb[w.canopy_class == CLASS_GREEN])
        residue.append(w.soil_rgb[w.soil_class == 1])

    def rate(parts: list[np.ndarray], name: str) -> float:
        a = np.concatenate(parts).reshape(-1, 1, 3)
        return float(sets[name].mask(a).mean())

    lab, rgb_, hsv, ycc = (rate(dry, n) for n in ("lab", "rgb", "hsv", "ycbcr"))
    assert lab > 0.75 and lab > hsv and lab > ycc and rgb_ < 0.4 and rgb_ < min(hsv, ycc)
    assert max(rate(green, n) for n in sets) < 0.03
    assert rate(residue, "hsv") > 0.2 > rate(residue, "lab")


def test_large_field_is_generated_on_demand() -> None:
    t0 = time.monotonic()
    f = Field("large")
    assert time.monotonic() - t0 < 2.0
    lay = f.config.layout
    assert lay.length_m * lay.width_m >= 40_000
    corner = f.outline_ne()[2]
    r = f.render_window(corner[0] - 2.0, corner[1] - 2.0, 128, 128, 0.02)
    assert r.canopy_rgba.shape == (128, 128, 4)
    assert len(f._tiles) == 0  # nothing cached until tiles are asked for


def test_row_azimuth_and_coordinates() -> None:
    cfg = FieldConfig(layout=Layout(length_m=40.0, width_m=20.0, row_azimuth_deg=30.0))
    f = Field(cfg)
    rows = np.full(50, 7, np.int64)
    p = f.plants(rows, np.arange(50, dtype=np.int64))
    # plants of one row lie on a line at 30 deg clockwise from north (within the jitter)
    slope = np.polyfit(p["north"], p["east"], 1)[0]
    assert np.degrees(np.arctan(slope)) == pytest.approx(30.0, abs=1.0)
    s, c = f.to_field(p["north"], p["east"])
    np.testing.assert_allclose(s, p["s"], atol=1e-9)
    np.testing.assert_allclose(c, p["c"], atol=1e-9)
    assert np.abs(c - 7.5 * 0.76).max() < 0.03
    corners = f.outline_ne()
    assert f.contains(corners[:, 0], corners[:, 1], margin_m=1e-6).all()
    x, y = corners[:, 1], corners[:, 0]
    assert np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0  # CCW on the map
