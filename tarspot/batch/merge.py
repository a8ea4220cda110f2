"""Field-level merge of several flights: suspects across flights, one severity grid, a season row.

Pure computation on DataFrames (what :mod:`tarspot.batch.products` reads back from each flight's
output folder). The clustering and the grid are :mod:`tarspot.detect`'s own functions, run again
on the union of the flights' detections in one field frame, so a field map follows exactly the
rules of a flight map.

Field frame
-----------
Each flight's local NED is about its own EKF origin, so flights are first brought into one frame:
a local tangent plane (``projection="wgs84"``) about a fixed field anchor, with the grid azimuth of
the field's flights. Detections move by their lat/lon. Grid cells of a flight (polygons with the
areas observed and dry) are redistributed onto the field grid by sub-sampling each cell into
``sub × sub`` equal parts; when the flights' grids coincide with the field grid (same anchor and
azimuth) this is exact, otherwise the error is bounded by a sub-cell (1.25 m for 5 m cells).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from tarspot import detect
from tarspot.geo.earth import Origin, geodetic_to_ned

#: Frame indices of flight ``k`` become ``k * FRAME_STRIDE + frame_index`` in the merged table.
FRAME_STRIDE = 1_000_000_000

FIELD_SUSPECT_COLUMNS: tuple[str, ...] = (
    *[c for c in detect.SUSPECT_COLUMNS if c not in ("first_t_log_s", "last_t_log_s")],
    "n_flights",
    "flights",
    "best_flight",
    "first_seen_utc",
    "last_seen_utc",
)
"""Field suspects: :data:`tarspot.detect.SUSPECT_COLUMNS` (without the per-log times, which have no
common clock across flights; ``best_frame`` is the frame number *within* ``best_flight``), plus
``n_flights`` (flights that saw it), ``flights`` (their ids, ``;``-separated), ``best_flight``."""

FIELD_GRID_COLUMNS: tuple[str, ...] = (*detect.GRID_COLUMNS, "n_flights")
"""Field grid: :data:`tarspot.detect.GRID_COLUMNS` plus ``n_flights`` (flights that observed the cell).
``n_looks`` is the sum of the flights' looks; ``observed_frac`` the largest of the flights'."""

GRID_CELL_INPUT_COLUMNS: tuple[str, ...] = (
    "observed_m2",
    "dry_m2",
    "n_looks",
    "observed_frac",
)


@dataclass(frozen=True)
class FlightLayers:
    """The parts of one analyzed flight the field merge needs.

    Attributes
    ----------
    flight_id : str
        The flight.
    detections : DataFrame
        :data:`tarspot.detect.DETECTION_COLUMNS` (at least ``lat_deg, lon_deg, sigma_m, score,
        area_m2, frame_index, t_video_s, off_nadir_rad``).
    cells : DataFrame
        One row per grid cell of the flight: ``corners_lat`` and ``corners_lon`` (4-tuples, the
        cell's corners in order) and :data:`GRID_CELL_INPUT_COLUMNS`.
    cell_m : float
        The flight's grid cell size (m); NaN if it has no cells.
    azimuth_rad : float
        The flight's grid azimuth (clockwise from north, in [0, π/2)); NaN if no cells.
    """

    flight_id: str
    detections: pd.DataFrame
    cells: pd.DataFrame
    cell_m: float = float("nan")
    azimuth_rad: float = float("nan")
    looks: pd.DataFrame | None = None
    cluster: detect.ClusterOptions | None = None


LOOK_COLUMNS: tuple[str, ...] = ("frame_index", "ring_lat", "ring_lon", "nadir_lat_deg",
                                 "nadir_lon_deg", "max_range_m")
"""A flight's looks (one per analysed frame with a footprint): ``ring_lat``/``ring_lon`` tuples of
the footprint outline, the nadir point, and the off-nadir range limit (m), as analyze uses them to
count how often a suspect could have been seen."""


@dataclass(frozen=True)
class FieldFrame:
    """The common frame of a field: anchor (origin of the local plane) and grid."""

    origin: Origin
    grid: detect.GridSpec


def _axial_mean(angles: Sequence[float], weights: Sequence[float], period: float) -> float:
    """Mean of angles defined modulo ``period`` (e.g. π/2 for square-cell grid orientation)."""
    a = np.asarray(angles, float)
    w = np.asarray(weights, float)
    ok = np.isfinite(a) & (w > 0)
    if not ok.any():
        return 0.0
    k = 2 * math.pi / period
    c = np.sum(w[ok] * np.cos(k * a[ok]))
    s = np.sum(w[ok] * np.sin(k * a[ok]))
    return float((math.atan2(s, c) / k) % period)


def field_frame(
    layers: Sequence[FlightLayers],
    *,
    anchor: tuple[float, float] | None = None,
    cell_m: float | None = None,
    azimuth_rad: float | None = None,
) -> FieldFrame:
    """Choose the field frame for ``layers``.

    ``anchor`` (lat, lon) defaults to the first flight's first grid corner (else its first
    detection), rounded to 1e-6°, so the field grid does not move when later flights are added.
    Cell size and azimuth default to the flights' (median / axial mean weighted by cell count);
    5 m and 0 when no flight has a grid.
    """
    if anchor is None:
        for lay in layers:
            if len(lay.cells):
                anchor = (float(lay.cells["corners_lat"].iloc[0][0]),
                          float(lay.cells["corners_lon"].iloc[0][0]))
                break
            if len(lay.detections):
                anchor = (float(lay.detections["lat_deg"].iloc[0]),
                          float(lay.detections["lon_deg"].iloc[0]))
                break
    if anchor is None:
        anchor = (0.0, 0.0)
    lat0, lon0 = (round(anchor[0], 6), round(anchor[1], 6))
    sizes = [lay.cell_m for lay in layers if math.isfinite(lay.cell_m)]
    if cell_m is None:
        cell_m = float(np.median(sizes)) if sizes else 5.0
    if azimuth_rad is None:
        azimuth_rad = _axial_mean(
            [lay.azimuth_rad for lay in layers], [max(len(lay.cells), 1) for lay in layers],
            math.pi / 2,
        )
    return FieldFrame(
        origin=Origin(lat0, lon0, 0.0, "wgs84"),
        grid=detect.GridSpec(cell_m=float(cell_m), azimuth_rad=float(azimuth_rad)),
    )


def _to_field(lat: np.ndarray, lon: np.ndarray, origin: Origin) -> tuple[np.ndarray, np.ndarray]:
    n, e, _ = geodetic_to_ned(lat, lon, np.zeros_like(np.asarray(lat, float)), origin)
    return np.asarray(n, float), np.asarray(e, float)


#: Each flight gets its own stretch of one clock, far from every other flight's.
_FLIGHT_CLOCK_STRIDE_S = 1e8


def _utc_seconds(d: pd.DataFrame) -> np.ndarray:
    """UTC (Unix s) of each detection from its ``utc`` column; NaN where unknown."""
    if "utc" not in d:
        return np.full(len(d), np.nan)
    t = pd.to_datetime(d["utc"], utc=True, errors="coerce", format="ISO8601")
    return (t - pd.Timestamp("1970-01-01", tz="UTC")).dt.total_seconds().to_numpy(float)


def field_cluster_options(layers: Sequence[FlightLayers]) -> detect.ClusterOptions:
    """The flights' own clustering rules (the first flight's; GNSS σ the largest of them)."""
    opts = [lay.cluster for lay in layers if lay.cluster is not None]
    if not opts:
        return detect.ClusterOptions()
    return dataclasses.replace(opts[0], gps_sigma_m=max(o.gps_sigma_m for o in opts))


def _field_looks(layers: Sequence[FlightLayers], frame: FieldFrame) -> list[detect.Look]:
    out = []
    for k, lay in enumerate(layers):
        lk = lay.looks
        if lk is None or len(lk) == 0:
            continue
        for rec in lk.to_dict("records"):
            n, e = _to_field(np.asarray(rec["ring_lat"], float), np.asarray(rec["ring_lon"], float),
                             frame.origin)
            nn, ne = _to_field(np.array([rec["nadir_lat_deg"]]), np.array([rec["nadir_lon_deg"]]),
                               frame.origin)
            out.append(detect.Look(k * FRAME_STRIDE + int(rec["frame_index"]),
                                   np.column_stack([n, e]), (float(nn[0]), float(ne[0])),
                                   float(rec["max_range_m"])))
    return out


def merge_suspects(
    layers: Sequence[FlightLayers],
    frame: FieldFrame,
    *,
    options: detect.ClusterOptions | None = None,
) -> pd.DataFrame:
    """De-duplicate the detections of all flights into field suspects (:data:`FIELD_SUSPECT_COLUMNS`).

    The detections of every flight are moved into the field frame by their lat/lon and clustered
    together with :func:`tarspot.detect.aggregate`, with the flights' looks, so a plant seen by
    two flights is one suspect with ``n_flights = 2`` and its hit fraction counts both flights'
    looks. Each flight's log times are moved onto its own stretch of one clock, far from the
    others: ``detect``'s link radius assumes detections close in time share their GNSS bias,
    which holds within a flight but not between two flights (another pass, often another day,
    possibly another receiver), even when their clocks happen to overlap.
    """
    options = options or field_cluster_options(layers)
    parts = []
    for k, lay in enumerate(layers):
        d = lay.detections
        if len(d) == 0:
            continue
        d = d.copy()
        n, e = _to_field(d["lat_deg"].to_numpy(float), d["lon_deg"].to_numpy(float), frame.origin)
        d["north_m"], d["east_m"] = n, e
        d["frame_index"] = k * FRAME_STRIDE + d["frame_index"].to_numpy(np.int64)
        d["_flight"] = k
        for col, default in (("t_log_s", np.nan), ("sharpness", 1.0), ("off_nadir_rad", 0.0)):
            if col not in d:
                d[col] = default
        d["_utc"] = _utc_seconds(d)
        d["t_log_s"] = k * _FLIGHT_CLOCK_STRIDE_S + d["t_log_s"].to_numpy(float)
        parts.append(d)
    if not parts:
        return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in FIELD_SUSPECT_COLUMNS})
    det = pd.concat(parts, ignore_index=True)
    det = det[np.isfinite(det["north_m"]) & np.isfinite(det["east_m"])].reset_index(drop=True)
    looks = _field_looks(layers, frame)
    sus = detect.aggregate(det, origin=frame.origin, options=options, looks=looks or None)
    # Which flights saw each suspect: the same uncertainty-aware graph aggregate() clusters on,
    # matched to the suspects by their (identical) inverse-variance weighted centres.
    sig = np.maximum(det["sigma_m"].to_numpy(float), 1e-3)
    lab = detect.cluster_labels(det["north_m"].to_numpy(float), det["east_m"].to_numpy(float),
                                sig, options, det["t_log_s"].to_numpy(float))
    w = 1.0 / sig**2
    g = pd.DataFrame({"lab": lab, "w": w, "wn": w * det["north_m"], "we": w * det["east_m"],
                      "flight": det["_flight"], "utc": det["_utc"]}).groupby("lab")
    sums = g[["w", "wn", "we"]].sum()
    centres = np.column_stack([sums["wn"] / sums["w"], sums["we"] / sums["w"]])
    flight_sets = g["flight"].agg(lambda s: ";".join(str(x) for x in sorted(set(s.tolist()))))
    from scipy.spatial import cKDTree

    _, idx = cKDTree(centres).query(np.column_stack([sus["north_m"], sus["east_m"]]))
    sets = [[int(x) for x in str(v).split(";")] for v in flight_sets.iloc[np.asarray(idx)]]
    ids = [lay.flight_id for lay in layers]
    sus["n_flights"] = np.array([len(s) for s in sets], dtype=np.int64)
    sus["flights"] = [";".join(ids[k] for k in s) for s in sets]
    bf = sus["best_frame"].to_numpy(np.int64)
    sus["best_flight"] = [ids[int(k)] for k in bf // FRAME_STRIDE]
    sus["best_frame"] = bf % FRAME_STRIDE
    pick = np.asarray(idx)
    sus["first_seen_utc"] = [_iso(x) for x in g["utc"].min().to_numpy(float)[pick]]
    sus["last_seen_utc"] = [_iso(x) for x in g["utc"].max().to_numpy(float)[pick]]
    return sus[list(FIELD_SUSPECT_COLUMNS)].reset_index(drop=True)


def _iso(t: float) -> str:
    if not math.isfinite(t):
        return ""
    ms = int(round(t * 1000.0))
    ts = pd.Timestamp(ms, unit="ms", tz="UTC")
    return ts.strftime("%Y-%m-%dT%H:%M:%S.") + f"{ms % 1000:03d}Z"


def _subsample(corners_n: np.ndarray, corners_e: np.ndarray, sub: int) -> tuple[np.ndarray, np.ndarray]:
    """(N,4) quad corners -> (N, sub*sub) bilinear sub-cell centres."""
    t = (np.arange(sub) + 0.5) / sub
    uu, vv = np.meshgrid(t, t)
    uu, vv = uu.ravel()[None, :], vv.ravel()[None, :]

    def interp(c: np.ndarray) -> np.ndarray:
        c0, c1, c2, c3 = (c[:, i : i + 1] for i in range(4))
        return (1 - uu) * (1 - vv) * c0 + (1 - uu) * vv * c1 + uu * vv * c2 + uu * (1 - vv) * c3

    return interp(corners_n), interp(corners_e)


def remap_cells(
    lay: FlightLayers, frame: FieldFrame, *, sub: int = 4
) -> pd.DataFrame:
    """One flight's grid cells on the field grid: ``cell_i, cell_j, observed_m2, dry_m2,
    n_looks, observed_frac`` (areas conserved; looks and observed share weighted by overlap)."""
    cols = ["cell_i", "cell_j", "observed_m2", "dry_m2", "n_looks", "observed_frac"]
    c = lay.cells
    if len(c) == 0:
        return pd.DataFrame({k: pd.Series(dtype=np.float64) for k in cols})
    lat = np.array([list(x) for x in c["corners_lat"]], float)
    lon = np.array([list(x) for x in c["corners_lon"]], float)
    n, e = _to_field(lat.ravel(), lon.ravel(), frame.origin)
    pn, pe = _subsample(n.reshape(lat.shape), e.reshape(lat.shape), sub)
    share = 1.0 / (sub * sub)
    ci, cj = frame.grid.cell_of(pn.ravel(), pe.ravel())
    rep = np.repeat(np.arange(len(c)), sub * sub)
    own_area = lay.cell_m**2 if math.isfinite(lay.cell_m) else frame.grid.cell_m**2
    field_area = frame.grid.cell_m**2
    df = pd.DataFrame(
        {
            "cell_i": ci,
            "cell_j": cj,
            "observed_m2": c["observed_m2"].to_numpy(float)[rep] * share,
            "dry_m2": c["dry_m2"].to_numpy(float)[rep] * share,
            "_looks_w": c["n_looks"].to_numpy(float)[rep] * share,
            "_w": np.full(len(rep), share),
            "observed_frac": c["observed_frac"].to_numpy(float)[rep] * share * own_area / field_area,
        }
    )
    out = df.groupby(["cell_i", "cell_j"], as_index=False).sum()
    out["n_looks"] = np.rint(out.pop("_looks_w") / out.pop("_w")).astype(np.int64)
    out["observed_frac"] = out["observed_frac"].clip(upper=1.0)
    return out[cols]


def merge_grid(
    layers: Sequence[FlightLayers],
    frame: FieldFrame,
    *,
    suspects: pd.DataFrame | None = None,
    classes: detect.SeverityClasses | None = None,
    sub: int = 4,
) -> pd.DataFrame:
    """The field severity grid (:data:`FIELD_GRID_COLUMNS`) from the flights' grids.

    Areas observed and dry are summed over flights (and so over all their looks), and the dry
    fraction and severity class computed by :func:`tarspot.detect.severity_grid` on those sums —
    the same ``Σ dry / Σ observed`` a single flight uses, now over every look of every flight.
    """
    remapped = []
    for k, lay in enumerate(layers):
        r = remap_cells(lay, frame, sub=sub)
        if len(r):
            r.insert(0, "frame_index", np.int64(k))
            remapped.append(r)
    if not remapped:
        return pd.DataFrame({c: pd.Series(dtype=np.float64) for c in FIELD_GRID_COLUMNS})
    allc = pd.concat(remapped, ignore_index=True)
    # severity_grid treats each "frame" as one look; here a look is one flight's coverage, and
    # every flight's cell already passed its own coverage filter, so keep every cell it reports.
    g = detect.severity_grid(
        allc[["frame_index", "cell_i", "cell_j", "observed_m2", "dry_m2"]],
        frame.grid,
        origin=frame.origin,
        classes=classes,
        min_look_frac=0.0,
        min_observed_frac=0.0,
        suspects=suspects,
    )
    per_cell = allc.groupby(["cell_i", "cell_j"]).agg(
        n_looks=("n_looks", "sum"), observed_frac=("observed_frac", "max"),
        n_flights=("frame_index", "nunique"),
    )
    idx = pd.MultiIndex.from_arrays([g["cell_i"], g["cell_j"]])
    g["n_looks"] = per_cell["n_looks"].reindex(idx).to_numpy().astype(np.int64)
    g["observed_frac"] = per_cell["observed_frac"].reindex(idx).to_numpy()
    g["n_flights"] = per_cell["n_flights"].reindex(idx).to_numpy().astype(np.int64)
    return g[list(FIELD_GRID_COLUMNS)].reset_index(drop=True)


def cell_corners_latlon(grid_df: pd.DataFrame, frame: FieldFrame) -> tuple[np.ndarray, np.ndarray]:
    """(N,4) corner latitudes and longitudes of field-grid cells (counter-clockwise on a map)."""
    from tarspot.geo.earth import ned_to_geodetic

    corners = frame.grid.corners(grid_df["cell_i"].to_numpy(), grid_df["cell_j"].to_numpy())
    lat, lon, _ = ned_to_geodetic(corners[..., 0], corners[..., 1], np.zeros(corners.shape[:2]),
                                  frame.origin)
    return np.asarray(lat), np.asarray(lon)


def season_row(
    field: str,
    date: str,
    grid_df: pd.DataFrame,
    suspects: pd.DataFrame,
    *,
    cell_m: float,
    flights: Sequence[str],
    failed: Sequence[str] = (),
    quality: Sequence[dict[str, Any]] = (),
) -> dict[str, Any]:
    """One row of the season table (per field and date).

    ``infected_area_m2``: area of the cells with severity ≥ 1; ``dry_leaf_area_m2``: estimated
    dry-leaf area, Σ dry_frac × observed share × cell area; ``observed_area_m2``: Σ observed share
    × cell area; ``cells_sev0..3``: cells per severity class; suspects (all / confirmed);
    a flight-quality headline from the flights' quality summaries.
    """
    area = cell_m**2
    sev = grid_df["severity"].to_numpy(np.int64) if len(grid_df) else np.zeros(0, np.int64)
    obs = grid_df["observed_frac"].to_numpy(float) if len(grid_df) else np.zeros(0)
    frac = grid_df["dry_frac"].fillna(0.0).to_numpy(float) if len(grid_df) else np.zeros(0)
    row: dict[str, Any] = {
        "field": field,
        "date": date,
        "flights": len(flights),
        "failed_flights": len(failed),
        "cells": int(len(grid_df)),
        "observed_area_m2": round(float(np.sum(obs) * area), 1),
        "infected_area_m2": round(float(np.sum(sev >= 1) * area), 1),
        "infected_frac": round(float(np.mean(sev >= 1)), 4) if len(sev) else 0.0,
        "dry_leaf_area_m2": round(float(np.sum(frac * obs) * area), 2),
    }
    for k in range(4):
        row[f"cells_sev{k}"] = int(np.sum(sev == k))
    row["suspects"] = int(len(suspects))
    row["suspects_confirmed"] = int(np.sum(suspects["status"] == "confirmed")) if len(suspects) else 0
    row.update(quality_headline(quality))
    row["flight_ids"] = ";".join(flights)
    return row


def _num(d: dict[str, Any], *keys: str) -> float | None:
    """The first finite number among ``keys`` of ``d`` (dotted keys reach into nested dicts)."""
    for key in keys:
        cur: Any = d
        for part in key.split("."):
            if not isinstance(cur, dict) or part not in cur:
                cur = None
                break
            cur = cur[part]
        if isinstance(cur, (int, float)) and not isinstance(cur, bool) and math.isfinite(cur):
            return float(cur)
    return None


def quality_headline(quality: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Worst-case flight-quality figures over a date's flights (the season table's headline).

    Reads each flight's ``quality.json`` (``quality.usable_frac``, ``quality.tracking[].iae_m_s``,
    ``quality.blur.ratio_median``, ``summary.quality_headline``); a flight without them counts as
    unknown, not as good.
    """
    usable: list[float | None] = []
    iae: list[float | None] = []
    blur: list[float | None] = []
    headline: list[str] = []
    for q in quality:
        inner = q.get("quality")
        fq: dict[str, Any] = inner if isinstance(inner, dict) else q
        usable.append(_num(fq, "usable_frac"))
        axes = fq.get("tracking") or []
        vals = [v for v in (_num(a, "iae_m_s") for a in axes if isinstance(a, dict)) if v is not None]
        iae.append(max(vals) if vals else None)
        blur.append(_num(fq, "blur.ratio_median"))
        summ = q.get("summary")
        s: dict[str, Any] = summ if isinstance(summ, dict) else {}
        headline.append(_str(s.get("quality_headline") or q.get("headline")))
    u = [x for x in usable if x is not None]
    i = [x for x in iae if x is not None]
    b = [x for x in blur if x is not None]
    return {
        "usable_frac_min": round(min(u), 3) if u else None,
        "iae_m_s_max": round(max(i), 3) if i else None,
        "blur_ratio_median_min": round(min(b), 3) if b else None,
        "quality": " | ".join(h for h in headline if h) or None,
    }


def _str(x: Any) -> str:
    return str(x) if isinstance(x, str) else ""
