"""Render ``report.html``: one file, no scripts from anywhere, no tiles, no fonts, no network.

Everything is inline: CSS, SVG map and charts (:mod:`tarspot.report.plots`), thumbnails as base64
JPEG data URIs. Every string that came from an input file (names, warnings, log metadata) goes
through :func:`html.escape`.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot import quality as Q
from tarspot.atomic import write_text
from tarspot.report.plots import MapLayers, Series, line_chart, survey_map

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0 auto;max-width:980px;
padding:16px 20px;color:#1d1d1d;background:#fff}
h1{font-size:1.45em;margin:.2em 0}h2{font-size:1.15em;margin:1.4em 0 .4em;border-bottom:1px solid #ddd}
.muted{color:#777;fill:#777}.kpis{display:flex;flex-wrap:wrap;gap:10px;margin:10px 0}
.kpi{border:1px solid #ddd;border-radius:6px;padding:6px 12px;min-width:110px}
.kpi b{display:block;font-size:1.35em}.warn{background:#fff4e5;border-left:4px solid #f08c00;padding:6px 10px;margin:6px 0}
table{border-collapse:collapse;margin:6px 0;font-size:.92em}td,th{border:1px solid #ddd;padding:3px 8px;text-align:right}
th{background:#f4f4f4}td:first-child,th:first-child{text-align:left}
svg text{font-family:inherit}.ct{font-size:13px;font-weight:600}.tick{font-size:10px;fill:#444}
.lab{font-size:11px;fill:#222}.sl{font-size:10px;fill:#600;font-weight:600}
.frame{fill:none;stroke:#bbb}.grid{stroke:#eee}.hl{stroke:#d00;stroke-dasharray:4 3}
.thumbs{display:flex;flex-wrap:wrap;gap:10px}.thumb{border:1px solid #ddd;border-radius:6px;padding:6px;width:150px;font-size:.82em}
.thumb img{width:138px;height:138px;image-rendering:auto;display:block;margin-bottom:4px}
code{background:#f4f4f4;padding:0 3px}
"""


#: Suspects drawn on the SVG map (highest priority first); the exports hold all of them.
_MAP_SUSPECTS = 200


def _num(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return escape(str(v))
    if not math.isfinite(f):
        return "–"
    return f"{f:.{digits}g}" if abs(f) < 1e5 else f"{f:,.0f}"


def _table(rows: Sequence[Sequence[Any]], *, header: bool = True) -> str:
    out = ["<table>"]
    for k, r in enumerate(rows):
        tag = "th" if header and k == 0 else "td"
        out.append("<tr>" + "".join(f"<{tag}>{escape(str(c)) if isinstance(c, str) else _num(c)}</{tag}>" for c in r) + "</tr>")
    out.append("</table>")
    return "".join(out)


def _kv_table(d: Mapping[str, Any]) -> str:
    return _table([["quantity", "value"], *[[k, v] for k, v in d.items()]])


def render_report(
    *,
    summary: Mapping[str, Any],
    quality: Q.FlightQuality,
    suspects: pd.DataFrame,
    detections: pd.DataFrame,
    grid_df: pd.DataFrame,
    grid: Any,
    origin: Any,
    frames: pd.DataFrame,
    footprints: Sequence[np.ndarray],
    flight: Any,
    reference: Q.Reference | None = None,
    thumbnails: Mapping[tuple[int, int], bytes] | None = None,
    n_thumbnails: int = 12,
    map_set: str = "lab",
) -> str:
    """The report as one HTML string (see module docstring)."""

    parts: list[str] = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>tarspot report – {escape(Path(str(summary.get('video', ''))).name)}</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>tarspot survey report: {escape(Path(str(summary.get('video', ''))).name)}</h1>",
        f"<p class='muted'>log <code>{escape(Path(str(summary.get('log', ''))).name)}</code>"
        f" · flight start {escape(str(summary.get('flight_utc_start') or 'unknown'))}"
        f" · map from the <b>{escape(map_set)}</b> threshold set · camera {escape(str(summary.get('camera', '')))}</p>",
    ]
    kpis = [
        ("suspects", summary.get("suspects", 0), f"{summary.get('suspects_confirmed', 0)} confirmed"),
        ("infected cells", summary.get("infected_cells", 0), f"of {summary.get('grid_cells', 0)} × {summary.get('cell_m', 5):g} m"),
        ("frames usable", f"{quality.usable_frac * 100:.0f}%", f"{quality.frames_usable}/{quality.frames_sampled} sampled"),
        ("coverage", f"{quality.coverage_m2 / 10000:.2f} ha", f"{quality.coverage_m2:,.0f} m²"),
    ]
    parts.append("<div class='kpis'>" + "".join(
        f"<div class='kpi'><span class='muted'>{escape(k)}</span><b>{_num(v) if not isinstance(v, str) else escape(v)}</b>"
        f"<span class='muted'>{escape(sub)}</span></div>" for k, v, sub in kpis) + "</div>")
    parts.append(f"<p>{escape(quality.headline())}</p>")
    for w in summary.get("warnings", []) or []:
        parts.append(f"<div class='warn'>{escape(str(w))}</div>")

    # ------------------------------------------------------------ map
    parts.append("<h2>Map</h2>")
    map_cap = ("Local metres about the autopilot origin, north up. Cells: dry-leaf area "
               "share class 0–3; dashed circles: 1-σ position uncertainty of each suspect; grey: frame footprints.")
    c1 = summary.get("severity_class1_limit")
    if isinstance(c1, (int, float)) and np.isfinite(c1):
        map_cap += f" Class 1 starts at {float(c1) * 100:.2g} % dry area of the observed cell."
    if len(suspects) > _MAP_SUSPECTS:
        map_cap += (f" The map draws the {_MAP_SUSPECTS} highest-priority of {len(suspects)} suspects; "
                    "all are in suspects.geojson and suspects.csv.")
    parts.append(f"<p class='muted'>{escape(map_cap)}</p>")
    pos = flight.position
    track = np.column_stack([pos["north_m"].to_numpy(float), pos["east_m"].to_numpy(float)]) if len(pos) else np.zeros((0, 2))
    if len(track) > 4000:
        track = track[:: len(track) // 4000 + 1]
    cells, sev, ctitles = [], [], []
    if len(grid_df):
        corners = grid.corners(grid_df["cell_i"].to_numpy(), grid_df["cell_j"].to_numpy())
        for c, rec in zip(corners, grid_df.to_dict("records")):
            cells.append(c)
            sev.append(int(rec["severity"]))
            ctitles.append(f"cell {rec['cell_i']},{rec['cell_j']}: dry {rec['dry_frac'] * 100:.2f}% of "
                           f"{rec['observed_m2']:.0f} m² seen, {rec['n_looks']} looks, class {rec['severity']}")
    top = suspects.head(_MAP_SUSPECTS)
    layers = MapLayers(
        track=track,
        footprints=list(footprints)[:1500],
        cells=cells,
        cell_severity=sev,
        cell_titles=ctitles,
        suspects=top[["north_m", "east_m"]].to_numpy(float) if len(top) else np.zeros((0, 2)),
        suspect_sigma_m=top["sigma_m"].to_numpy(float) if len(top) else np.zeros(0),
        suspect_status=list(top["status"]) if len(top) else [],
        suspect_titles=[f"suspect {r['suspect_id']}: {r['lat_deg']:.6f}, {r['lon_deg']:.6f} ±{r['sigma_m']:.1f} m, "
                        f"score {r['score_max']:.2f}, {r['n_frames']} frames ({r['status']})" for r in top.to_dict("records")],
        suspect_labels=[str(r["suspect_id"]) if k < n_thumbnails else "" for k, r in enumerate(top.to_dict("records"))],
    )
    parts.append(survey_map(layers))

    # ------------------------------------------------------------ quality tables
    parts.append("<h2>Flight quality</h2>")
    tables = Q.quality_tables(quality)
    if quality.tracking:
        parts.append(f"<p>Tracking error from {escape(quality.tracking_source)} (the paper's Table 2 layout).</p>")
    else:
        parts.append(f"<p class='warn'>{escape(quality.tracking_note)}</p>")
    parts.append(_table(tables["table2"]))
    parts.append("<p>Absolute control values J = Σ|u| (Table 3 layout)"
                 + (f", unit: {escape(quality.controls[0].unit)}" if quality.controls and quality.controls[0].unit else "")
                 + (f" — {escape(quality.controls_note)}" if quality.controls_note else "") + ".</p>")
    parts.append(_table(tables["table3"]))
    details: dict[str, Any] = {
        "duration [s]": quality.duration_s,
        "distance flown [m]": quality.distance_m,
        "frames sampled / usable / failed to decode": f"{quality.frames_sampled} / {quality.frames_usable} / {quality.frames_failed}",
        "frames analyzed (sharpest per ground cell)": summary.get("frames_kept", "–"),
        "ground coverage [m²]": quality.coverage_m2,
    }
    if quality.blur is not None:
        b = quality.blur
        details.update({
            "sharpness ratio median / p10": f"{_num(b.ratio_median)} / {_num(b.ratio_p10)}",
            "variance of Laplacian median": b.varlap_median,
            "blurred share (ratio < max-blur)": b.frac_blurred,
            "blur vs body rate (Pearson / Spearman)": f"{_num(b.corr_rate_pearson)} / {_num(b.corr_rate_spearman)}",
            "blur vs ground speed (Pearson)": b.corr_speed_pearson,
        })
    if quality.gps is not None:
        g = quality.gps
        details.update({
            "GPS fixes / rate [Hz]": f"{g.n_fixes} / {_num(g.rate_hz)}",
            "GPS 3D-fix share / RTK share": f"{_num(g.fix3d_frac)} / {_num(g.rtk_frac)}",
            "HDOP median / max": f"{_num(g.hdop_median)} / {_num(g.hdop_max)}",
            "satellites median / min": f"{_num(g.satellites_median)} / {_num(g.satellites_min)}",
            "longest GPS gap [s]": g.longest_gap_s,
        })
    sync = quality.sync
    details.update({
        "sync method": str(sync.get("method", "")),
        "sync offset [s] / drift [ppm]": f"{_num(sync.get('offset_s'))} / {_num(sync.get('drift_ppm'))}",
        "sync residual [s]": sync.get("residual_s"),
    })
    parts.append(_kv_table(details))

    # ------------------------------------------------------------ plots
    parts.append("<h2>Signals</h2>")
    err = Q.tracking_error(flight, reference=reference)
    if err is not None:
        t = err["t_s"].to_numpy(float)
        ser = [Series(t, err[f"e_{a}_m"].to_numpy(float), f"e_{Q.PAPER_AXES[a]} ({a})") for a in Q.AXES]
        parts.append(line_chart(ser, title="Error signals (as the paper's Figure 6)", xlabel="log time [s]", ylabel="error [m]"))
    if len(flight.controls):
        c = flight.controls
        t = c["t_s"].to_numpy(float)
        ser = [Series(t, pd.to_numeric(c[ch], errors="coerce").to_numpy(float), f"{ch} ({sym})") for ch, sym in Q.CHANNELS.items()]
        parts.append(line_chart(ser, title="Control signals (Figure 7)", xlabel="log time [s]",
                                ylabel=f"u [{flight.controls_unit or 'log unit'}]"))
    if len(frames):
        t = frames["t_video_s"].to_numpy(float)
        ser = [Series(t, frames["blur_ratio"].to_numpy(float), "sharpness ratio", points=True)]
        if "rate_rad_s" in frames:
            ser.append(Series(t, frames["rate_rad_s"].to_numpy(float), "body rate [rad/s]", dashed=True))
        parts.append(line_chart(ser, title="Blur over time: variance of Laplacian / rolling baseline",
                                xlabel="video time [s]", ylabel=("ratio · rad/s" if "rate_rad_s" in frames else "ratio"), hlines=[(float(summary.get("max_blur", 0.5)), "max-blur")]))
        col = f"score_{map_set}"
        if col in frames:
            n = frames["north_m"].to_numpy(float)
            e = frames["east_m"].to_numpy(float)
            dist = np.concatenate([[0.0], np.nancumsum(np.hypot(np.diff(n), np.diff(e)))])
            ser = [Series(dist, frames[col].to_numpy(float) * 100, f"{map_set} dry share of plant pixels [%]", points=True)]
            parts.append(line_chart(ser, title="Score along the track", xlabel="distance along track [m]", ylabel="dry [%]"))

    # ------------------------------------------------------------ suspects
    parts.append("<h2>Top suspects</h2>")
    if len(suspects) == 0:
        parts.append("<p>No dry-leaf blobs were found.</p>")
    else:
        thumbs = thumbnails or {}
        best_by_frame = detections.groupby("frame_index") if len(detections) else None
        cards = []
        for r in suspects.head(n_thumbnails).to_dict("records"):
            img = ""
            jpg = b""
            if best_by_frame is not None and r["best_frame"] in best_by_frame.groups:
                for b in best_by_frame.get_group(r["best_frame"])["blob"]:
                    jpg = thumbs.get((int(r["best_frame"]), int(b)), b"")
                    if jpg:
                        break
            if not jpg:  # any member frame's crop near the suspect
                jpg = next((v for (f, _), v in thumbs.items() if f == r["best_frame"]), b"")
            if jpg:
                img = f"<img alt='suspect {r['suspect_id']}' src='data:image/jpeg;base64,{base64.b64encode(jpg).decode()}'>"
            cards.append(
                f"<div class='thumb'>{img}<b>#{r['suspect_id']}</b> {escape(str(r['status']))}<br>"
                f"{r['lat_deg']:.6f}, {r['lon_deg']:.6f}<br>±{r['sigma_m']:.1f} m · score {r['score_max']:.2f}<br>"
                f"{r['n_frames']} frames · best frame {r['best_frame']} ({r['best_t_video_s']:.1f} s)</div>"
            )
        parts.append("<div class='thumbs'>" + "".join(cards) + "</div>")
        cols = ["suspect_id", "status", "lat_deg", "lon_deg", "sigma_m", "score_max", "score_mean", "n_frames", "area_m2_max"]
        rows = [cols] + [[r[c] if not isinstance(r[c], float) or c not in ("lat_deg", "lon_deg") else f"{r[c]:.7f}" for c in cols]
                         for r in suspects.head(50).to_dict("records")]
        parts.append(_table(rows))
    parts.append("<p class='muted'>Generated offline by tarspot. Layers for QGIS/Google Earth are beside this file: "
                 "suspects.geojson, grid.geojson, footprints.geojson, track.geojson, suspects.csv, suspects.kml.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(path: str | Path, *, overwrite: bool = False, **kwargs: Any) -> Path:
    """Render (:func:`render_report`) and write atomically."""
    from tarspot.export import publish

    return publish(write_text(path, render_report(**kwargs), overwrite=overwrite))
