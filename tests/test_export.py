"""Exports read back by real parsers: json (+ RFC 7946 rules) and GDAL via pyogrio."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tarspot import export as X
from tarspot.errors import OutputExistsError


def _decimals(x: float) -> int:
    s = repr(float(x))
    return len(s.split(".")[1]) if "." in s and "e" not in s else 0


def _positions(geom):
    t, c = geom["type"], geom["coordinates"]
    if t == "Point":
        return [c]
    if t == "LineString":
        return c
    if t == "Polygon":
        return [p for ring in c for p in ring]
    raise AssertionError(t)


def check_rfc7946(path: Path) -> dict:
    """Parse ``path`` and assert the RFC 7946 rules tarspot promises; returns the object."""
    obj = json.loads(Path(path).read_text(encoding="utf-8"))
    assert obj["type"] == "FeatureCollection"
    assert "crs" not in obj
    for f in obj["features"]:
        assert f["type"] == "Feature" and "crs" not in f
        for k, v in f["properties"].items():
            assert not isinstance(v, (dict, list)), f"nested property {k}"
        for lon, lat, *_rest in _positions(f["geometry"]):
            assert -180 <= lon <= 180 and -90 <= lat <= 90
            assert _decimals(lon) <= 7 and _decimals(lat) <= 7
        if f["geometry"]["type"] == "Polygon":
            ring = f["geometry"]["coordinates"][0]
            assert ring[0] == ring[-1] and len(ring) >= 4
            x = np.array([p[0] for p in ring])
            y = np.array([p[1] for p in ring])
            assert np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0, "exterior ring not CCW"
    return obj


def _wkb_point(b: bytes) -> tuple[float, float]:
    order = "<" if b[0] == 1 else ">"
    (gtype,) = struct.unpack(order + "I", b[1:5])
    assert (gtype & 0xFFFF) % 1000 == 1  # 2D, ISO Z or EWKB-Z point
    return struct.unpack(order + "dd", b[5:21])


def suspects_df():
    return pd.DataFrame({
        "suspect_id": np.array([1, 2], dtype=np.int64),
        "lat_deg": [40.00012345678, 40.0002],
        "lon_deg": [-88.00045678912, -88.0001],
        "score_max": [0.5, float("nan")],
        "n_hits": np.array([3, 1], dtype=np.int64),
        "status": ["confirmed", 'odd "name" <&> é'],
    })


def test_points_geojson_rfc7946_and_gdal(tmp_path):
    pyogrio = pytest.importorskip("pyogrio")
    p = X.points_geojson(suspects_df(), tmp_path / "s.geojson", id_col="suspect_id")
    obj = check_rfc7946(p)
    f0 = obj["features"][0]
    assert f0["geometry"]["coordinates"] == [-88.0004568, 40.0001235]  # lon first, 7 decimals
    assert f0["id"] == 1 and f0["properties"]["suspect_id"] == 1
    assert obj["features"][1]["properties"]["score_max"] is None
    assert obj["features"][1]["properties"]["status"] == 'odd "name" <&> é'
    meta, _, geom, fields = pyogrio.raw.read(p)
    assert "4326" in meta["crs"] and meta["geometry_type"] == "Point"
    names = list(meta["fields"])
    assert fields[names.index("status")][1] == 'odd "name" <&> é'
    assert _wkb_point(geom[0]) == pytest.approx((-88.0004568, 40.0001235))


def test_polygon_rings_made_ccw_and_closed(tmp_path):
    cw = np.array([[0, 0], [0, 1e-4], [1e-4, 1e-4], [1e-4, 0]]) + [-88, 40]  # clockwise lon/lat
    p = X.polygons_geojson([cw, cw[::-1]], pd.DataFrame({"cell": [1, 2]}), tmp_path / "g.geojson")
    obj = check_rfc7946(p)
    assert len(obj["features"]) == 2
    pyogrio = pytest.importorskip("pyogrio")
    meta, *_ = pyogrio.raw.read(p)
    assert meta["geometry_type"] == "Polygon"


def test_track_linestring_drops_nan(tmp_path):
    p = X.track_geojson([-88, -88.0001, float("nan"), -88.0002], [40, 40.0001, 1, 40.0002],
                        tmp_path / "t.geojson", properties={"duration_s": 12.5})
    obj = check_rfc7946(p)
    assert len(obj["features"][0]["geometry"]["coordinates"]) == 3


def test_points_csv_opens_as_geometry_in_gdal(tmp_path):
    pyogrio = pytest.importorskip("pyogrio")
    p = X.points_csv(suspects_df(), tmp_path / "s.csv")
    assert p.with_suffix(".prj").exists() and p.with_suffix(".csvt").exists()
    meta, _, geom, fields = pyogrio.raw.read(p)
    # GDAL's CSV layer type is generic ("Unknown") for a WKT column; every feature is a point
    assert meta["geometry_type"] in ("Point", "Unknown") and all(g is not None for g in geom)
    assert meta["crs"] is not None and ("4326" in meta["crs"] or "WGS" in meta["crs"].upper())
    names = list(meta["fields"])
    types = dict(zip(names, meta["dtypes"]))
    assert types["score_max"] == "float64" and types["n_hits"] == "int64"
    assert types["status"] == "object"
    assert fields[names.index("status")][1] == 'odd "name" <&> é'
    assert math.isnan(fields[names.index("score_max")][1]) or fields[names.index("score_max")][1] is None
    lon, lat = _wkb_point(geom[0])
    assert lon == pytest.approx(-88.00045678912, abs=1e-9) and lat == pytest.approx(40.00012345678, abs=1e-9)


def test_kml_read_by_gdal_and_escaped(tmp_path):
    pyogrio = pytest.importorskip("pyogrio")
    s = suspects_df()
    p = X.suspects_kml(s, tmp_path / "s.kml", name="field <A> & B")
    text = p.read_text(encoding="utf-8")
    assert "&lt;&amp;&gt;" in text and "field &lt;A&gt; &amp; B" in text
    meta, _, geom, fields = pyogrio.raw.read(p)
    assert len(geom) == 2
    lon, lat = _wkb_point(geom[0])[:2]
    assert lon == pytest.approx(-88.0004568, abs=1e-7) and lat == pytest.approx(40.0001235, abs=1e-7)


def test_table_csv_and_json(tmp_path):
    df = pd.DataFrame({"t_s": [0.0, 1.5], "blur": [float("nan"), 2.0], "note": ["a,b", "c"]})
    p = X.table_csv(df, tmp_path / "frames.csv")
    back = pd.read_csv(p)
    assert back["note"].tolist() == ["a,b", "c"] and math.isnan(back["blur"][0])
    j = X.write_json({"x": float("nan"), "y": np.float32(2.5), "z": (1, 2)}, tmp_path / "q.json")
    assert json.loads(j.read_text()) == {"x": None, "y": 2.5, "z": [1, 2]}


def test_refuses_overwrite(tmp_path):
    p = X.write_json({}, tmp_path / "q.json")
    with pytest.raises(OutputExistsError):
        X.write_json({}, p)
    X.write_json({"a": 1}, p, overwrite=True)
    assert json.loads(p.read_text()) == {"a": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["q.json"]  # no temp files left
