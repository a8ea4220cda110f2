"""Accuracy on a survey from the simulator and renderer (the field/video issue's synthetic truth).

A short, low survey (4 m AGL over part of the built-in ``small`` field, 480x270 at 4 fps, GPS
preset: 1.4 m Gauss-Markov bias), aligned automatically (GPMF GPS + gyro), analysed with the
crop's leaf plane as ``--canopy-height`` (1.28 m, what the truth says the renderer draws the
leaves on; a user passes the height of the crop's top leaves) and scored against
``truth.geojson`` by ``bench/eval_truth.py`` under both truth rules (a diseased plant's point in
the cell; the cell's true dry-leaf area, see that module). The measured values and their spread
over seeds, altitudes and controllers are in docs/analyze.md ("Accuracy").
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tarspot.pipeline import AnalyzeOptions, analyze

ROOT = Path(__file__).resolve().parents[1]


def _eval_module():
    spec = importlib.util.spec_from_file_location("eval_truth", ROOT / "bench" / "eval_truth.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def sim_survey(tmp_path_factory):
    from tarspot.logs import write_flight
    from tarspot.sim.render import render_survey
    from tarspot.sim.run import simulate
    from tarspot.sim.scenario import Scenario

    d = tmp_path_factory.mktemp("simsurvey")
    sc = Scenario.load("gps")
    tr = dataclasses.replace(sc.trajectory, kind="survey", field_length_m=12.0, field_width_m=8.0,
                             field_north_m=2.0, field_east_m=-8.0, altitude_m=4.0, speed_m_s=2.0,
                             hover_s=1.0)
    res = simulate(dataclasses.replace(sc, trajectory=tr, seed=1))
    t = res.truth
    at_alt = t.t_s[-t.down_m > 3.7]
    t0, t1 = float(at_alt.iloc[0]), float(at_alt.iloc[-1])
    log = write_flight(res.to_flight(autopilot="ardupilot"), d / "flight.bin")
    summ = render_survey(res, d / "flight.mp4", resolution=(480, 270), fps=4.0, field="small",
                         truth_path=d / "truth.geojson", clock_offset_s=t0, duration_s=t1 - t0, seed=1)
    out = d / "out"
    canopy = json.loads((d / "truth.geojson").read_text())["tarspot"]["canopy_plane_m"]
    r = analyze(d / "flight.mp4", log, AnalyzeOptions(out_dir=str(out), thumbnails=4,
                                                      canopy_height_m=round(canopy, 2)))
    return d, summ, r


def test_simulated_survey_accuracy_sync_and_quality(sim_survey):
    d, summ, r = sim_survey
    m = _eval_module().evaluate(r.out_dir, d / "truth.geojson", radius_m=1.5)
    assert m["plants_seen"] >= 6
    assert m["plant_recall"] >= 0.7, m
    gps_sigma = 1.27
    assert m["median_error_m"] <= 2 * gps_sigma, m
    # the camera positions the analyzer used (log) against the true ones: the GNSS error floor
    assert m["pose_error_m"] <= 2 * gps_sigma, m
    assert m["cells_true"] >= 3
    # point rule, the floors (measured 0.8 = 4 of 5 cells, and 1.0)
    assert m["cell_recall"] >= 0.8 and m["cell_precision"] >= 0.7, m
    # tissue rule: cells whose true dry-leaf area reaches the class-1 limit
    assert m["tissue_cells_true"] >= 3
    assert m["tissue_recall"] >= 0.7 and m["tissue_precision"] >= 0.7, m
    assert m["suspect_precision"] >= 0.15, m
    # one test function, so a parallel run (pytest -n) renders the survey once, not per worker
    frames = pd.read_csv(r.out_dir / "frames.csv")
    truth = pd.read_csv(d / "truth_frames.csv")
    mm = frames.merge(truth, on="t_video_s")
    assert len(mm) > 50
    # the simulated autopilot logs on the simulation clock
    assert np.median(np.abs(mm.t_log_s - mm.t_sim_s)) < 0.02
    q = json.loads((r.out_dir / "quality.json").read_text())
    assert q["quality"]["sync"]["method"].startswith("gps")
    assert len(q["quality"]["tracking"]) == 3
    assert {c["channel"] for c in q["quality"]["controls"]} == {"roll", "pitch", "yaw", "thrust"}
    assert 0.5 <= r.quality.usable_frac <= 1.0
