"""Sync on the simulator's own outputs: a flight log written in a real format and read back, and
the GoPro-like video the renderer made with a known camera clock offset and drift."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tarspot.logs import read_flight, write_flight
from tarspot.sim.render import render_survey
from tarspot.sim.run import simulate
from tarspot.sync import align
from tarspot.video import open_video

OFFSET_S = 150.5  # the video starts mid-mission, 150.5 s into the log
DRIFT_PPM = -40.0


@pytest.fixture(scope="module")
def sim_files(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("simsync")
    res = simulate("wind")
    log = write_flight(res.to_flight(autopilot="ardupilot"), d / "flight.bin")
    summary = render_survey(res, d / "GH010001.MP4", field="small", resolution=(128, 72),
                            clock_offset_s=OFFSET_S, clock_drift_ppm=DRIFT_PPM, duration_s=8.0,
                            preset="ultrafast", motion_blur=False, rolling_shutter=False)  # fmt: skip
    return summary.video_paths[0], Path(log)


def test_auto_sync_recovers_the_rendered_camera_clock(sim_files: tuple[Path, Path]) -> None:
    video, log = sim_files
    v = open_video(video)
    fl = read_flight(log)
    al = align(v, fl)
    assert al.method == "gps+gyro"
    tv = v.frame_times()
    truth = (1.0 + DRIFT_PPM * 1e-6) * tv + OFFSET_S  # render_survey's documented camera clock
    err = np.max(np.abs(al.to_log(tv) - truth))
    assert err < 1.0 / v.fps  # requirement: one frame period on realistic signals
    assert err < 3e-3  # measured: ~0.4 ms
    gps = align(v, fl, method="gps")
    assert np.max(np.abs(gps.to_log(tv) - truth)) < 1.0 / v.fps
