"""The batch's index ``report.html``: one offline page linking every flight's report.

Self-contained (inline CSS and SVG, no scripts, no network): the season table, a small severity map
per field and date (field grid cells and suspects, in local metres with a scale bar and north
arrow), and the flight list with status, errors and relative links to ``flights/<id>/report.html``.
Every string that comes from input files or the manifest is HTML-escaped.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tarspot.batch.reduce import FieldOutcome, flight_date
from tarspot.batch.tasks import FlightOutcome

SEVERITY_FILL = ("#e8f5e9", "#fff59d", "#ffb74d", "#e53935")

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em;margin:.5em 0}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
.failed{color:#b71c1c;font-weight:600}.skipped{color:#555}.done{color:#1b5e20}
.maps{display:flex;flex-wrap:wrap;gap:1em}.map{border:1px solid #ddd;padding:.5em}
.muted{color:#666;font-size:.85em}
"""


def _e(x: Any) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:,.0f}"
    return str(v)


def _table(rows: Sequence[dict[str, Any]], cols: Sequence[str], *, left: Sequence[str] = (),
           cell_html: dict[str, Any] | None = None) -> str:
    if not rows:
        return "<p class=muted>(none)</p>"
    cell_html = cell_html or {}
    head = "".join(f"<th class={'l' if c in left else 'r'}>{_e(c)}</th>" for c in cols)
    body = []
    for r in rows:
        tds = []
        for c in cols:
            cls = "l" if c in left else "r"
            inner = cell_html[c](r) if c in cell_html else _e(_fmt(r.get(c)))
            tds.append(f"<td class={cls}>{inner}</td>")
        body.append("<tr>" + "".join(tds) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _map_svg(grid_fc: dict[str, Any] | None, sus_fc: dict[str, Any] | None, *,
             width: int = 320) -> str:
    """An SVG of grid cells (filled by severity) and suspects, equirectangular in metres."""
    polys = [f for f in (grid_fc or {}).get("features", [])
             if (f.get("geometry") or {}).get("type") == "Polygon"]
    pts = [f for f in (sus_fc or {}).get("features", [])
           if (f.get("geometry") or {}).get("type") == "Point"]
    coords = [c for f in polys for c in f["geometry"]["coordinates"][0]]
    coords += [f["geometry"]["coordinates"] for f in pts]
    if not coords:
        return "<p class=muted>(nothing mapped)</p>"
    lon0 = min(c[0] for c in coords)
    lat0 = min(c[1] for c in coords)
    lat_mid = sum(c[1] for c in coords) / len(coords)
    m_lat = 111_132.0
    m_lon = 111_320.0 * math.cos(math.radians(lat_mid))

    def xy(c: Sequence[float]) -> tuple[float, float]:
        return (c[0] - lon0) * m_lon, (c[1] - lat0) * m_lat

    xs, ys = zip(*(xy(c) for c in coords))
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1.0)
    pad = 12
    scale = (width - 2 * pad) / span
    height = int((max(ys) - min(ys)) * scale + 2 * pad + 24)

    def px(c: Sequence[float]) -> tuple[float, float]:
        x, y = xy(c)
        return pad + x * scale, height - 24 - pad - y * scale

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" role="img">']
    for f in polys:
        sev = f.get("properties", {}).get("severity") or 0
        try:
            sev = max(0, min(3, int(sev)))
        except (TypeError, ValueError):
            sev = 0
        d = " ".join(f"{x:.1f},{y:.1f}" for x, y in (px(c) for c in f["geometry"]["coordinates"][0]))
        frac = f.get("properties", {}).get("dry_frac")
        tip = f"severity {sev}, dry {frac:.2%}" if isinstance(frac, (int, float)) else f"severity {sev}"
        parts.append(f'<polygon points="{d}" fill="{SEVERITY_FILL[sev]}" stroke="#999" '
                     f'stroke-width="0.5"><title>{_e(tip)}</title></polygon>')
    for f in pts:
        x, y = px(f["geometry"]["coordinates"])
        p = f.get("properties", {})
        col = "#6a1b9a" if p.get("status") == "confirmed" else "#ab47bc"
        tip = f"suspect {p.get('suspect_id', '')} score {p.get('score_max', '')}"
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2.5" fill="{col}">'
                     f'<title>{_e(tip)}</title></circle>')
    # scale bar: a round length near a quarter of the width
    target = span / 4
    mag = 10 ** math.floor(math.log10(target))
    bar_m = max(b * mag for b in (1, 2, 5) if b * mag <= target) if target > 0 else 1
    bl = bar_m * scale
    y0 = height - 10
    parts.append(f'<line x1="{pad}" y1="{y0}" x2="{pad + bl:.1f}" y2="{y0}" stroke="#000" '
                 f'stroke-width="2"/><text x="{pad + bl + 4:.1f}" y="{y0 + 4}" font-size="10">'
                 f'{bar_m:g} m</text>')
    ax = width - 16
    parts.append(f'<path d="M{ax},{height - 22} l-5,12 l5,-3 l5,3 z" fill="#000"/>'
                 f'<text x="{ax - 3}" y="{height - 24}" font-size="10">N</text>')
    parts.append("</svg>")
    return "".join(parts)


def _load(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def render_index(
    flights: Sequence[FlightOutcome],
    fields: Sequence[FieldOutcome],
    *,
    meta: dict[str, Any],
    out_dir: Path,
) -> str:
    """The HTML text of the batch index (links relative to ``out_dir``)."""
    n_fail = sum(not o.ok for o in flights)
    title = f"tarspot batch — {len(flights)} flights, {len(fields)} fields"
    out: list[str] = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f"<p class=muted>manifest {_e(meta.get('manifest'))} · cluster {_e(meta.get('cluster'))}"
        f" · {_e(meta.get('finished_utc'))} · wall {_e(_fmt(meta.get('elapsed_s')))} s"
        f" · {n_fail} failed</p>",
        "<h2>Season</h2>",
    ]
    season = [r for f in fields for r in f.season]
    cols = ["field", "date", "flights", "failed_flights", "cells", "infected_area_m2",
            "infected_frac", "dry_leaf_area_m2", "cells_sev0", "cells_sev1", "cells_sev2",
            "cells_sev3", "suspects", "suspects_confirmed", "usable_frac_min", "iae_m_s_max",
            "quality"]
    out.append(_table(season, cols, left=("field", "date", "quality")))
    failed_fields = [f for f in fields if f.status == "failed"]
    for f in failed_fields:
        out.append(f"<p class=failed>field {_e(f.field)}: reduce failed: {_e(f.error)}</p>")
    out.append("<h2>Field maps</h2><div class=maps>")
    for f in fields:
        fdir = Path(f.out_dir)
        for r in f.season:
            d = fdir / str(r["date"])
            if not (d / "grid.geojson").is_file():
                continue
            rel = d.relative_to(out_dir).as_posix() if d.is_relative_to(out_dir) else str(d)
            out.append(
                f"<div class=map><b>{_e(f.field)}</b> {_e(r['date'])}<br>"
                f"{_map_svg(_load(d / 'grid.geojson'), _load(d / 'suspects.geojson'))}"
                f"<br><span class=muted><a href=\"{_e(rel)}/grid.geojson\">grid.geojson</a> · "
                f"<a href=\"{_e(rel)}/suspects.geojson\">suspects.geojson</a> · "
                f"<a href=\"{_e(rel)}/suspects.csv\">suspects.csv</a></span></div>"
            )
    out.append("</div><p class=muted>Cells: severity 0 (light) to 3 (red); dots: suspects "
               "(dark = confirmed).</p>")
    out.append("<h2>Flights</h2>")
    rows = []
    for o in flights:
        s = o.summary or {}
        rows.append({"flight": o.flight_id, "field": o.field, "date": flight_date(o),
                     "status": o.status, "suspects": s.get("n_suspects", s.get("suspects")),
                     "elapsed_s": round(o.elapsed_s, 1), "error": o.error or "",
                     "_ok": o.ok, "_id": o.flight_id})

    def link(r: dict[str, Any]) -> str:
        if not r["_ok"]:
            return _e(r["flight"])
        return f'<a href="flights/{_e(r["_id"])}/report.html">{_e(r["flight"])}</a>'

    def status(r: dict[str, Any]) -> str:
        return f'<span class="{_e(r["status"])}">{_e(r["status"])}</span>'

    out.append(_table(rows, ["flight", "field", "date", "status", "suspects", "elapsed_s", "error"],
                      left=("flight", "field", "date", "status", "error"),
                      cell_html={"flight": link, "status": status}))
    out.append("<p class=muted>Batch layers: <a href=\"suspects.geojson\">suspects.geojson</a> · "
               "<a href=\"grid.geojson\">grid.geojson</a> · <a href=\"season.csv\">season.csv</a> · "
               "<a href=\"flights.csv\">flights.csv</a> · <a href=\"batch.json\">batch.json</a></p>")
    out.append("</body></html>\n")
    return "\n".join(out)
