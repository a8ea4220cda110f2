"""Benchmark: render + encode frames per second of ``render_survey`` at 1080p and 720p.

Usage::

    python bench/bench_render.py                 # 90 frames per resolution
    python bench/bench_render.py --frames 300 --resolutions 1080p 720p 4k
    python bench/bench_render.py --clip          # the real 60 s 1080p30 clip + 300 frames at 720p
    python bench/bench_render.py --clip --ref d1340a3   # ... and the renderer at a git revision

A straight 5 m/s survey pass at 10 m AGL over the default field (a synthetic trajectory, so the
figure is the renderer's alone). ``--clip`` renders 60 s of the simulator's survey mission over
the default field at 10 m AGL and 5 m/s (the "full" scenario: wind, gusts, sensor errors),
starting 20 s into the flight - rows and turns, the clip a user of ``tarspot simulate`` gets. Reports frames/s including tile generation, truth and H.264
encoding, and the projected wall time of a 60 s 1080p30 clip (target <= 3 minutes); ``--clip``
renders that clip for real (1798 frames at 30000/1001 fps) and prints its wall time.

CPU seconds count all threads and the tile worker process (``RUSAGE_CHILDREN``). On a machine
shared with other jobs the wall time overstates the cost: cpu / 2 is the wall time on 2 idle
cores at perfect parallelism. The load average is printed before and after every run.

``--ref REV`` extracts ``tarspot/`` at git revision ``REV`` (``git archive``, the working tree
is not touched) and runs the same measurement with it in a subprocess, alternating with the
current code, so that both see the same machine load.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import pickle
import resource
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

FPS = 30000 / 1001
CLIP_FRAMES = int(60 * FPS)  # 1798: a 60 s clip at 29.97 fps


@dataclass
class _Sim:
    truth: pd.DataFrame
    origin: Any = None
    utc_start_s: float = 1_721_055_600.0
    seed: int = 1
    config: dict = field(default_factory=dict)


def survey_pass(duration_s: float, *, speed: float = 5.0, agl: float = 10.0) -> _Sim:
    from tarspot.geo.earth import Origin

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
    return _Sim(df, origin=Origin(42.011, -93.742, 300.0, "wgs84"))


def simulated_survey() -> tuple[_Sim, float]:
    """The simulator's survey mission over the default field at 10 m AGL and 5 m/s (the "full"
    scenario preset: wind, gusts, sensor errors, Kalman estimate in the loop), and the sim
    time at which the clip starts (survey under way)."""
    from tarspot.sim.run import simulate
    from tarspot.sim.scenario import Scenario

    sc = Scenario.load("full").with_overrides(
        {"trajectory": {"kind": "survey", "altitude_m": 10.0, "speed_m_s": 5.0}}
    )
    r = simulate(sc)
    r.raise_if_diverged()
    return _Sim(r.truth, origin=r.origin, utc_start_s=r.utc_start_s, seed=r.seed), 20.0


def _cpu_s() -> float:
    """CPU seconds of this process's threads plus its waited-for children (the tile worker)."""
    a = resource.getrusage(resource.RUSAGE_SELF)
    b = resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def measure(
    res: str,
    frames: int,
    preset: str,
    sim_file: str | None = None,
    tile_process: bool | None = None,
) -> dict[str, Any]:
    """Render ``frames`` frames at ``res`` (truth included) with the importable tarspot.

    ``sim_file``: a pickled ``(_Sim, clock_offset_s)`` (the simulated survey); default the
    straight pass.
    """
    import tarspot
    from tarspot.sim.render import render_survey

    if sim_file:
        with open(sim_file, "rb") as fh:
            sim, offset = pickle.load(fh)
        path = "simulated survey"
    else:
        sim, offset, path = survey_pass(frames / FPS + 1.0), 0.0, "straight pass"
    with tempfile.TemporaryDirectory() as tmp:  # untimed warm-up: JIT compile / cache load
        render_survey(
            sim, Path(tmp) / "w.mp4", resolution="180p", duration_s=0.05, gpmf=False,
            clock_offset_s=offset,
        )  # fmt: skip
    kwargs: dict[str, Any] = {}
    if "tile_process" in inspect.signature(render_survey).parameters:
        kwargs["tile_process"] = tile_process  # None: the default choice
    with tempfile.TemporaryDirectory() as tmp:
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        c0 = _cpu_s()
        s = render_survey(
            sim,
            Path(tmp) / f"bench_{res}.mp4",
            resolution=res,
            duration_s=(frames - 0.5) / FPS,
            truth_path=Path(tmp) / f"truth_{res}.geojson",
            preset=preset,
            clock_offset_s=offset,
            **kwargs,
        )
        wall = time.perf_counter() - t0
        cpu = _cpu_s() - c0
        size = os.path.getsize(s.video_paths[0])
    rate = s.n_frames / wall
    return {
        "code": str(Path(tarspot.__file__).parent),
        "trajectory": path,
        "resolution": res,
        "frames": s.n_frames,
        "wall_s": round(wall, 2),
        "frames_per_s": round(rate, 2),
        "projected_60s_clip_s": round(CLIP_FRAMES / rate, 1),
        "cpu_s": round(cpu, 1),
        "cpu_s_per_frame": round(cpu / s.n_frames, 4),
        "projected_60s_clip_cpu_s": round(CLIP_FRAMES * cpu / s.n_frames, 1),
        "texel_m": s.texel_m,
        "mp4_bytes": size,
        "load_before": [round(x, 2) for x in load0],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }


def _extract(rev: str, dest: Path) -> Path:
    repo = Path(__file__).resolve().parents[1]
    tar = dest / "src.tar"
    with open(tar, "wb") as fh:
        subprocess.run(["git", "-C", str(repo), "archive", rev, "tarspot"], stdout=fh, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(dest, filter="data")
    return dest


def measure_ref(
    rev_tree: Path, res: str, frames: int, preset: str, sim_file: str | None
) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(rev_tree))
    out = subprocess.run(
        [sys.executable, __file__, "--_one", res, str(frames), preset, sim_file or ""],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    row: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return row


def _print_rows(rows: list[dict[str, Any]]) -> None:
    print(
        "| code | resolution | frames | wall s | frames/s | 60 s clip wall (s) | CPU s/frame "
        "| 60 s clip CPU (s) | load before -> after |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['label']} | {r['resolution']} | {r['frames']} | {r['wall_s']} | "
            f"{r['frames_per_s']} | {r['projected_60s_clip_s']} | {r['cpu_s_per_frame']} | "
            f"{r['projected_60s_clip_cpu_s']} | {r['load_before'][0]} -> {r['load_after'][0]} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--resolutions", nargs="+", default=["1080p", "720p"])
    ap.add_argument("--preset", default="veryfast")
    ap.add_argument(
        "--clip",
        action="store_true",
        help=f"render the full 60 s 1080p clip ({CLIP_FRAMES} frames) and 300 frames at 720p",
    )
    ap.add_argument("--ref", metavar="REV", help="also measure tarspot at this git revision")
    ap.add_argument(
        "--tiles-in-process",
        action="store_true",
        help="generate field tiles in the render loop (render_survey(tile_process=False))",
    )
    ap.add_argument("--_one", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._one:
        res, frames, preset, sim_file = args._one
        print(json.dumps(measure(res, int(frames), preset, sim_file or None)))
        return
    runs = (
        [("1080p", CLIP_FRAMES), ("720p", 300)]
        if args.clip
        else [(r, args.frames) for r in args.resolutions]
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ref_tree = _extract(args.ref, Path(tmp)) if args.ref else None
        sim_file = None
        if args.clip:  # one simulation for both codes (the ref's simulator may differ)
            sim_file = str(Path(tmp) / "sim.pickle")
            with open(sim_file, "wb") as fh:
                pickle.dump(simulated_survey(), fh)
        for res, frames in runs:
            row = measure(
                res, frames, args.preset, sim_file, False if args.tiles_in_process else None
            )
            row["label"] = "current"
            rows.append(row)
            print(json.dumps(row), flush=True)
            if ref_tree is not None:
                ref = measure_ref(ref_tree, res, frames, args.preset, sim_file)
                ref["label"] = f"ref {args.ref}"
                rows.append(ref)
                print(json.dumps(ref), flush=True)
    _print_rows(rows)
    clip = [r for r in rows if r["resolution"] == "1080p" and r["frames"] == CLIP_FRAMES]
    for r in clip:
        print(
            f"60 s 1080p30 clip ({r['label']}): {r['wall_s']} s wall "
            f"(target <= 180 s), {r['frames_per_s']} frames/s, {r['cpu_s_per_frame']} CPU-s/frame, "
            f"load average {r['load_before'][0]} -> {r['load_after'][0]}"
        )
    print(json.dumps({"cpu_count": os.cpu_count(), "load_avg": os.getloadavg(), "rows": rows}))


if __name__ == "__main__":
    main()
