"""Benchmark ``tarspot analyze`` against decoding the same video with PyAV, and its peak memory.

Usage::

    python bench/bench_analyze.py                       # 1-min and 3-min 720p videos, made here
    python bench/bench_analyze.py --long-minutes 10     # the issue's 1 vs 10 minute comparison
    python bench/bench_analyze.py --video V.mp4 --log L.bin --time-offset 0
    git worktree add /tmp/old <commit>                  # then, old and new side by side:
    python bench/bench_analyze.py --workdir /tmp/bench --compare /tmp/old

Measures, on the same video, one run each (wall clock, 2-core machine shared by others, so run it
when the machine is quiet):

* ``decode``: PyAV decoding every frame to RGB (``frame.to_ndarray(format="rgb24")``), nothing else;
* ``analyze``: ``tarspot analyze`` with default sampling, all outputs including the report;
* ``analyze-kf``: ``--every 1 --keyframes-only`` (only keyframes are decoded);
* peak RSS of each analyze run (a fresh subprocess), for the short and the long video;
* with ``--compare TREE``: the same two analyze runs with ``PYTHONPATH=TREE`` (another checkout,
  e.g. a ``git worktree`` of an older commit), interleaved with the current tree's runs so both
  see the same machine load. ``--repeat N`` repeats every measurement and reports the median.

Without ``--video`` it makes survey videos itself: tarspot's synthetic lawnmower log
(``tarspot.logs.synth.demo_flight``) written as DataFlash, and a maize-like ground texture with
dry patches warped into each frame by the ground->image homography of the HERO8 Linear profile
(flat ground, the log's pose), encoded H.264 1280x720 at 29.97 fps with a 15-frame GOP.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np


def make_survey(folder: Path, minutes: float, *, width: int = 1280, height: int = 720,
                fps: Fraction = Fraction(30000, 1001), seed: int = 0) -> tuple[Path, Path, float]:
    """Write ``flight.bin`` + ``flight.mp4`` into ``folder``; returns (video, log, time offset)."""
    import av
    import cv2

    from tarspot.geo.camera import Camera
    from tarspot.geo.project import ground_to_pixels
    from tarspot.logs import write_flight
    from tarspot.logs.synth import demo_flight

    folder.mkdir(parents=True, exist_ok=True)
    video, log = folder / "flight.mp4", folder / "flight.bin"
    offset = 2.0
    dur = minutes * 60.0
    fl = demo_flight(dur + offset + 3.0, rate_hz=50.0, seed=seed)
    if not log.exists():
        write_flight(fl, log)
    if video.exists():
        return video, log, offset
    rng = np.random.default_rng(seed)
    pos = fl.position
    n_lo, n_hi = pos.north_m.min() - 25, pos.north_m.max() + 25
    e_lo, e_hi = pos.east_m.min() - 25, pos.east_m.max() + 25
    res = 0.03
    th, tw = int((n_hi - n_lo) / res), int((e_hi - e_lo) / res)
    noise = cv2.resize(rng.normal(0, 1, (th // 8, tw // 8)).astype(np.float32), (tw, th))
    fine = rng.normal(0, 1, (th, tw)).astype(np.float32)
    shade = 1.0 + 0.15 * noise + 0.12 * fine
    tex = np.clip(np.array([58.0, 118.0, 42.0], np.float32) * shade[..., None], 0, 255).astype(np.uint8)
    for _ in range(int((n_hi - n_lo) * (e_hi - e_lo) / 150)):
        c = (int(rng.uniform(0, tw)), int(rng.uniform(0, th)))
        cv2.ellipse(tex, c, (int(rng.uniform(5, 20)), int(rng.uniform(3, 10))), float(rng.uniform(0, 180)),
                    0, 360, (205, 172, 88), -1)
    del noise, fine, shade
    cam = Camera.load("hero8-linear", width=width, height=height)
    with av.open(str(video), "w") as out:
        st = out.add_stream("libx264", rate=fps)
        st.width, st.height, st.pix_fmt = width, height, "yuv420p"
        st.options = {"g": "15", "crf": "23", "preset": "ultrafast"}
        n = int(dur * float(fps))
        t_all = np.arange(n) / float(fps) + offset
        P = fl.at("position", t_all)
        A = fl.at("attitude", t_all)
        for k in range(n):
            p, a = P.iloc[k], A.iloc[k]
            h = -float(p.down_m)
            # ground square around nadir -> image, then texture px -> image homography
            g = np.array([[-10, -10], [-10, 10], [10, 10], [10, -10]], float)
            u, v, ok = ground_to_pixels(cam, g[:, 0], g[:, 1], roll_rad=a.roll_rad, pitch_rad=a.pitch_rad,
                                        yaw_rad=a.yaw_rad, height_m=h)
            src = np.column_stack([(p.east_m + g[:, 1] - e_lo) / res, (n_hi - p.north_m - g[:, 0]) / res])
            H = cv2.getPerspectiveTransform(src.astype(np.float32), np.column_stack([u, v]).astype(np.float32))
            img = cv2.warpPerspective(tex, H, (width, height), flags=cv2.INTER_LINEAR)
            fr = av.VideoFrame.from_ndarray(img, format="rgb24")
            fr.pts = k
            fr.time_base = 1 / fps
            for pkt in st.encode(fr):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    return video, log, offset


def decode_all(video: Path) -> tuple[float, int]:
    import av

    global DECODE_CPU_S
    c0 = os.times()
    t0 = time.perf_counter()
    n = 0
    with av.open(str(video)) as c:
        s = c.streams.video[0]
        s.thread_type = "AUTO"
        for f in c.decode(s):
            f.to_ndarray(format="rgb24")
            n += 1
    c1 = os.times()
    DECODE_CPU_S = (c1.user - c0.user) + (c1.system - c0.system)
    return time.perf_counter() - t0, n


DECODE_CPU_S = float("nan")  #: CPU seconds of the last decode_all (all threads)


def run_analyze(video: Path, log: Path, out: Path, offset: float, *extra: str,
                tree: Path | None = None) -> tuple[float, float, dict]:
    """Wall time, peak RSS (MB) and summary of one analyze run in a fresh subprocess.

    The summary gets ``_cpu_s``: user + system CPU seconds of the run (all its threads; less
    sensitive to other jobs on a shared machine than the wall time).

    ``tree``: run the tarspot found in that folder (``PYTHONPATH``) instead of the installed one.
    """
    # VmHWM (peak RSS of this process image) rather than ru_maxrss, which on Linux keeps the
    # pre-exec peak of the forking parent (the bench holds a large ground texture).
    code = (
        "import json,os,sys,time;from tarspot.cli.main import main\n"
        "t=time.perf_counter()\n"
        "try:\n main(sys.argv[1:])\nexcept SystemExit as e:\n code=e.code\n"
        "hwm=[int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
        "c=os.times();cpu=c.user+c.system\n"
        "import tarspot\n"
        "print(json.dumps({'wall':time.perf_counter()-t,'cpu':cpu,'code':code,'rss_mb':hwm/1024,"
        "'tarspot':tarspot.__file__}),file=sys.stderr)\n"
    )
    # -P: no current directory on sys.path, so --compare TREE really runs TREE (python -c would
    # otherwise import tarspot from the folder the bench was started in)
    cmd = [sys.executable, "-P", "-c", code, "-q", "analyze", str(video), str(log), "--out", str(out), "--overwrite",
           "--no-resume", "--time-offset", str(offset), "--sync", "manual", "--json", *extra]
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    p = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    stats = json.loads(p.stderr.strip().splitlines()[-1])
    if stats["code"] not in (0, None):
        raise SystemExit(f"analyze failed: {p.stderr[-2000:]}")
    summary = json.loads(p.stdout)
    summary["_cpu_s"] = stats["cpu"]
    summary["_tarspot"] = str(Path(stats["tarspot"]).parent.parent)
    return stats["wall"], stats["rss_mb"], summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", type=Path)
    ap.add_argument("--log", type=Path)
    ap.add_argument("--time-offset", type=float, default=None)
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--long-minutes", type=float, default=3.0)
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--compare", type=Path, default=None, metavar="TREE",
                    help="also run the tarspot checkout in TREE (PYTHONPATH), interleaved")
    ap.add_argument("--repeat", type=int, default=1, help="median of N runs of every measurement")
    ap.add_argument("--no-kf", action="store_true", help="skip the keyframe-only runs")
    a = ap.parse_args()
    work = a.workdir or Path(tempfile.mkdtemp(prefix="tarspot-bench-"))
    rows = []
    if a.video:
        cases = [("given", a.video, a.log, a.time_offset if a.time_offset is not None else 0.0)]
    else:
        cases = []
        for m in (a.minutes, a.long_minutes):
            t0 = time.perf_counter()
            v, lg, off = make_survey(work / f"{m:g}min", m)
            print(f"made {m:g}-min survey in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
            cases.append((f"{m:g} min", v, lg, off))
    trees: list[tuple[str, Path | None]] = [("", None)]
    if a.compare is not None:
        trees.append(("old_", a.compare))
    kf = ("--every", "1", "--keyframes-only")
    for name, v, lg, off in cases:
        load0 = os.getloadavg()[0]
        meas: dict[str, list[float]] = {}
        srcs: dict[str, str] = {}
        summ: dict = {}
        for _ in range(max(1, a.repeat)):
            dec, n = decode_all(v)
            meas.setdefault("decode_s", []).append(dec)
            meas.setdefault("decode_cpu_s", []).append(DECODE_CPU_S)
            for prefix, tree in trees:
                wall, rss, sm = run_analyze(v, lg, work / f"{prefix}out", off, tree=tree)
                meas.setdefault(f"{prefix}analyze_s", []).append(wall)
                meas.setdefault(f"{prefix}analyze_cpu_s", []).append(sm["_cpu_s"])
                meas.setdefault(f"{prefix}peak_rss_mb", []).append(rss)
                if tree is None:
                    summ = sm
                srcs[prefix] = sm["_tarspot"]
                if not a.no_kf:
                    wall_kf, rss_kf, sm_kf = run_analyze(v, lg, work / f"{prefix}out-kf", off, *kf, tree=tree)
                    meas.setdefault(f"{prefix}analyze_kf_s", []).append(wall_kf)
                    meas.setdefault(f"{prefix}analyze_kf_cpu_s", []).append(sm_kf["_cpu_s"])
                    meas.setdefault(f"{prefix}peak_rss_kf_mb", []).append(rss_kf)
        med = {k: float(np.median(x)) for k, x in meas.items()}
        dec = med["decode_s"]
        row: dict = {"video": name, "frames": n, "decode_s": round(dec, 2),
                     "decode_cpu_s": round(med["decode_cpu_s"], 2)}
        for prefix, _t in trees:
            row[f"{prefix}analyze_s"] = round(med[f"{prefix}analyze_s"], 2)
            row[f"{prefix}ratio"] = round(med[f"{prefix}analyze_s"] / dec, 2)
            row[f"{prefix}analyze_cpu_s"] = round(med[f"{prefix}analyze_cpu_s"], 2)
            if not a.no_kf:
                row[f"{prefix}analyze_kf_s"] = round(med[f"{prefix}analyze_kf_s"], 2)
                row[f"{prefix}ratio_kf"] = round(med[f"{prefix}analyze_kf_s"] / dec, 2)
                row[f"{prefix}analyze_kf_cpu_s"] = round(med[f"{prefix}analyze_kf_cpu_s"], 2)
            row[f"{prefix}peak_rss_mb"] = round(med[f"{prefix}peak_rss_mb"], 0)
            row[f"{prefix}tree"] = srcs.get(prefix, "")
            if not a.no_kf:
                row[f"{prefix}peak_rss_kf_mb"] = round(med[f"{prefix}peak_rss_kf_mb"], 0)
        row.update(frames_kept=summ.get("frames_kept"), suspects=summ.get("suspects"), repeat=max(1, a.repeat),
                   cpus=os.cpu_count(), load_1min_before=round(load0, 2),
                   load_1min_after=round(os.getloadavg()[0], 2))
        rows.append(row)
        print(json.dumps(rows[-1]), file=sys.stderr)
    print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
