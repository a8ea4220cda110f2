"""report.html: offline, escaped, well-formed SVG with the promised elements."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from tarspot import detect as D
from tarspot import quality as Q
from tarspot.geo.earth import Origin
from tarspot.logs.synth import demo_flight
from tarspot.report import render_report
from tarspot.report.plots import (
    MapLayers,
    Series,
    line_chart,
    nice_ticks,
    scale_bar_length,
    survey_map,
)

EVIL = '<script>alert("x")</script>&'


@pytest.fixture(scope="module")
def inputs():
    fl = demo_flight(30.0, rate_hz=20.0)
    origin = Origin(40.064, -88.196, 220.0, "wgs84")
    grid = D.GridSpec(cell_m=5.0)
    gi = np.array([0, 1, 2, 3]), np.array([0, 0, 1, 1])
    n, e = grid.centres(*gi)
    grid_df = pd.DataFrame({"cell_i": gi[0], "cell_j": gi[1], "north_m": n, "east_m": e,
                            "lat_deg": 40.0, "lon_deg": -88.0, "observed_m2": 25.0,
                            "dry_m2": [0, 0.1, 0.5, 2.0], "dry_frac": [0, 0.004, 0.02, 0.08],
                            "observed_frac": 1.0, "n_looks": 3, "severity": [0, 1, 2, 3],
                            "n_suspects": [0, 0, 1, 1]})
    sus = pd.DataFrame({"suspect_id": [1, 2], "lat_deg": [40.0641, 40.0642], "lon_deg": [-88.196, -88.1959],
                        "north_m": [12.0, 18.0], "east_m": [6.0, 7.0], "sigma_m": [1.9, 2.1],
                        "spread_m": 0.1, "n_hits": [4, 1], "n_frames": [4, 1], "score_max": [0.3, 0.2],
                        "score_mean": [0.25, 0.2], "area_m2_max": [0.02, 0.01], "best_frame": [10, 20],
                        "best_t_video_s": [1.0, 2.0], "first_t_log_s": [3.0, 4.0], "last_t_log_s": [5.0, 4.0],
                        "status": ["confirmed", EVIL]})
    det = pd.DataFrame({"frame_index": [10, 20], "blob": [1, 1]})
    frames = pd.DataFrame({"t_video_s": np.arange(20) * 0.5, "blur_ratio": np.linspace(0.3, 1.2, 20),
                           "rate_rad_s": 0.1, "north_m": np.arange(20.0), "east_m": 0.0,
                           "score_lab": np.linspace(0, 0.01, 20)})
    q = Q.assess(fl, frames=frames.assign(blur_varlap=50.0, usable=True))
    fp = [np.array([[0, 0], [0, 10], [8, 10], [8, 0]], float)]
    thumb = bytes.fromhex("ffd8ffe000104a464946") + b"x" * 40
    return dict(summary={"video": f"/data/{EVIL}.mp4", "log": "f.bin", "warnings": [EVIL],
                         "suspects": 2, "suspects_confirmed": 1, "infected_cells": 3, "grid_cells": 4,
                         "cell_m": 5.0, "camera": "hero8-linear", "max_blur": 0.5},
                quality=q, suspects=sus, detections=det, grid_df=grid_df, grid=grid, origin=origin,
                frames=frames, footprints=fp, flight=fl, thumbnails={(10, 1): thumb}, map_set="lab")


def test_report_escapes_and_stays_offline(inputs):
    html = render_report(**inputs)
    assert "<script" not in html
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;&amp;" in html
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:)?//", html)
    assert "data:image/jpeg;base64," in html
    for svg in re.findall(r"<svg.*?</svg>", html, re.S):
        ET.fromstring(svg)
    assert "Table 2" in html or "IAEx" in html


def test_map_has_layers_scalebar_and_north(inputs):
    grid = inputs["grid"]
    layers = MapLayers(track=np.array([[0, 0], [30, 0], [30, 10]], float),
                       footprints=inputs["footprints"],
                       cells=list(grid.corners(np.array([0, 1]), np.array([0, 0]))),
                       cell_severity=[0, 3], cell_titles=["a", EVIL],
                       suspects=np.array([[5.0, 2.0]]), suspect_sigma_m=np.array([2.0]),
                       suspect_status=["confirmed"], suspect_titles=[EVIL], suspect_labels=["1"])
    svg = survey_map(layers)
    root = ET.fromstring(svg)
    ns = "{http://www.w3.org/2000/svg}"
    assert len(root.findall(f".//{ns}polygon")) >= 4  # 2 cells, 1 footprint, north arrow
    assert root.find(f".//{ns}g[@class='scalebar']") is not None
    assert root.find(f".//{ns}g[@class='north']") is not None
    assert "&lt;script&gt;" in svg


def test_chart_helpers():
    assert nice_ticks(0, 10, 5) == [0, 2, 4, 6, 8, 10]
    assert scale_bar_length(47) == 5 and scale_bar_length(230) == 20 and scale_bar_length(1.2) == 0.2
    x = np.arange(10000.0)
    y = np.sin(x / 100)
    y[5000:5010] = np.nan
    svg = line_chart([Series(x, y, "s")], title="t", max_points=400)
    root = ET.fromstring(svg)
    lines = root.findall(".//{http://www.w3.org/2000/svg}polyline")
    assert 1 <= len(lines) <= 3 and sum(len(p.get("points").split()) for p in lines) <= 420
    empty = line_chart([], title="none")
    assert "no data" in empty
