"""Analyze simulated surveys over seeds, altitudes and both controllers; print a Markdown table.

Usage::

    python bench/sweep_sim.py [--seeds 1 2] [--alts 4 6] [--preset gps] [--res 480x270] [--fps 4]
                              [--workdir DIR] [--canopy-height truth|M] [--opt NAME=VALUE ...]
                              [--json FILE]

Each case: ``tarspot.sim`` survey over part of the built-in ``small`` field with the given
controller (``backstepping`` or ``pd``), ``render_survey`` (GPMF, motion blur, rolling shutter),
``pipeline.analyze`` (auto sync; default options unless ``--opt NAME=VALUE`` overrides an
``AnalyzeOptions`` field), scored by ``bench/eval_truth.py``. Answers: does the smoother
controller give sharper frames and better maps (the paper's claim)?

``--canopy-height truth`` (default) gives the analyzer the height of the plane the renderer draws
the leaves on (the truth's ``canopy_plane_m``, 1.28 m for the ``small`` field's 1.6 m plants), as
a user passes ``--canopy-height`` for the crop being flown; ``--canopy-height 0`` intersects rays
with the ground instead (the analyzer's default, which over this crop at 4-6 m AGL stretches
every offset from the nadir point by 1.3-1.5x).

With ``--workdir`` the simulated log, the rendered video and the truth of each case are kept
there (``<controller>-alt<A>-seed<S>/``, with ``case.json`` holding the render summary and
``sim_truth.csv.gz`` the simulator's true state) and reused by later runs, so comparing analyzer
options costs only the analysis (≈5 s per case); ``bench/diag_sim.py CASE_DIR`` explains a case's
false and missed cells pixel by pixel.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def _eval():
    spec = importlib.util.spec_from_file_location("eval_truth", HERE / "eval_truth.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def make_case(work: Path, *, seed: int, alt: float, controller: str, preset: str,
              res: tuple[int, int], fps: float) -> tuple[Path, dict[str, Any]]:
    """Simulate and render one case into ``work`` (reused when ``case.json`` is there)."""
    d = work / f"{controller}-alt{alt:g}-seed{seed}" if preset == "gps" and res == (480, 270) and fps == 4.0 \
        else work / f"{controller}-alt{alt:g}-seed{seed}-{preset}-{res[0]}x{res[1]}-{fps:g}fps"
    meta_path = d / "case.json"
    if meta_path.exists():
        return d, json.loads(meta_path.read_text())
    from tarspot.logs import write_flight
    from tarspot.sim.render import render_survey
    from tarspot.sim.run import simulate
    from tarspot.sim.scenario import Scenario

    d.mkdir(parents=True, exist_ok=True)
    sc = Scenario.load(preset)
    tr = dataclasses.replace(sc.trajectory, kind="survey", field_length_m=12.0, field_width_m=8.0,
                             field_north_m=2.0, field_east_m=-8.0, altitude_m=alt, speed_m_s=2.0,
                             hover_s=1.0)
    ctrl = dataclasses.replace(sc.controller, kind=controller)
    r = simulate(dataclasses.replace(sc, trajectory=tr, controller=ctrl, seed=seed))
    if getattr(r, "diverged", False):
        meta = {"diverged": True}
        meta_path.write_text(json.dumps(meta))
        return d, meta
    t = r.truth
    at_alt = t.t_s[-t.down_m > alt - 0.3]
    t0, t1 = float(at_alt.iloc[0]), float(at_alt.iloc[-1])
    write_flight(r.to_flight(autopilot="ardupilot"), d / "flight.bin")
    r.truth.to_csv(d / "sim_truth.csv.gz", index=False)  # for bench/diag_sim.py
    summ = render_survey(r, d / "flight.mp4", resolution=res, fps=fps, field="small",
                         truth_path=d / "truth.geojson", clock_offset_s=t0, duration_s=t1 - t0, seed=seed)
    meta = {"diverged": False, "blur_px_true": summ.blur_px_mean, "n_diseased_seen": summ.n_diseased_seen,
            "res": list(res), "fps": fps, "preset": preset}
    meta_path.write_text(json.dumps(meta))
    return d, meta


def run_case(work: Path, *, seed: int, alt: float, controller: str, preset: str,
             res: tuple[int, int], fps: float, options: dict[str, Any] | None = None,
             tag: str = "out", canopy_height: str | float = "truth") -> dict:
    from tarspot.pipeline import AnalyzeOptions, analyze

    d, meta = make_case(work, seed=seed, alt=alt, controller=controller, preset=preset, res=res, fps=fps)
    if meta.get("diverged"):
        return {"controller": controller, "alt_m": alt, "seed": seed, "diverged": True}
    options = dict(options or {})
    if canopy_height == "truth":
        hdr = json.loads((d / "truth.geojson").read_text())["tarspot"]
        options.setdefault("canopy_height_m", round(float(hdr["canopy_plane_m"]), 3))
    else:
        options.setdefault("canopy_height_m", float(canopy_height))
    opts = AnalyzeOptions(out_dir=str(d / tag), overwrite=True, thumbnails=0, report=False, **options)
    a = analyze(d / "flight.mp4", d / "flight.bin", opts)
    m = _eval().evaluate(d / tag, d / "truth.geojson")
    q = a.quality
    j = {c.channel: c.j_sum for c in q.controls}
    return {
        "controller": controller, "alt_m": alt, "seed": seed,
        "iae_n": q.axis("north").iae_m_s if q.axis("north") else float("nan"),
        "iae_e": q.axis("east").iae_m_s if q.axis("east") else float("nan"),
        "iae_d": q.axis("down").iae_m_s if q.axis("down") else float("nan"),
        "j_roll": j.get("roll"), "j_pitch": j.get("pitch"),
        "blur_px_true": meta["blur_px_true"],
        "sharp_ratio_p10": q.blur.ratio_p10 if q.blur else float("nan"),
        "frac_blurred": q.blur.frac_blurred if q.blur else float("nan"),
        "blur_rate_r": q.blur.corr_rate_pearson if q.blur else float("nan"),
        "sync_ms": abs(a.summary["sync"]["residual_s"]) * 1000,
        **{k: m[k] for k in ("plant_recall", "suspect_precision", "median_error_m", "pose_error_m",
                             "cells_scored", "cells_true", "cells_pred", "cell_recall", "cell_precision",
                             "tissue_cells_true", "tissue_recall", "tissue_precision")},
    }


def _parse_opt(text: str) -> tuple[str, Any]:
    name, _, value = text.partition("=")
    try:
        return name, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name, value


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--alts", type=float, nargs="+", default=[4.0, 6.0])
    ap.add_argument("--controllers", nargs="+", default=["backstepping", "pd"])
    ap.add_argument("--preset", default="gps")
    ap.add_argument("--res", default="480x270")
    ap.add_argument("--fps", type=float, default=4.0)
    ap.add_argument("--workdir", type=Path, help="keep (and reuse) the rendered surveys here")
    ap.add_argument("--canopy-height", default="truth",
                    help="'truth' (the rendered leaf plane's height) or metres given to the analyzer")
    ap.add_argument("--opt", action="append", default=[], help="AnalyzeOptions override NAME=VALUE")
    ap.add_argument("--tag", default="out", help="name of the analyze output folder in each case")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    a = ap.parse_args()
    w, h = (int(x) for x in a.res.split("x"))
    work = a.workdir or Path(tempfile.mkdtemp(prefix="tarspot-sweep-"))
    options = dict(_parse_opt(o) for o in a.opt)
    rows = []
    for ctrl in a.controllers:
        for alt in a.alts:
            for seed in a.seeds:
                t0 = time.perf_counter()
                row = run_case(work, seed=seed, alt=alt, controller=ctrl, preset=a.preset, res=(w, h),
                               fps=a.fps, options=options, tag=a.tag,
                               canopy_height=a.canopy_height if a.canopy_height == "truth" else float(a.canopy_height))
                row["wall_s"] = round(time.perf_counter() - t0, 1)
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    cols = list(rows[0])
    print("| " + " | ".join(cols) + " |")
    print("|" + " --- |" * len(cols))
    for r in rows:
        print("| " + " | ".join(f"{r.get(c):.3g}" if isinstance(r.get(c), float) else str(r.get(c)) for c in cols) + " |")


if __name__ == "__main__":
    main()
