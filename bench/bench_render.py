"""Benchmark: render + encode frames per second of ``render_survey`` at 1080p and 720p.

Usage::

    python bench/bench_render.py                 # 90 frames per resolution
    python bench/bench_render.py --frames 300 --resolutions 1080p 720p 4k

A straight 5 m/s survey pass at 10 m AGL over the default field (a synthetic trajectory, so the
figure is the renderer's alone). Reports frames/s including tile generation, truth and H.264
encoding, and the projected wall time of a 60 s 1080p30 clip (target <= 3 minutes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from tarspot.geo.earth import Origin
from tarspot.sim.render import render_survey


@dataclass
class _Sim:
    truth: pd.DataFrame
    origin: Origin = Origin(42.011, -93.742, 300.0, "wgs84")
    utc_start_s: float = 1_721_055_600.0
    seed: int = 1
    config: dict = field(default_factory=dict)


def survey_pass(duration_s: float, *, speed: float = 5.0, agl: float = 10.0) -> _Sim:
    t = np.arange(0.0, duration_s, 0.01)
    roll = 0.03 * np.sin(2 * math.pi * 0.8 * t)
    pitch = -0.06 + 0.02 * np.sin(2 * math.pi * 0.5 * t)
    df = pd.DataFrame(
        {
            "t_s": t,
            "north_m": 8.0 + speed * t,
            "east_m": np.full_like(t, 25.0),
            "down_m": np.full_like(t, -agl),
            "vn_m_s": np.full_like(t, speed),
            "ve_m_s": np.zeros_like(t),
            "vd_m_s": np.zeros_like(t),
            "roll_rad": roll,
            "pitch_rad": pitch,
            "yaw_rad": np.zeros_like(t),
            "p_rad_s": np.gradient(roll, t),
            "q_rad_s": np.gradient(pitch, t),
            "r_rad_s": np.zeros_like(t),
        }
    )
    return _Sim(df)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--resolutions", nargs="+", default=["1080p", "720p"])
    ap.add_argument("--preset", default="veryfast")
    args = ap.parse_args()
    fps = 30000 / 1001
    sim = survey_pass(args.frames / fps + 1.0)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for res in args.resolutions:
            t0 = time.perf_counter()
            c0 = resource.getrusage(resource.RUSAGE_SELF)
            s = render_survey(
                sim,
                Path(tmp) / f"bench_{res}.mp4",
                resolution=res,
                duration_s=(args.frames - 0.5) / fps,
                truth_path=Path(tmp) / f"truth_{res}.geojson",
                preset=args.preset,
            )
            wall = time.perf_counter() - t0
            c1 = resource.getrusage(resource.RUSAGE_SELF)
            cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
            rate = s.n_frames / wall
            rows.append(
                {
                    "resolution": res,
                    "frames": s.n_frames,
                    "wall_s": round(wall, 2),
                    "frames_per_s": round(rate, 2),
                    "projected_60s_clip_s": round(60 * fps / rate, 1),
                    # CPU seconds of all threads: on a machine shared with other jobs the wall
                    # time overstates the cost; cpu / 2 is the wall time on 2 idle cores at
                    # perfect parallelism, cpu / 1 with none
                    "cpu_s": round(cpu, 1),
                    "cpu_s_per_frame": round(cpu / s.n_frames, 4),
                    "projected_60s_clip_cpu_s": round(60 * fps * cpu / s.n_frames, 1),
                    "texel_m": s.texel_m,
                    "mp4_bytes": os.path.getsize(s.video_paths[0]),
                }
            )
    print(
        "| resolution | frames | wall s | frames/s | 60 s clip wall (s) | CPU s/frame | 60 s clip CPU (s) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['resolution']} | {r['frames']} | {r['wall_s']} | {r['frames_per_s']} | "
            f"{r['projected_60s_clip_s']} | {r['cpu_s_per_frame']} | {r['projected_60s_clip_cpu_s']} |"
        )
    print(json.dumps({"cpu_count": os.cpu_count(), "load_avg": os.getloadavg(), "rows": rows}))


if __name__ == "__main__":
    main()
