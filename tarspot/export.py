"""Map and table outputs: GeoJSON (RFC 7946), CSV with WKT + .prj + .csvt, KML, frames.csv, JSON.

Every writer is atomic (:mod:`tarspot.atomic`) and refuses to replace an existing file unless
``overwrite=True``. Conventions (notes/georef.md §4): GeoJSON positions are ``[lon, lat]`` WGS 84
with at most 7 decimals, no ``crs`` member, exterior rings counter-clockwise and closed, flat scalar
properties (NaN -> null), the feature ``id`` repeated as a property. CSV is UTF-8, comma separated,
``.`` decimals, with a ``WKT`` column GDAL/QGIS read as geometry, a WGS 84 ``.prj`` and a ``.csvt``
of GDAL column types. Strings from input files go through the json / csv / XML escapers.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape as xml_escape

import numpy as np
import pandas as pd

from tarspot.atomic import atomic_open, plain_permissions
from tarspot.atomic import write_text as _atomic_write_text


def publish(path: str | Path) -> Path:
    """Give a written output the permissions a normal file would get (0666 minus the umask).

    ``tempfile.mkstemp`` (used for atomic writes) creates files readable by the owner only; a map
    product is meant to be shared.
    """
    p = Path(path)
    plain_permissions(p)
    return p


def write_text(path: str | Path, text: str, *, overwrite: bool = True) -> Path:
    """Atomic UTF-8 text write, then :func:`publish`."""
    return publish(_atomic_write_text(path, text, overwrite=overwrite))

#: ESRI-style WKT for WGS 84 geographic coordinates (what QGIS/GDAL expect in a .prj sidecar).
WGS84_PRJ = (
    'GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,298.257223563]],'
    'PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]]'
)


def _scalar(v: Any) -> Any:
    """JSON-able scalar: numpy -> Python, NaN/inf -> None."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is pd.NA or v is pd.NaT:
        return None
    return v


def _r(x: float, decimals: int) -> float:
    return round(float(x), decimals)


def ring_ccw(ring_lonlat: np.ndarray) -> np.ndarray:
    """Closed, counter-clockwise (right-hand rule) copy of a (K, 2) lon/lat ring."""
    r = np.asarray(ring_lonlat, float)
    if len(r) and not np.array_equal(r[0], r[-1]):
        r = np.vstack([r, r[:1]])
    x, y = r[:, 0], r[:, 1]
    area2 = float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))
    return r[::-1].copy() if area2 < 0 else r


def feature(
    geometry: Mapping[str, Any], properties: Mapping[str, Any], *, fid: Any | None = None
) -> dict[str, Any]:
    props = {str(k): _scalar(v) for k, v in properties.items()}
    f: dict[str, Any] = {"type": "Feature", "geometry": dict(geometry), "properties": props}
    if fid is not None:
        f["id"] = _scalar(fid)
    return f


def point(lon: float, lat: float, *, decimals: int = 7) -> dict[str, Any]:
    return {"type": "Point", "coordinates": [_r(lon, decimals), _r(lat, decimals)]}


def polygon(ring_lonlat: np.ndarray, *, decimals: int = 7) -> dict[str, Any]:
    r = ring_ccw(ring_lonlat)
    coords = [[_r(x, decimals), _r(y, decimals)] for x, y in r]
    coords[-1] = coords[0]  # rounding must not open the ring
    return {"type": "Polygon", "coordinates": [coords]}


def linestring(lon: Sequence[float], lat: Sequence[float], *, decimals: int = 7) -> dict[str, Any]:
    return {
        "type": "LineString",
        "coordinates": [[_r(x, decimals), _r(y, decimals)] for x, y in zip(lon, lat)],
    }


def write_geojson(
    path: str | Path,
    features: Iterable[Mapping[str, Any]],
    *,
    overwrite: bool = False,
    name: str | None = None,
) -> Path:
    """Write a FeatureCollection (compact JSON, UTF-8) atomically. Foreign member ``name`` only."""
    fc: dict[str, Any] = {"type": "FeatureCollection"}
    if name:
        fc["name"] = name
    fc["features"] = list(features)
    text = json.dumps(fc, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    return write_text(path, text + "\n", overwrite=overwrite)


def points_geojson(
    df: pd.DataFrame,
    path: str | Path,
    *,
    id_col: str | None = None,
    lat_col: str = "lat_deg",
    lon_col: str = "lon_deg",
    columns: Sequence[str] | None = None,
    decimals: int = 7,
    overwrite: bool = False,
    name: str | None = None,
) -> Path:
    """One Point feature per row; properties are ``columns`` (default all but lat/lon)."""
    cols = list(columns) if columns is not None else [c for c in df.columns if c not in (lat_col, lon_col)]
    feats = []
    for rec in df.to_dict("records"):
        feats.append(
            feature(
                point(rec[lon_col], rec[lat_col], decimals=decimals),
                {c: rec[c] for c in cols},
                fid=rec[id_col] if id_col else None,
            )
        )
    return write_geojson(path, feats, overwrite=overwrite, name=name)


def polygons_geojson(
    rings_lonlat: Sequence[np.ndarray],
    props: pd.DataFrame,
    path: str | Path,
    *,
    id_col: str | None = None,
    decimals: int = 7,
    overwrite: bool = False,
    name: str | None = None,
) -> Path:
    """One Polygon feature per ring (rings need ≥ 3 distinct points; others are skipped)."""
    feats = []
    for ring, rec in zip(rings_lonlat, props.to_dict("records")):
        if len(ring) < 3:
            continue
        attrs: dict[str, Any] = {str(k): v for k, v in rec.items()}
        feats.append(feature(polygon(ring, decimals=decimals), attrs, fid=attrs[id_col] if id_col else None))
    return write_geojson(path, feats, overwrite=overwrite, name=name)


def track_geojson(
    lon: Sequence[float] | np.ndarray,
    lat: Sequence[float] | np.ndarray,
    path: str | Path,
    *,
    properties: Mapping[str, Any] | None = None,
    decimals: int = 7,
    overwrite: bool = False,
) -> Path:
    """The flight path as one LineString (non-finite points dropped)."""
    lo, la = np.asarray(lon, float), np.asarray(lat, float)
    ok = np.isfinite(lo) & np.isfinite(la)
    feats = []
    if ok.sum() >= 2:
        feats.append(feature(linestring(lo[ok], la[ok], decimals=decimals), properties or {}))
    return write_geojson(path, feats, overwrite=overwrite, name="track")


# ---------------------------------------------------------------------------------- CSV
def _csvt_type(s: pd.Series) -> str:
    if pd.api.types.is_bool_dtype(s):
        return "Integer(Boolean)"
    if pd.api.types.is_integer_dtype(s):
        return "Integer64"
    if pd.api.types.is_float_dtype(s):
        return "Real"
    return "String"


def _fmt_cell(v: Any, decimals: int) -> str:
    v = _scalar(v)
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(round(v, decimals)) if abs(v) < 1e15 else repr(v)
    return str(v)


def points_csv(
    df: pd.DataFrame,
    path: str | Path,
    *,
    lat_col: str = "lat_deg",
    lon_col: str = "lon_deg",
    decimals: int = 9,
    overwrite: bool = False,
) -> Path:
    """CSV with ``lat, lon`` first, the other columns, and ``WKT`` (``POINT (lon lat)``) last.

    Writes ``<name>.prj`` (WGS 84) and ``<name>.csvt`` beside it, so GDAL/QGIS open it as points
    with typed fields. Returns the CSV path.
    """
    path = Path(path)
    rest = [c for c in df.columns if c not in (lat_col, lon_col)]
    header = ["lat", "lon", *rest, "WKT"]
    types = ["Real", "Real", *(_csvt_type(df[c]) for c in rest), "WKT"]
    with atomic_open(path, "w", overwrite=overwrite) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for rec in df.to_dict("records"):
            lat, lon = _scalar(rec[lat_col]), _scalar(rec[lon_col])
            wkt = f"POINT ({lon:.9f} {lat:.9f})" if lat is not None and lon is not None else ""
            w.writerow(
                [_fmt_cell(lat, 9), _fmt_cell(lon, 9), *(_fmt_cell(rec[c], decimals) for c in rest), wkt]
            )
    publish(path)
    write_text(path.with_suffix(".prj"), WGS84_PRJ, overwrite=True)
    write_text(path.with_suffix(".csvt"), ",".join(f'"{t}"' for t in types) + "\n", overwrite=True)
    return path


def table_csv(df: pd.DataFrame, path: str | Path, *, decimals: int = 9, overwrite: bool = False) -> Path:
    """A plain CSV table (frames.csv), atomic; NaN written as empty cells."""
    with atomic_open(path, "w", overwrite=overwrite) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([str(c) for c in df.columns])
        for row in df.itertuples(index=False):
            w.writerow([_fmt_cell(v, decimals) for v in row])
    return publish(path)


def write_json(obj: Any, path: str | Path, *, overwrite: bool = False) -> Path:
    """Pretty JSON with NaN/inf as null and numpy scalars converted."""

    def clean(x: Any) -> Any:
        if isinstance(x, Mapping):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, np.ndarray):
            return [clean(v) for v in x.tolist()]
        if isinstance(x, Path):
            return str(x)
        return _scalar(x)

    text = json.dumps(clean(obj), indent=2, ensure_ascii=False, allow_nan=False, default=str)
    return write_text(path, text + "\n", overwrite=overwrite)


# ---------------------------------------------------------------------------------- KML
_STATUS_STYLE = {"confirmed": "ff0000ff", "tentative": "ff00a5ff"}  # aabbggrr: red, orange


def suspects_kml(
    suspects: pd.DataFrame,
    path: str | Path,
    *,
    name: str = "tarspot suspects",
    description: str = "",
    fields: Sequence[str] = (
        "suspect_id", "status", "score_max", "score_mean", "n_hits", "n_frames", "sigma_m",
        "area_m2_max", "best_frame",
    ),
    overwrite: bool = False,
) -> Path:
    """KML 2.2 document for Google Earth: one Placemark per suspect with ExtendedData fields."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<kml xmlns="http://www.opengis.net/kml/2.2">',
        "<Document>",
        f"<name>{xml_escape(name)}</name>",
    ]
    if description:
        out.append(f"<description>{xml_escape(description)}</description>")
    for status, colour in _STATUS_STYLE.items():
        out.append(
            f'<Style id="{status}"><IconStyle><color>{colour}</color><scale>0.8</scale>'
            "<Icon><href>http://maps.google.com/mapfiles/kml/shapes/placemark_circle.png</href>"
            "</Icon></IconStyle></Style>"
        )
    for rec in suspects.to_dict("records"):
        status = str(rec.get("status", "tentative"))
        lon, lat = float(rec["lon_deg"]), float(rec["lat_deg"])
        if not (math.isfinite(lon) and math.isfinite(lat)):
            continue
        data = "".join(
            f'<Data name="{xml_escape(str(f))}"><value>{xml_escape(_fmt_cell(rec.get(f), 6))}</value></Data>'
            for f in fields
            if f in rec
        )
        label = f"suspect {rec.get('suspect_id', '')}"
        desc = (
            f"score max {_fmt_cell(rec.get('score_max'), 3)}, seen in "
            f"{_fmt_cell(rec.get('n_frames'), 0)} frames, ±{_fmt_cell(rec.get('sigma_m'), 2)} m"
        )
        style = status if status in _STATUS_STYLE else "tentative"
        out.append(
            f"<Placemark><name>{xml_escape(label)}</name>"
            f"<description>{xml_escape(desc)}</description>"
            f"<styleUrl>#{style}</styleUrl><ExtendedData>{data}</ExtendedData>"
            f"<Point><coordinates>{lon:.7f},{lat:.7f},0</coordinates></Point></Placemark>"
        )
    out += ["</Document>", "</kml>"]
    return write_text(path, "\n".join(out) + "\n", overwrite=overwrite)
