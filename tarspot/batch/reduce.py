"""The reduce step: per field (a Dask task) and for the whole batch (on the client).

Per field, for each survey date: the flights' detections are merged into field suspects and their
grids into one field severity grid (:mod:`tarspot.batch.merge`), written under
``fields/<field>/<date>/``; the field's season table (one row per date) goes to
``fields/<field>/season.csv``. For the batch: ``season.csv`` (every field and date),
``flights.csv`` (status of every flight, failures with their error), ``suspects.geojson|csv`` and
``grid.geojson|csv`` (all fields and dates, tagged), ``batch.json`` and the index ``report.html``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import logging
import math
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot import atomic
from tarspot.batch import merge, products
from tarspot.batch.manifest import safe_id
from tarspot.batch.tasks import FlightOutcome, Status, read_record

log = logging.getLogger(__name__)

FIELD_RECORD = "field.json"
UNDATED = "undated"


@dataclass(frozen=True)
class FieldOutcome:
    """What the reduce of one field produced.

    Attributes
    ----------
    field : str
        Field name.
    status : {"done", "skipped", "failed"}
        ``skipped``: the field's outputs were already up to date with its flights.
    out_dir : str
        ``<batch out>/fields/<field>``.
    season : tuple of dict
        The season rows (one per date, see :func:`tarspot.batch.merge.season_row`).
    error, detail : str or None
        Message and traceback if the reduce itself failed.
    elapsed_s : float
        Wall time.
    """

    field: str
    status: Status
    out_dir: str
    season: tuple[dict[str, Any], ...] = ()
    error: str | None = None
    detail: str | None = None
    elapsed_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def flight_date(outcome: FlightOutcome) -> str:
    """The survey date of a flight: the manifest's, else the UTC date analyze reports."""
    if outcome.date:
        return outcome.date
    s = outcome.summary or {}
    for key in ("flight_date", "flight_utc_start", "date", "start_utc"):
        v = s.get(key)
        if not v and isinstance(s.get("flight"), dict):
            v = s["flight"].get(key)
        if isinstance(v, str) and len(v) >= 10:
            try:
                return _dt.date.fromisoformat(v[:10]).isoformat()
            except ValueError:
                continue
    return UNDATED


def _field_token(outcomes: Sequence[FlightOutcome]) -> str:
    parts = []
    for o in sorted(outcomes, key=lambda o: o.flight_id):
        rec = read_record(o.out_dir) if o.ok else None
        parts.append([o.flight_id, o.ok, flight_date(o),
                      (rec or {}).get("fingerprint"), (rec or {}).get("finished_utc")])
    return hashlib.sha256(json.dumps(parts, default=str).encode()).hexdigest()


def _outputs_present(field_dir: Path, dates: Sequence[str]) -> bool:
    need = [field_dir / "season.csv"]
    for d in dates:
        need += [field_dir / d / n for n in ("suspects.geojson", "grid.geojson", "suspects.csv",
                                             "grid.csv")]
    return all(p.is_file() for p in need)


def reduce_field(
    field: str,
    outcomes: Sequence[FlightOutcome],
    field_dir: str,
    *,
    force: bool = False,
) -> FieldOutcome:
    """Merge the analyzed flights of one field, per date; never raises (errors as values).

    Failed flights are listed in the season table (``failed_flights``) but contribute nothing.
    """
    t0 = time.monotonic()
    out = Path(field_dir)
    token = _field_token(outcomes)
    ok = [o for o in outcomes if o.ok]
    dates = sorted({flight_date(o) for o in outcomes})
    rec = _read_field_record(out)
    if (not force and rec and rec.get("token") == token
            and _outputs_present(out, [d for d in dates if any(flight_date(o) == d for o in ok)])):
        return FieldOutcome(field=field, status="skipped", out_dir=str(out),
                            season=tuple(rec.get("season", ())), elapsed_s=time.monotonic() - t0)
    try:
        layers_by_flight = {o.flight_id: products.load_layers(o.flight_id, o.out_dir) for o in ok}
        frame = merge.field_frame([layers_by_flight[o.flight_id] for o in ok])
        rows = []
        for date in dates:
            members = [o for o in outcomes if flight_date(o) == date]
            good = [o for o in members if o.ok]
            failed = [o.flight_id for o in members if not o.ok]
            layers = [layers_by_flight[o.flight_id] for o in good]
            sus = merge.merge_suspects(layers, frame)
            grid = merge.merge_grid(layers, frame, suspects=sus)
            if good:
                _write_date(out / date, sus, grid, frame, field=field, date=date)
            quality = [products.read_quality(o.out_dir) for o in good]
            quality = [q or (o.summary or {}) for q, o in zip(quality, good)]
            rows.append(merge.season_row(field, date, grid, sus, cell_m=frame.grid.cell_m,
                                         flights=[o.flight_id for o in good], failed=failed,
                                         quality=quality))
        season = pd.DataFrame(rows)
        products.write_table(season, out / "season.csv")
        rec = {
            "field": field,
            "token": token,
            "anchor_lat_deg": frame.origin.lat_deg,
            "anchor_lon_deg": frame.origin.lon_deg,
            "cell_m": frame.grid.cell_m,
            "azimuth_deg": math.degrees(frame.grid.azimuth_rad),
            "flights": [o.flight_id for o in outcomes],
            "season": [_clean(r) for r in rows],
        }
        atomic.write_text(out / FIELD_RECORD, json.dumps(rec, indent=2) + "\n")
        return FieldOutcome(field=field, status="done", out_dir=str(out),
                            season=tuple(_clean(r) for r in rows),
                            elapsed_s=time.monotonic() - t0)
    except KeyboardInterrupt:
        raise
    except Exception as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return FieldOutcome(field=field, status="failed", out_dir=str(out),
                            error=f"{type(e).__name__}: {msg}", detail=traceback.format_exc(),
                            elapsed_s=time.monotonic() - t0)


def _clean(row: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def _read_field_record(d: Path) -> dict[str, Any] | None:
    try:
        rec = json.loads((d / FIELD_RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _write_date(d: Path, sus: pd.DataFrame, grid: pd.DataFrame, frame: merge.FieldFrame, *,
                field: str, date: str) -> None:
    from tarspot import export

    sus = sus.copy()
    sus.insert(0, "field", field)
    sus.insert(1, "date", date)
    products.write_points(sus, d / "suspects", id_col="suspect_id", name=f"{field} {date} suspects")
    export.suspects_kml(sus, d / "suspects.kml", name=f"tarspot: {field} {date}",
                        fields=("suspect_id", "status", "score_max", "n_hits", "n_frames",
                                "n_flights", "flights", "sigma_m", "area_m2_max"),
                        overwrite=True)
    lat, lon = merge.cell_corners_latlon(grid, frame)
    g = grid.copy()
    g.insert(0, "field", field)
    g.insert(1, "date", date)
    products.write_polygons(g, lat, lon, d / "grid", name=f"{field} {date} grid")


# ---------------------------------------------------------------------------- batch level
@dataclass(frozen=True)
class BatchOutputs:
    """Paths of the batch-level files."""

    out_dir: Path
    flights_csv: Path
    season_csv: Path
    suspects_geojson: Path
    suspects_csv: Path
    grid_geojson: Path
    grid_csv: Path
    batch_json: Path
    report_html: Path


def field_dir_name(field: str) -> str:
    return safe_id(field)


def write_batch_outputs(
    out_dir: Path,
    flights: Sequence[FlightOutcome],
    fields: Sequence[FieldOutcome],
    *,
    meta: dict[str, Any],
) -> BatchOutputs:
    """Write the batch-level tables, layers, ``batch.json`` and the index ``report.html``."""
    from tarspot.batch import index

    out_dir = Path(out_dir)
    frows = []
    for o in flights:
        s = o.summary or {}
        frows.append({
            "flight_id": o.flight_id,
            "field": o.field,
            "date": flight_date(o),
            "status": o.status,
            "error": o.error or "",
            "suspects": _first_num(s, "n_suspects", "suspects"),
            "infected_cells": _first_num(s, "n_infected_cells", "infected_cells"),
            "elapsed_s": round(o.elapsed_s, 2),
            "worker": o.worker or "",
            "report": f"flights/{o.flight_id}/report.html" if o.ok else "",
            "source": o.source,
        })
    flights_csv = products.write_table(pd.DataFrame(frows), out_dir / "flights.csv")
    season_rows = [r for f in fields for r in f.season]
    season = pd.DataFrame(season_rows)
    season_csv = products.write_table(season, out_dir / "season.csv")
    sus_parts, grid_feats, grid_parts = [], [], []
    for f in fields:
        fdir = Path(f.out_dir)
        for r in f.season:
            d = fdir / str(r["date"])
            if (d / "suspects.csv").is_file():
                df = pd.read_csv(d / "suspects.csv")
                if len(df):
                    sus_parts.append(df)
            if (d / "grid.geojson").is_file():
                grid_feats += json.loads((d / "grid.geojson").read_text(encoding="utf-8"))[
                    "features"]
            if (d / "grid.csv").is_file():
                gdf = pd.read_csv(d / "grid.csv")
                if len(gdf):
                    grid_parts.append(gdf)
    if sus_parts:
        sus = pd.concat(sus_parts, ignore_index=True)
        sus = sus.drop(columns=["WKT"], errors="ignore").rename(
            columns={"lat": "lat_deg", "lon": "lon_deg"})
    else:
        sus = pd.DataFrame({c: pd.Series(dtype=np.float64)
                            for c in ("field", "date", *merge.FIELD_SUSPECT_COLUMNS)})
    suspects_geojson, suspects_csv = products.write_points(sus, out_dir / "suspects",
                                                           name="tarspot batch suspects")
    from tarspot import export

    grid_geojson = export.write_geojson(out_dir / "grid.geojson", grid_feats, overwrite=True,
                                        name="tarspot batch grid")
    grid = pd.concat(grid_parts, ignore_index=True) if grid_parts else pd.DataFrame(
        {c: pd.Series(dtype=np.float64) for c in ("field", "date", *merge.FIELD_GRID_COLUMNS)}
        | {"WKT": pd.Series(dtype=object)})
    grid_csv = products.write_wkt_table(grid, out_dir / "grid.csv")
    doc = {
        **meta,
        "flights": {
            "total": len(flights),
            "done": sum(o.status == "done" for o in flights),
            "skipped": sum(o.status == "skipped" for o in flights),
            "failed": sum(o.status == "failed" for o in flights),
        },
        "failures": [{"flight_id": o.flight_id, "source": o.source, "error": o.error,
                      "error_type": o.error_type} for o in flights if not o.ok],
        "fields": [{"field": f.field, "status": f.status, "error": f.error,
                    "dates": [r["date"] for r in f.season]} for f in fields],
        "season": season_rows,
        "flight_outcomes": [{k: v for k, v in o.to_json().items() if k != "detail"}
                            for o in flights],
    }
    batch_json = atomic.write_text(out_dir / "batch.json",
                                   json.dumps(_jsonable(doc), indent=2, default=str) + "\n")
    report_html = atomic.write_text(out_dir / "report.html",
                                    index.render_index(flights, fields, meta=meta,
                                                       out_dir=out_dir))
    return BatchOutputs(out_dir, flights_csv, season_csv, suspects_geojson, suspects_csv,
                        grid_geojson, grid_csv, batch_json, report_html)


def _first_num(s: dict[str, Any], *keys: str) -> Any:
    for k in keys:
        v = s.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return v
    return None


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
