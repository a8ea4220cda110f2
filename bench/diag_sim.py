"""Why is a cell false or missed? Analyze one simulated survey and label every detected pixel with the truth.

Usage::

    python bench/diag_sim.py CASE_DIR [CASE_DIR ...] [--opt NAME=VALUE ...] [--canopy-height truth|M]

``CASE_DIR`` is a survey made by ``bench/sweep_sim.py --workdir`` (``flight.bin``, ``flight.mp4``,
``truth*.geojson``, ``truth_frames.csv``, ``case.json``; the simulator's true state is re-simulated
from the case name when ``sim_truth.csv.gz`` is absent). The survey is analysed in-process while
every analysed frame's masks are recorded; then, per frame, the renderer's own labels
(:meth:`SurveyRenderer.render_labels`: leaf class and diseased plant under each pixel; the field's
``soil_class`` along the true ray to the ground where soil shows) say what each dry pixel really
is, and the true pose (``truth_frames.csv``) says where it really is. Printed per survey:

* pixel accounting: of the visible dry-leaf pixels, how many the colour box accepts, how many
  survive the plant-neighbourhood rule, the opening and ``--grid-min-area``, and what the
  accepted non-dry pixels are (green leaf, soil, residue, weed);
* georeferencing: median error of blobs of true dry tissue (estimated centroid against the true
  position of their pixels), overall and by distance from the nadir point;
* per scored cell (``observed_frac`` >= 0.5): predicted class, truth (plant points, true dry area),
  the cell's estimated dry share split by what the pixels really are (``dry_est`` = real dry tissue
  placed here by the analyzer's geometry, ``green_est``, ``soil_est``, ``residue_est``,
  ``weed_est``), ``dry_true`` (detected real dry tissue that truly lies in the cell) and
  ``visible_dry_true`` (all dry tissue the frames saw in it), and a verdict for false and missed
  cells.

This is a development tool: it relies on the simulator's truth and is not part of the product.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def _sim_truth(d: Path) -> pd.DataFrame:
    p = d / "sim_truth.csv.gz"
    if p.exists():
        return pd.read_csv(p)
    from tarspot.sim.run import simulate
    from tarspot.sim.scenario import Scenario

    meta = json.loads((d / "case.json").read_text())
    ctrl, alt_s, seed_s = d.name.split("-")[:3]
    sc = Scenario.load(meta.get("preset", "gps"))
    tr = dataclasses.replace(sc.trajectory, kind="survey", field_length_m=12.0, field_width_m=8.0,
                             field_north_m=2.0, field_east_m=-8.0, altitude_m=float(alt_s[3:]),
                             speed_m_s=2.0, hover_s=1.0)
    r = simulate(dataclasses.replace(sc, trajectory=tr, controller=dataclasses.replace(sc.controller, kind=ctrl),
                                     seed=int(seed_s[4:])))
    return r.truth


def _upsample(rend: Any, coarse: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Coarse per-node map (every ``step`` px) -> full-resolution map, as the renderer interpolates."""
    import cv2

    return cv2.warpAffine(coarse.astype(np.float32), rend.up, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def diagnose(d: Path, options: dict[str, Any]) -> dict[str, Any]:
    import cv2

    import tarspot.detect as D
    import tarspot.pipeline as PL
    from tarspot.color import postprocess
    from tarspot.geo.project import pixels_to_ground
    from tarspot.sim.field import CLASS_DRY, CLASS_DRY_SPECK, CLASS_GREEN, CLASS_SPECK, Field
    from tarspot.sim.render import SurveyRenderer, Trajectory

    frames: list[dict[str, Any]] = []
    orig_pf = PL.process_frame

    def recording(image, bits, pose, ctx, **kw):
        out = orig_pf(image, bits, pose, ctx, **kw)
        frames.append({"bits": bits.copy(), "pose": pose, "ctx": ctx, "image": image})
        return out

    orig_det, orig_cov = D.detect_frame, D.frame_cell_coverage

    def det(mask, pose, camera, **kw):
        frames_masks.setdefault(pose.frame_index, {})["m"] = np.asarray(mask, bool).copy()
        return orig_det(mask, pose, camera, **kw)

    def cov(mask, pose, camera, grid, **kw):
        frames_masks.setdefault(pose.frame_index, {})["cm"] = np.asarray(mask, bool).copy()
        return orig_cov(mask, pose, camera, grid, **kw)

    frames_masks: dict[int, dict[str, np.ndarray]] = {}
    PL.process_frame, D.detect_frame, D.frame_cell_coverage = recording, det, cov
    try:
        res = PL.analyze(d / "flight.mp4", d / "flight.bin",
                         PL.AnalyzeOptions(out_dir=str(d / "diag"), overwrite=True, thumbnails=0, report=False,
                                           resume=False, **options))
    finally:
        PL.process_frame, D.detect_frame, D.frame_cell_coverage = orig_pf, orig_det, orig_cov

    truth = json.loads((d / "truth.geojson").read_text())
    hdr = truth["tarspot"]
    fld = Field(hdr["field"])
    plane = fld.canopy_plane_m
    cam = frames[0]["ctx"].camera
    grid = frames[0]["ctx"].grid
    rend = SurveyRenderer(Trajectory(_sim_truth(d)), fld, cam, texel_m=hdr["truth_texel_m"])
    tf = pd.read_csv(d / "truth_frames.csv")
    size = (cam.width, cam.height)
    cell_rows, blobs, stages = [], [], []
    for fr in frames:
        pose, ctx, bits = fr["pose"], fr["ctx"], fr["bits"]
        mk = frames_masks.get(pose.frame_index, {})
        m, cm = mk.get("m"), mk.get("cm")
        if m is None or cm is None:
            continue
        t_sim = hdr["clock_offset_s"] + pose.t_video_s
        cls, pid = rend.render_labels(t_sim)
        t_rows = rend.row_times(t_sim)
        gn, ge, gv, _ = rend.ground_maps(t_rows, 0.0)
        tx = rend.texel
        n0 = math.floor(gn[gv].min() / tx) * tx - 4 * tx
        e0 = math.floor(ge[gv].min() / tx) * tx - 4 * tx
        ny = int(math.ceil((gn[gv].max() - n0) / tx)) + 8
        nx = int(math.ceil((ge[gv].max() - e0) / tx)) + 8
        rr = fld.render_window(n0, e0, ny, nx, tx, labels=True)
        mx = _upsample(rend, np.where(gv, (ge - e0) / tx - 0.5, -1e5), size)
        my = _upsample(rend, np.where(gv, (gn - n0) / tx - 0.5, -1e5), size)
        scls = cv2.remap(rr.soil_class, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        cn, ce, cvv, _ = rend.ground_maps(t_rows, plane)
        true_n = _upsample(rend, np.where(cvv, cn, np.nan), size)
        true_e = _upsample(rend, np.where(cvv, ce, np.nan), size)
        dry = (cls == CLASS_DRY) | (cls == CLASS_DRY_SPECK)
        kinds = {"dry": dry, "green": (cls == CLASS_GREEN) | (cls == CLASS_SPECK),
                 "soil": (cls == 0) & (scls == 0), "residue": (cls == 0) & (scls == 1),
                 "weed": (cls == 0) & (scls >= 2)}
        for name, km in kinds.items():
            c = D.frame_cell_coverage(cm & km, pose, cam, grid)
            cell_rows.append(c.assign(kind=name + "_est"))
        r_ = tf.iloc[int(np.argmin(np.abs(tf["t_video_s"].to_numpy() - pose.t_video_s)))]
        tpose = dataclasses.replace(pose, north_m=r_.north_m, east_m=r_.east_m, down_m=r_.down_m,
                                    height_m=r_.agl_m - plane, roll_rad=r_.roll_rad, pitch_rad=r_.pitch_rad,
                                    yaw_rad=r_.yaw_rad)
        cell_rows.append(D.frame_cell_coverage(cm & dry, tpose, cam, grid).assign(kind="dry_true"))
        cell_rows.append(D.frame_cell_coverage(dry, tpose, cam, grid).assign(kind="visible_dry_true"))
        # pixel accounting by stage (the colour box, then what the pipeline kept)
        k = ctx.set_names.index(ctx.map_set)
        raw = (bits & np.uint8(1 << k)) != 0
        opened = postprocess(raw, open_px=ctx.open_px, min_area_px=0)
        row = {"visible_dry": int(dry.sum())}
        for sname, msk in (("colour box", raw), ("colour box, opened (no neighbourhood rule)", opened),
                           ("+ plant neighbourhood (detections)", m), ("grid mask", cm)):
            row[sname] = {kn: int((msk & km).sum()) for kn, km in kinds.items()}
        stages.append(row)
        n_lab, lab, st, cen = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
        keep = [i for i in range(1, n_lab) if st[i, cv2.CC_STAT_AREA] >= ctx.min_area_px]
        if keep:
            dn, de, _ = pixels_to_ground(cam, cen[keep, 0], cen[keep, 1], roll_rad=pose.roll_rad,
                                         pitch_rad=pose.pitch_rad, yaw_rad=pose.yaw_rad, height_m=pose.height_m)
            for i, a, b in zip(keep, dn, de):
                sel = lab == i
                blobs.append({"f_dry": float(dry[sel].mean()), "off_m": math.hypot(a, b),
                              "err_m": math.hypot(pose.north_m + a - np.nanmean(true_n[sel]),
                                                  pose.east_m + b - np.nanmean(true_e[sel]))})
    cells = pd.concat(cell_rows, ignore_index=True)
    return {"result": res, "cells": cells, "blobs": pd.DataFrame(blobs), "stages": stages, "truth": truth}


def report(d: Path, diag: dict[str, Any]) -> None:
    from tarspot.geo.earth import Origin, geodetic_to_ned

    res, cells, blobs, stages, truth = (diag[k] for k in ("result", "cells", "blobs", "stages", "truth"))
    print(f"== {d.name}")
    vis = sum(s["visible_dry"] for s in stages)
    print(f"visible dry-leaf pixels in the analysed frames: {vis}")
    for sname in stages[0]:
        if sname == "visible_dry":
            continue
        tot = {k: sum(s[sname][k] for s in stages) for k in stages[0][sname]}
        allpx = max(sum(tot.values()), 1)
        print(f"  {sname:44s} real dry {tot['dry']:7d} ({tot['dry'] / max(vis, 1):.2f} of visible); "
              f"accepted pixels: " + ", ".join(f"{k} {v / allpx:.2f}" for k, v in tot.items()))
    b = blobs[blobs["f_dry"] > 0.5] if len(blobs) else blobs
    if len(b):
        bins = pd.cut(b["off_m"], [0, 1, 2, 3, 4, 6, 100])
        by = b.groupby(bins, observed=True)["err_m"].median().round(2).to_dict()
        print(f"georeferencing: median error of {len(b)} blobs of real dry tissue {b['err_m'].median():.2f} m; "
              f"by distance from the nadir point: " + ", ".join(f"{k}: {v}" for k, v in by.items()))
    o = truth["tarspot"]["origin"]
    origin = Origin(o["lat_deg"], o["lon_deg"], o["alt_m"], "wgs84")
    tn = np.array([f["properties"]["north_m"] for f in truth["features"]])
    te = np.array([f["properties"]["east_m"] for f in truth["features"]])
    cpath = d / truth["tarspot"]["cells"]
    tc = {(round(f["properties"]["north0_m"] / 5), round(f["properties"]["east0_m"] / 5)): f["properties"]["dry_area_m2"]
          for f in json.loads(cpath.read_text())["features"]}
    g = res.grid
    gn, ge, _ = geodetic_to_ned(g["lat_deg"].to_numpy(), g["lon_deg"].to_numpy(), np.full(len(g), o["alt_m"]), origin)
    if np.abs(np.c_[gn - g["north_m"], ge - g["east_m"]]).max() > 0.25:
        print("  (the analyzer's grid is not anchored at the truth's origin: per-cell truth skipped)")
        return
    piv = cells.groupby(["cell_i", "cell_j", "kind"])["dry_m2"].sum().unstack("kind").fillna(0.0)
    obs = cells[cells["kind"] == "dry_est"].groupby(["cell_i", "cell_j"])["observed_m2"].sum()
    rows = []
    cm = float(res.grid.attrs.get("cell_m", 5.0)) if hasattr(res.grid, "attrs") else 5.0
    for _, r in g[g["observed_frac"] >= 0.5].iterrows():
        i, j = int(r.cell_i), int(r.cell_j)
        inside = (tn >= i * cm) & (tn < (i + 1) * cm) & (te >= j * cm) & (te < (j + 1) * cm)
        row = {"cell": f"({i},{j})", "class": int(r.severity), "dry_frac": r.dry_frac, "n_points": int(inside.sum()),
               "true_dry_m2": tc.get((i, j), 0.0)}
        ob = float(obs.get((i, j), np.nan))
        for k in ("dry_est", "green_est", "soil_est", "residue_est", "weed_est", "dry_true", "visible_dry_true"):
            row[k] = float(piv.loc[(i, j), k]) / ob if (i, j) in piv.index and k in piv.columns and ob > 0 else 0.0
        if row["class"] >= 1 and row["n_points"] == 0:
            parts = {k: row[k] for k in ("dry_est", "green_est", "soil_est", "residue_est", "weed_est")}
            top = max(parts, key=lambda k: parts[k])
            row["verdict"] = ("FALSE: real dry tissue from a neighbouring cell (georeferencing)" if top == "dry_est"
                              else f"FALSE: colour confusion ({top[:-4]})")
        elif row["class"] == 0 and row["n_points"] > 0:
            if row["true_dry_m2"] < 0.025:
                row["verdict"] = "MISSED: below the class-1 limit even in truth"
            elif row["dry_true"] > 2 * row["dry_est"] and row["dry_true"] >= 0.001:
                row["verdict"] = "MISSED: its detected tissue was mapped into another cell"
            else:
                row["verdict"] = "MISSED: too little of its dry tissue detected"
        else:
            row["verdict"] = ""
        rows.append(row)
    with pd.option_context("display.width", 250, "display.max_columns", 30):
        print(pd.DataFrame(rows).round(5).to_string(index=False))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="+", type=Path)
    ap.add_argument("--opt", action="append", default=[], help="AnalyzeOptions override NAME=VALUE")
    ap.add_argument("--canopy-height", default="truth")
    a = ap.parse_args()
    sweep = _load("sweep_sim")
    for d in a.cases:
        options = dict(sweep._parse_opt(o) for o in a.opt)
        if a.canopy_height == "truth":
            hdr = json.loads((d / "truth.geojson").read_text())["tarspot"]
            options.setdefault("canopy_height_m", round(float(hdr["canopy_plane_m"]), 3))
        else:
            options.setdefault("canopy_height_m", float(a.canopy_height))
        report(d, diagnose(d, options))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
