"""Score an analyze output folder against a simulator truth (``truth.geojson`` from render_survey).

Usage: python bench/eval_truth.py OUT_DIR TRUTH.geojson [--radius 1.5]

Infected cells are scored on the analyzer's own grid cells; a cell is predicted infected when its
severity class is >= 1, and only cells the survey observed (observed_frac >= 0.5) count. Two truth
rules, both reported:

* ``cell_recall`` / ``cell_precision`` (the point rule): a cell is truly infected when a diseased
  plant's truth point (a texel of its visible dry tissue) lies inside it. A plant's dry leaves
  reach up to a leaf length from that point, so a cell holding real dry tissue of a plant whose
  point lies in the neighbouring cell counts as a false positive.
* ``tissue_recall`` / ``tissue_precision`` (the tissue rule): a cell is truly infected when the
  renderer's truth (``<truth>_cells.geojson``: the nadir-visible dry-leaf area of diseased plants
  per 5 m cell) covers at least ``--min-dry-frac`` of it (0.001, the analyzer's default class-1
  limit, 0.025 m² in a 5 m cell), i.e. when the map's own claim "class >= 1: dry leaf on >= 0.1 %
  of the cell" is true, and truly healthy when the dry tissue covers less than a quarter of that
  (< 0.025 %, 0.006 m²: at most a few dry leaf tips). This counts a plant's dry leaves in the
  cell they really lie in (a plant's leaves reach a leaf length from its point). Cells in
  between (one lightly diseased plant: 0.006-0.025 m² of dry leaf) are borderline: a perfect
  analyzer with the default limits reports them as class 0, and a measurement a little above
  the truth flags them, so they count neither as hits, nor as misses, nor as false alarms
  (``tissue_cells_borderline`` says how many). Needs the analyzer's grid to be the truth's
  (north-aligned, same cell size, anchored at the same origin); otherwise NaN.

Suspect position error (``median_error_m``): for each truth plant seen in >= 2 frames, the
distance to the nearest suspect. With many suspects (most of them colour false positives a metre
or so apart) the nearest one is often not the plant's own, so this understates the error of a
biased survey; ``pose_error_m`` is the honest floor beside it: the median horizontal distance
between the camera position the analyzer used (``frames.csv``, from the log) and the true one
(``<truth>_frames.csv``) over the analysed frames, i.e. the GNSS/estimator error that every
detection of those frames inherits (NaN without the truth frames).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def evaluate(out_dir: str | Path, truth_path: str | Path, *, radius_m: float = 1.5,
             min_dry_frac: float = 0.001) -> dict[str, Any]:
    from tarspot.geo.earth import Origin, geodetic_to_ned

    out = Path(out_dir)
    truth = json.loads(Path(truth_path).read_text())
    o = truth["tarspot"]["origin"]
    origin = Origin(o["lat_deg"], o["lon_deg"], o["alt_m"], "wgs84")
    tp = [(f["geometry"]["coordinates"][1], f["geometry"]["coordinates"][0], f["properties"])
          for f in truth["features"]]
    t_lat = np.array([p[0] for p in tp])
    t_lon = np.array([p[1] for p in tp])
    seen = np.array([p[2].get("n_frames_seen", 1) >= 2 for p in tp], bool)
    tn, te, _ = geodetic_to_ned(t_lat, t_lon, np.full(len(tp), o["alt_m"]), origin)
    sus = json.loads((out / "suspects.geojson").read_text())["features"]
    s_lat = np.array([f["geometry"]["coordinates"][1] for f in sus])
    s_lon = np.array([f["geometry"]["coordinates"][0] for f in sus])
    sn, se, _ = geodetic_to_ned(s_lat, s_lon, np.full(len(sus), o["alt_m"]), origin)

    def nearest(an, ae, bn, be):
        if len(bn) == 0:
            return np.full(len(an), math.inf)
        return np.hypot(an[:, None] - bn[None, :], ae[:, None] - be[None, :]).min(axis=1)

    d_t = nearest(tn[seen], te[seen], sn, se)
    d_s = nearest(sn, se, tn, te)
    conf = np.array([f["properties"].get("status") == "confirmed" for f in sus], bool)
    d_tc = nearest(tn[seen], te[seen], sn[conf], se[conf])
    grid = json.loads((out / "grid.geojson").read_text())["features"]
    tissue = _truth_cells(Path(truth_path), truth["tarspot"])
    infected_true, infected_pred, dry_true = [], [], []
    for f in grid:
        p = f["properties"]
        if (p.get("observed_frac") or 0) < 0.5:
            continue
        ring = np.array(f["geometry"]["coordinates"][0][:-1])
        rn, re_, _ = geodetic_to_ned(ring[:, 1], ring[:, 0], np.full(len(ring), o["alt_m"]), origin)
        inside = _points_in_polygon(tn, te, rn, re_)
        infected_true.append(bool(inside.any()))
        infected_pred.append(int(p["severity"]) >= 1)
        dry_true.append(_cell_dry_m2(tissue, rn, re_))
    it, ip = np.array(infected_true, bool), np.array(infected_pred, bool)
    tp_ = int(np.sum(it & ip))
    dt = np.array(dry_true, float)
    lim = min_dry_frac * tissue[0] ** 2 if tissue else math.inf
    tt = dt >= lim  # truly infected
    tneg = dt < 0.25 * lim  # truly healthy; in between: borderline, not scored
    ttp = int(np.sum(tt & ip))
    tfp = int(np.sum(tneg & ip))
    tissue_ok = bool(len(dt)) and bool(np.isfinite(dt).all())
    pose_err = _pose_error_m(out, Path(truth_path), truth["tarspot"])
    return {
        "plants_seen": int(seen.sum()),
        "suspects": len(sus),
        "plant_recall": float(np.mean(d_t <= radius_m)) if len(d_t) else float("nan"),
        "suspect_precision": float(np.mean(d_s <= radius_m)) if len(d_s) else float("nan"),
        "confirmed": int(conf.sum()),
        "confirmed_recall": float(np.mean(d_tc <= radius_m)) if len(d_tc) else float("nan"),
        "confirmed_precision": float(np.mean(d_s[conf] <= radius_m)) if conf.any() else float("nan"),
        "median_error_m": float(np.median(d_t[np.isfinite(d_t)])) if np.isfinite(d_t).any() else float("nan"),
        "pose_error_m": pose_err,
        "cells_scored": int(len(it)),
        "cells_true": int(it.sum()),
        "cells_pred": int(ip.sum()),
        "cell_recall": tp_ / it.sum() if it.sum() else float("nan"),
        "cell_precision": tp_ / ip.sum() if ip.sum() else float("nan"),
        # the tissue rule (see the module docstring)
        "tissue_cells_true": int(tt.sum()) if tissue_ok else -1,
        "tissue_cells_borderline": int(np.sum(~tt & ~tneg)) if tissue_ok else -1,
        "tissue_recall": ttp / tt.sum() if tissue_ok and tt.sum() else float("nan"),
        "tissue_precision": ttp / (ttp + tfp) if tissue_ok and ttp + tfp else float("nan"),
        # predicted cells with some, but less than min_dry_frac, true dry tissue / with none at all
        "pred_cells_trace_dry": int(np.sum(ip & (dt > 0) & ~tt)) if tissue_ok else -1,
        "pred_cells_no_dry": int(np.sum(ip & (dt <= 0))) if tissue_ok else -1,
    }


def _pose_error_m(out: Path, truth_path: Path, header: dict[str, Any]) -> float:
    """Median horizontal distance between the analyzer's and the true camera position (kept frames)."""
    import pandas as pd

    name = header.get("frames")
    tpath = truth_path.with_name(name) if name else None
    fpath = out / "frames.csv"
    if tpath is None or not tpath.exists() or not fpath.exists():
        return float("nan")
    fr = pd.read_csv(fpath)
    fr = fr[fr["status"] == "kept"] if "status" in fr else fr
    tr = pd.read_csv(tpath)
    m = pd.merge_asof(fr.sort_values("t_video_s"), tr.sort_values("t_video_s"), on="t_video_s",
                      suffixes=("", "_true"), direction="nearest", tolerance=0.02)
    d = np.hypot(m["north_m"] - m["north_m_true"], m["east_m"] - m["east_m_true"]).dropna()
    return float(np.median(d)) if len(d) else float("nan")


def _truth_cells(truth_path: Path, header: dict[str, Any]) -> tuple[float, dict[tuple[int, int], float]] | None:
    """(cell size, true dry-leaf area per truth cell keyed by south-west corner in cells); None if absent."""
    name = header.get("cells")
    path = truth_path.with_name(name) if name else None
    if path is None or not path.exists():
        return None
    feats = json.loads(path.read_text())["features"]
    out: dict[tuple[int, int], float] = {}
    cm = 5.0
    for f in feats:
        p = f["properties"]
        cm = float(p["cell_m"])
        out[(round(p["north0_m"] / cm), round(p["east0_m"] / cm))] = float(p["dry_area_m2"])
    return cm, out


def _cell_dry_m2(tissue: tuple[float, dict[tuple[int, int], float]] | None, rn: np.ndarray,
                 re_: np.ndarray) -> float:
    """True dry area in the analyzer cell with corners (rn, re_) (truth-origin NED); NaN when the
    analyzer's cell is not one of the truth's cells (another size, rotation or anchor)."""
    if tissue is None:
        return float("nan")
    cm, dry = tissue
    n0, e0 = float(np.min(rn)), float(np.min(re_))
    i, j = round(n0 / cm), round(e0 / cm)
    tol = 0.05 * cm
    if (abs(n0 - i * cm) > tol or abs(e0 - j * cm) > tol or abs(np.ptp(rn) - cm) > tol
            or abs(np.ptp(re_) - cm) > tol):
        return float("nan")
    return dry.get((i, j), 0.0)


def _points_in_polygon(pn, pe, rn, re_):
    inside = np.zeros(len(pn), bool)
    j = len(rn) - 1
    for i in range(len(rn)):
        cond = ((re_[i] > pe) != (re_[j] > pe)) & (
            pn < (rn[j] - rn[i]) * (pe - re_[i]) / (re_[j] - re_[i] + 1e-300) + rn[i]
        )
        inside ^= cond
        j = i
    return inside


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("out_dir")
    ap.add_argument("truth")
    ap.add_argument("--radius", type=float, default=1.5)
    ap.add_argument("--min-dry-frac", type=float, default=0.001,
                    help="true dry-leaf area fraction that makes a cell infected under the tissue rule")
    a = ap.parse_args()
    print(json.dumps(evaluate(a.out_dir, a.truth, radius_m=a.radius, min_dry_frac=a.min_dry_frac), indent=2))
