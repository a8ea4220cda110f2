"""Score an analyze output folder against a simulator truth (``truth.geojson`` from render_survey).

Usage: python bench/eval_truth.py OUT_DIR TRUTH.geojson [--radius 1.5]

Infected-cell recall/precision use the analyzer's own grid cells: a cell is truly infected when
a diseased plant of the truth lies inside it; it is predicted infected when its severity class is
>= 1. Only cells the survey observed (observed_frac >= 0.5) count. Suspect position error: for each
truth plant seen in >= 2 frames, the distance to the nearest suspect.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def evaluate(out_dir: str | Path, truth_path: str | Path, *, radius_m: float = 1.5) -> dict[str, Any]:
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
    infected_true, infected_pred = [], []
    for f in grid:
        p = f["properties"]
        if (p.get("observed_frac") or 0) < 0.5:
            continue
        ring = np.array(f["geometry"]["coordinates"][0][:-1])
        rn, re_, _ = geodetic_to_ned(ring[:, 1], ring[:, 0], np.full(len(ring), o["alt_m"]), origin)
        inside = _points_in_polygon(tn, te, rn, re_)
        infected_true.append(bool(inside.any()))
        infected_pred.append(int(p["severity"]) >= 1)
    it, ip = np.array(infected_true, bool), np.array(infected_pred, bool)
    tp_ = int(np.sum(it & ip))
    return {
        "plants_seen": int(seen.sum()),
        "suspects": len(sus),
        "plant_recall": float(np.mean(d_t <= radius_m)) if len(d_t) else float("nan"),
        "suspect_precision": float(np.mean(d_s <= radius_m)) if len(d_s) else float("nan"),
        "confirmed": int(conf.sum()),
        "confirmed_recall": float(np.mean(d_tc <= radius_m)) if len(d_tc) else float("nan"),
        "confirmed_precision": float(np.mean(d_s[conf] <= radius_m)) if conf.any() else float("nan"),
        "median_error_m": float(np.median(d_t[np.isfinite(d_t)])) if np.isfinite(d_t).any() else float("nan"),
        "cells_scored": int(len(it)),
        "cells_true": int(it.sum()),
        "cells_pred": int(ip.sum()),
        "cell_recall": tp_ / it.sum() if it.sum() else float("nan"),
        "cell_precision": tp_ / ip.sum() if ip.sum() else float("nan"),
    }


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
    a = ap.parse_args()
    print(json.dumps(evaluate(a.out_dir, a.truth, radius_m=a.radius), indent=2))
