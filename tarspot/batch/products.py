"""Reading an analyzed flight's folder back (detections, grid, quality) and writing layers.

The field merge works from the files ``pipeline.analyze`` wrote, not from in-memory results, so it
can run on any worker that sees the shared storage, long after (or in another run than) the flight
tasks. The writers are thin wrappers of :mod:`tarspot.export` (the same GeoJSON / CSV+WKT
conventions as a flight's own layers).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot import atomic
from tarspot.batch.merge import FlightLayers
from tarspot.errors import FormatError


# ---------------------------------------------------------------------------- reading
def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise FormatError(f"{path}: unreadable JSON ({e})") from None


def read_detections(path: Path) -> pd.DataFrame:
    """A flight's ``detections.csv`` as :data:`tarspot.detect.DETECTION_COLUMNS` (lat/lon renamed)."""
    if not path.is_file() or path.stat().st_size == 0:
        return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in ("lat_deg", "lon_deg")})
    try:
        df = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise FormatError(f"{path}: unreadable CSV ({e})") from None
    ren = {}
    if "lat_deg" not in df and "lat" in df:
        ren["lat"] = "lat_deg"
    if "lon_deg" not in df and "lon" in df:
        ren["lon"] = "lon_deg"
    df = df.rename(columns=ren)
    for col in ("lat_deg", "lon_deg"):
        if col not in df:
            raise FormatError(f"{path}: no '{col[:3]}' column")
    if "sigma_m" not in df:
        raise FormatError(f"{path}: no 'sigma_m' column (per-detection uncertainty)")
    defaults = {"score": 0.0, "area_m2": 0.0, "frame_index": 0, "t_video_s": np.nan,
                "t_log_s": np.nan, "off_nadir_rad": 0.0, "sharpness": 1.0}
    for col, val in defaults.items():
        if col not in df:
            df[col] = val
    df["frame_index"] = pd.to_numeric(df["frame_index"], errors="coerce").fillna(-1).astype(np.int64)
    return df


def read_grid_cells(path: Path) -> tuple[pd.DataFrame, float, float]:
    """A flight's ``grid.geojson`` as cells with corners, plus (cell_m, azimuth_rad).

    Returns a DataFrame with ``corners_lat``, ``corners_lon`` (4-tuples) and ``observed_m2,
    dry_m2, n_looks, observed_frac``; the cell size and grid azimuth are measured from the
    polygons themselves (so any anchor or orientation the flight used is honoured).
    """
    cols = ["corners_lat", "corners_lon", "observed_m2", "dry_m2", "n_looks", "observed_frac"]
    empty = pd.DataFrame({c: pd.Series(dtype=object) for c in cols})
    doc = _read_json(path)
    if doc is None:
        return empty, float("nan"), float("nan")
    feats = doc.get("features") if isinstance(doc, dict) else None
    if not isinstance(feats, list):
        raise FormatError(f"{path}: not a GeoJSON FeatureCollection")
    rows = []
    declared: list[tuple[float, float]] = []
    for f in feats:
        geom = (f or {}).get("geometry") or {}
        if geom.get("type") != "Polygon" or not geom.get("coordinates"):
            continue
        ring = geom["coordinates"][0]
        if len(ring) < 4:
            continue
        pts = ring[:4]
        props = f.get("properties") or {}

        def num(key: str, default: float = 0.0, props: dict[str, Any] = props) -> float:
            v = props.get(key, default)
            try:
                v = float(v)
            except (TypeError, ValueError):
                return default
            return v if math.isfinite(v) else default

        if "cell_m" in props and "azimuth_deg" in props:
            declared.append((num("cell_m", float("nan")), num("azimuth_deg", float("nan"))))
        rows.append({
            "corners_lat": tuple(float(p[1]) for p in pts),
            "corners_lon": tuple(float(p[0]) for p in pts),
            "observed_m2": num("observed_m2"),
            "dry_m2": num("dry_m2"),
            "n_looks": num("n_looks", 1.0),
            "observed_frac": num("observed_frac", 1.0),
        })
    if not rows:
        return empty, float("nan"), float("nan")
    cells = pd.DataFrame(rows, columns=cols)
    if declared and all(math.isfinite(c) and math.isfinite(a) for c, a in declared[:1]):
        # analyze states its grid (cell size, azimuth) on every cell: trust it over a measurement
        cell_m, az_deg = declared[0]
        return cells, float(cell_m), math.radians(az_deg) % (math.pi / 2)
    cell_m, az = _measure_grid(cells)
    return cells, cell_m, az


def _measure_grid(cells: pd.DataFrame) -> tuple[float, float]:
    from tarspot.geo.earth import metres_per_degree

    lat = np.array([list(x) for x in cells["corners_lat"]], float)
    lon = np.array([list(x) for x in cells["corners_lon"]], float)
    m_lat, m_lon = metres_per_degree(float(np.mean(lat)))
    n = (lat - lat[:, :1]) * m_lat
    e = (lon - lon[:, :1]) * m_lon
    dn, de = n[:, 1] - n[:, 0], e[:, 1] - e[:, 0]
    side = np.hypot(dn, de)
    dn2, de2 = n[:, 2] - n[:, 1], e[:, 2] - e[:, 1]
    side2 = np.hypot(dn2, de2)
    cell_m = float(np.median(np.concatenate([side, side2])))
    # orientation of the first edge, modulo 90° (square cells look the same rotated by 90°)
    from tarspot.batch.merge import _axial_mean

    ang = np.arctan2(de, dn)
    az = _axial_mean(ang.tolist(), np.ones(len(ang)).tolist(), math.pi / 2)
    if az > math.pi / 2 - 1e-9:
        az = 0.0
    if cell_m > 0:
        cell_m = round(cell_m, 3)
    return cell_m, az


def read_looks(flight_dir: Path, options: dict[str, Any]) -> pd.DataFrame:
    """The looks of a flight (:data:`tarspot.batch.merge.LOOK_COLUMNS`) from its
    ``footprints.geojson`` and ``frames.csv``: footprint outline, nadir point, off-nadir range."""
    from tarspot.batch.merge import LOOK_COLUMNS

    empty = pd.DataFrame({c: pd.Series(dtype=object) for c in LOOK_COLUMNS})
    doc = _read_json(flight_dir / "footprints.geojson")
    frames_path = flight_dir / "frames.csv"
    if not isinstance(doc, dict) or not frames_path.is_file() or frames_path.stat().st_size == 0:
        return empty
    try:
        frames = pd.read_csv(frames_path, usecols=["frame_index", "lat_deg", "lon_deg", "agl_m"])
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return empty
    by_frame = frames.drop_duplicates("frame_index").set_index("frame_index")
    canopy = float(options.get("canopy_height_m") or 0.0)
    tan_max = math.tan(math.radians(float(options.get("max_off_nadir_deg") or 60.0)))
    rows = []
    for f in doc.get("features") or []:
        geom = (f or {}).get("geometry") or {}
        fi = ((f or {}).get("properties") or {}).get("frame_index")
        if geom.get("type") != "Polygon" or fi is None or int(fi) not in by_frame.index:
            continue
        ring = geom["coordinates"][0][:-1]
        fr = by_frame.loc[int(fi)]
        h = float(fr["agl_m"]) - canopy
        if len(ring) < 3 or not math.isfinite(h):
            continue
        rows.append({"frame_index": int(fi), "ring_lat": tuple(float(p[1]) for p in ring),
                     "ring_lon": tuple(float(p[0]) for p in ring),
                     "nadir_lat_deg": float(fr["lat_deg"]), "nadir_lon_deg": float(fr["lon_deg"]),
                     "max_range_m": h * tan_max})
    return pd.DataFrame(rows, columns=list(LOOK_COLUMNS)) if rows else empty


def cluster_options(options: dict[str, Any]) -> Any:
    """The :class:`tarspot.detect.ClusterOptions` a flight was aggregated with (from its options)."""
    from tarspot import detect

    kw: dict[str, Any] = {}
    if isinstance(options.get("link_max_m"), (int, float)):
        kw["max_link_m"] = float(options["link_max_m"])
    if isinstance(options.get("min_frames_confirmed"), int):
        kw["min_frames"] = int(options["min_frames_confirmed"])
    if isinstance(options.get("gps_sigma_m"), (int, float)):
        kw["gps_sigma_m"] = float(options["gps_sigma_m"])
    return detect.ClusterOptions(**kw)


def load_layers(flight_id: str, flight_dir: str | os.PathLike[str]) -> FlightLayers:
    """The :class:`FlightLayers` of an analyzed flight folder."""
    d = Path(flight_dir)
    det = read_detections(d / "detections.csv")
    cells, cell_m, az = read_grid_cells(d / "grid.geojson")
    q = read_quality(d)
    raw = q.get("options")
    opts: dict[str, Any] = raw if isinstance(raw, dict) else {}
    return FlightLayers(flight_id=flight_id, detections=det, cells=cells, cell_m=cell_m,
                        azimuth_rad=az, looks=read_looks(d, opts), cluster=cluster_options(opts))


def read_quality(flight_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """``quality.json`` of a flight folder ({} when absent)."""
    q = _read_json(Path(flight_dir) / "quality.json")
    return q if isinstance(q, dict) else {}


# ---------------------------------------------------------------------------- writing
def write_points(df: pd.DataFrame, stem: Path, *, id_col: str | None = None,
                 name: str | None = None) -> tuple[Path, Path]:
    """``<stem>.geojson`` and ``<stem>.csv`` (+ .prj, .csvt) of point rows (``lat_deg, lon_deg``)."""
    from tarspot import export

    gj = export.points_geojson(df, stem.with_suffix(".geojson"), id_col=id_col, overwrite=True,
                               name=name)
    cs = export.points_csv(df, stem.with_suffix(".csv"), overwrite=True)
    return gj, cs


def write_polygons(df: pd.DataFrame, corners_lat: np.ndarray, corners_lon: np.ndarray,
                   stem: Path, *, name: str | None = None) -> tuple[Path, Path]:
    """``<stem>.geojson`` (polygons) and ``<stem>.csv`` with a polygon ``WKT`` column, .prj, .csvt."""
    from tarspot import export

    rings = [np.column_stack([lo, la]) for la, lo in zip(corners_lat, corners_lon)]
    gj = export.polygons_geojson(rings, df, stem.with_suffix(".geojson"), overwrite=True, name=name)
    table = df.copy()
    table["WKT"] = [_polygon_wkt(r) for r in rings]
    return gj, write_wkt_table(table, stem.with_suffix(".csv"))


def write_wkt_table(table: pd.DataFrame, path: Path) -> Path:
    """A CSV whose ``WKT`` column GDAL reads as geometry, with WGS 84 ``.prj`` and ``.csvt``."""
    from tarspot import export

    export.table_csv(table, path, overwrite=True)
    types = [("WKT" if c == "WKT" else export._csvt_type(table[c])) for c in table.columns]
    atomic.write_text(path.with_suffix(".prj"), export.WGS84_PRJ)
    atomic.write_text(path.with_suffix(".csvt"), ",".join(f'"{t}"' for t in types) + "\n")
    return path


def _polygon_wkt(ring_lonlat: np.ndarray) -> str:
    from tarspot import export

    r = export.ring_ccw(ring_lonlat)
    pts = ", ".join(f"{x:.9f} {y:.9f}" for x, y in r[:-1])
    x0, y0 = r[0]
    return f"POLYGON (({pts}, {x0:.9f} {y0:.9f}))"


def write_table(df: pd.DataFrame, path: Path) -> Path:
    from tarspot import export

    return export.table_csv(df, path, overwrite=True)
