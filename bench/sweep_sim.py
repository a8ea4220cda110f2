"""Analyze simulated surveys over seeds, altitudes and both controllers; print a Markdown table.

Usage::

    python bench/sweep_sim.py [--seeds 1 2] [--alts 4 6] [--preset gps] [--res 480x270] [--fps 4]

Each case: ``tarspot.sim`` survey over part of the built-in ``small`` field with the given
controller (``backstepping`` or ``pd``), ``render_survey`` (GPMF, motion blur, rolling shutter),
``pipeline.analyze`` with default options (auto sync), scored by ``bench/eval_truth.py``. Answers:
does the smoother controller give sharper frames and better maps (the paper's claim)?
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _eval():
    spec = importlib.util.spec_from_file_location("eval_truth", HERE / "eval_truth.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def run_case(work: Path, *, seed: int, alt: float, controller: str, preset: str,
             res: tuple[int, int], fps: float) -> dict:
    from tarspot.logs import write_flight
    from tarspot.pipeline import AnalyzeOptions, analyze
    from tarspot.sim.render import render_survey
    from tarspot.sim.run import simulate
    from tarspot.sim.scenario import Scenario

    d = work / f"{controller}-alt{alt:g}-seed{seed}"
    d.mkdir(parents=True, exist_ok=True)
    sc = Scenario.load(preset)
    tr = dataclasses.replace(sc.trajectory, kind="survey", field_length_m=12.0, field_width_m=8.0,
                             field_north_m=2.0, field_east_m=-8.0, altitude_m=alt, speed_m_s=2.0,
                             hover_s=1.0)
    ctrl = dataclasses.replace(sc.controller, kind=controller)
    r = simulate(dataclasses.replace(sc, trajectory=tr, controller=ctrl, seed=seed))
    if getattr(r, "diverged", False):
        return {"controller": controller, "alt_m": alt, "seed": seed, "diverged": True}
    t = r.truth
    at_alt = t.t_s[-t.down_m > alt - 0.3]
    t0, t1 = float(at_alt.iloc[0]), float(at_alt.iloc[-1])
    log = write_flight(r.to_flight(autopilot="ardupilot"), d / "flight.bin")
    summ = render_survey(r, d / "flight.mp4", resolution=res, fps=fps, field="small",
                         truth_path=d / "truth.geojson", clock_offset_s=t0, duration_s=t1 - t0, seed=seed)
    a = analyze(d / "flight.mp4", log, AnalyzeOptions(out_dir=str(d / "out"), overwrite=True, thumbnails=0))
    m = _eval().evaluate(d / "out", d / "truth.geojson")
    q = a.quality
    j = {c.channel: c.j_sum for c in q.controls}
    return {
        "controller": controller, "alt_m": alt, "seed": seed,
        "iae_n": q.axis("north").iae_m_s if q.axis("north") else float("nan"),
        "iae_e": q.axis("east").iae_m_s if q.axis("east") else float("nan"),
        "iae_d": q.axis("down").iae_m_s if q.axis("down") else float("nan"),
        "j_roll": j.get("roll"), "j_pitch": j.get("pitch"),
        "blur_px_true": summ.blur_px_mean,
        "sharp_ratio_p10": q.blur.ratio_p10 if q.blur else float("nan"),
        "frac_blurred": q.blur.frac_blurred if q.blur else float("nan"),
        "blur_rate_r": q.blur.corr_rate_pearson if q.blur else float("nan"),
        "sync_ms": abs(a.summary["sync"]["residual_s"]) * 1000,
        **{k: m[k] for k in ("plant_recall", "suspect_precision", "median_error_m", "cell_recall",
                             "cell_precision")},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--alts", type=float, nargs="+", default=[4.0, 6.0])
    ap.add_argument("--controllers", nargs="+", default=["backstepping", "pd"])
    ap.add_argument("--preset", default="gps")
    ap.add_argument("--res", default="480x270")
    ap.add_argument("--fps", type=float, default=4.0)
    ap.add_argument("--workdir", type=Path)
    a = ap.parse_args()
    w, h = (int(x) for x in a.res.split("x"))
    work = a.workdir or Path(tempfile.mkdtemp(prefix="tarspot-sweep-"))
    rows = []
    for ctrl in a.controllers:
        for alt in a.alts:
            for seed in a.seeds:
                t0 = time.perf_counter()
                row = run_case(work, seed=seed, alt=alt, controller=ctrl, preset=a.preset, res=(w, h), fps=a.fps)
                row["wall_s"] = round(time.perf_counter() - t0, 1)
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    cols = list(rows[0])
    print("| " + " | ".join(cols) + " |")
    print("|" + " --- |" * len(cols))
    for r in rows:
        print("| " + " | ".join(f"{r.get(c):.3g}" if isinstance(r.get(c), float) else str(r.get(c)) for c in cols) + " |")


if __name__ == "__main__":
    main()
