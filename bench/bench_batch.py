"""Benchmark ``tarspot batch`` on this machine (issue 8).

Two comparisons, side by side, on synthetic surveys (real DataFlash log + H.264 video, built once
and cached in ``--workdir``):

1. three flights analyzed one after another with ``pipeline.analyze`` (what a loop over
   ``tarspot analyze`` does) vs ``run_batch`` on a 2-worker LocalCluster, without and with
   ``split_s="auto"`` (three equal flights on two workers cannot beat 1.5x without splitting);
2. one long video on the same 2 workers: one task vs split into segments.

Both sides are warmed up first (imports, colour LUT, numba) so the figures compare steady-state
work; the LocalCluster start-up is timed separately. Run:

    python bench/bench_batch.py                 # defaults: 3 x 60 s and 1 x 180 s at 480x270
    python bench/bench_batch.py --quick         # 3 x 20 s and 1 x 60 s at 320x180 (a smoke run)
    python bench/bench_batch.py --json out.json

Prints a Markdown table (the one in docs/scale.md) and the load average, since the machine may be
shared.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))  # the analyze tests' synthetic survey builder


def ensure_flight(root: Path, duration_s: float, width: int, height: int, seed: int) -> Path:
    """Build (once) a survey of ``duration_s`` seconds into ``root``; returns the folder."""
    d = root / f"survey_{int(duration_s)}s_{width}x{height}_s{seed}"
    if (d / "flight.mp4").is_file() and (d / "flight.bin").is_file():
        return d
    from test_analyze_support import build_survey

    tmp = d.with_suffix(".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    t0 = time.monotonic()
    build_survey(tmp, duration_s=duration_s, width=width, height=height, seed=seed)
    os.replace(tmp, d)
    print(f"built {d.name} in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    return d


def write_manifest(path: Path, rows: list[tuple[str, Path]]) -> Path:
    lines = ["id,video,log,field,date,sync,time_offset_s"]
    for fid, d in rows:
        lines.append(f"{fid},{d / 'flight.mp4'},{d / 'flight.bin'},bench,2026-06-12,manual,5.0")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _warm_worker() -> str:
    import numpy as np

    from tarspot.color import LutSegmenter, resolve_sets

    seg = LutSegmenter(resolve_sets(None))
    seg.bits(np.zeros((16, 16, 3), np.uint8))
    import tarspot.pipeline  # noqa: F401

    return "warm"


def timed(fn: Any) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _proc_cpu() -> tuple[float, float]:
    """(user+system CPU seconds, peak RSS MB) of the calling process."""
    import resource

    t = os.times()
    return t.user + t.system, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def workers_cpu(client: Any) -> tuple[float, float]:
    """Summed CPU seconds of the cluster's worker processes, and their largest peak RSS (MB)."""
    got = client.run(_proc_cpu)
    return sum(v[0] for v in got.values()), max(v[1] for v in got.values())


def cpu_timed(fn: Any, cpu: Any) -> tuple[float, float, Any]:
    """(wall s, CPU s consumed, result) of ``fn()``, CPU measured by ``cpu()`` before and after."""
    c0 = cpu()[0]
    wall, out = timed(fn)
    return wall, cpu()[0] - c0, out


PINNED = """
import os, sys, time, json
os.sched_setaffinity(0, {{0}})  # before any thread exists: every thread of analyze inherits it
from pathlib import Path
from tarspot.pipeline import AnalyzeOptions, analyze
def o(p):
    return AnalyzeOptions(out_dir=p, sync="manual", time_offset_s=5.0, overwrite=True)
analyze("{warm}/flight.mp4", "{warm}/flight.bin", o("{runs}/pin_warm"))
t0 = time.perf_counter(); c0 = os.times()
for i in (1, 2, 3):
    analyze("{short}/flight.mp4", "{short}/flight.bin", o("{runs}/pin/f%d" % i))
t1 = time.perf_counter(); c1 = os.times()
analyze("{long}/flight.mp4", "{long}/flight.bin", o("{runs}/pin_long"))
t2 = time.perf_counter(); c2 = os.times()
print(json.dumps([t1 - t0, c1.user + c1.system - c0.user - c0.system,
                  t2 - t1, c2.user + c2.system - c1.user - c1.system]))
"""


def pinned_baseline(warm: Path, short: Path, long: Path, runs: Path) -> list[float]:
    """Sequential analyze of the 3 flights and of the long video on ONE core (a subprocess
    pinned with sched_setaffinity): the per-core baseline the batch scales from."""
    import subprocess

    code = PINNED.format(warm=warm, short=short, long=long, runs=runs)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    out: list[float] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def cli_runs(short: Path, manifest: Path, runs: Path, workers: int) -> tuple[float, float]:
    """What a user types: a shell loop of three ``tarspot analyze`` vs one ``tarspot batch``
    (each command pays its own start-up: imports, LUT, and for batch the LocalCluster)."""
    import subprocess

    tarspot = [sys.executable, "-m", "tarspot", "-q"]
    t0 = time.perf_counter()
    for i in (1, 2, 3):
        subprocess.run([*tarspot, "analyze", str(short / "flight.mp4"), str(short / "flight.bin"),
                        "--out", str(runs / "cli_seq" / f"f{i}"), "--overwrite", "--no-resume",
                        "--sync", "manual", "--time-offset", "5.0"], check=True,
                       capture_output=True)
    t1 = time.perf_counter()
    subprocess.run([*tarspot, "batch", str(manifest), "--workers", str(workers), "--out",
                    str(runs / "cli_batch"), "--overwrite", "--no-dashboard"], check=True,
                   capture_output=True)
    return t1 - t0, time.perf_counter() - t1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/tarspot-bench-batch"))
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per flight (x3)")
    ap.add_argument("--long", type=float, default=180.0, help="seconds of the long video")
    ap.add_argument("--size", default="480x270", help="video WIDTHxHEIGHT")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="3 x 20 s, 1 x 60 s, 320x180")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    a = ap.parse_args(argv)
    if a.quick:
        a.duration, a.long, a.size = 20.0, 60.0, "320x180"
    w, h = (int(x) for x in a.size.lower().split("x"))
    root = a.workdir
    root.mkdir(parents=True, exist_ok=True)

    from tarspot.batch import open_client, read_manifest
    from tarspot.batch.engine import run_batch
    from tarspot.pipeline import AnalyzeOptions, analyze

    short = ensure_flight(root, a.duration, w, h, seed=3)
    long = ensure_flight(root, a.long, w, h, seed=4)
    warm = ensure_flight(root, 6.0, 320, 180, seed=9)
    m3 = read_manifest(write_manifest(root / "three.csv", [(f"f{i}", short) for i in (1, 2, 3)]))
    m1 = read_manifest(write_manifest(root / "long.csv", [("long", long)]))
    runs = root / "runs"
    shutil.rmtree(runs, ignore_errors=True)

    def opts(out: Path) -> AnalyzeOptions:
        return AnalyzeOptions(out_dir=str(out), sync="manual", time_offset_s=5.0, overwrite=True)

    analyze(warm / "flight.mp4", warm / "flight.bin", opts(runs / "warm"))
    t_seq, c_seq, _ = cpu_timed(lambda: [analyze(short / "flight.mp4", short / "flight.bin",
                                                 opts(runs / "seq" / f"f{i}")) for i in (1, 2, 3)],
                                _proc_cpu)
    t_one, c_one, _ = cpu_timed(lambda: analyze(long / "flight.mp4", long / "flight.bin",
                                                opts(runs / "seq_long")), _proc_cpu)
    pin = pinned_baseline(warm, short, long, runs) if hasattr(os, "sched_setaffinity") else None
    cli_seq, cli_batch = cli_runs(short, root / "three.csv", runs, a.workers)
    fig: dict[str, Any] = {"cli_seq_s": cli_seq, "cli_batch_s": cli_batch, "pinned_1core": pin, "flight_s": a.duration, "long_s": a.long, "size": f"{w}x{h}",
                           "workers": a.workers, "seq_three_s": t_seq, "seq_three_cpu_s": c_seq,
                           "analyze_long_s": t_one, "analyze_long_cpu_s": c_one,
                           "analyze_peak_rss_mb": _proc_cpu()[1]}
    t_start = time.perf_counter()
    with open_client(workers=a.workers, dashboard=False) as (client, info):
        fig["cluster_start_s"] = time.perf_counter() - t_start
        client.run(_warm_worker)

        def batch(man: Any, out: str, **kw: Any) -> Any:
            res = run_batch(man, runs / out, client=client, cluster=info, overwrite=True, **kw)
            bad = [o for o in res.flights if not o.ok]
            if bad:
                raise SystemExit(f"bench flight failed: {bad[0].error}")
            return res

        def cpu() -> tuple[float, float]:
            return workers_cpu(client)

        fig["batch_three_s"], fig["batch_three_cpu_s"], r = cpu_timed(lambda: batch(m3, "b3"), cpu)
        fig["batch_three_flights_s"] = r.flights_elapsed_s
        fig["batch_three_auto_s"], fig["batch_three_auto_cpu_s"], r = cpu_timed(
            lambda: batch(m3, "b3auto", split_s="auto"), cpu)
        fig["batch_three_auto_flights_s"] = r.flights_elapsed_s
        fig["auto_split"] = str(json.loads((runs / "b3auto" / "batch.json").read_text())["split_s"])
        fig["batch_long_unsplit_s"], fig["batch_long_unsplit_cpu_s"], r = cpu_timed(
            lambda: batch(m1, "l1"), cpu)
        fig["batch_long_unsplit_flights_s"] = r.flights_elapsed_s
        fig["batch_long_split_s"], fig["batch_long_split_cpu_s"], r = cpu_timed(
            lambda: batch(m1, "l2", split_s="auto"), cpu)
        fig["batch_long_split_flights_s"] = r.flights_elapsed_s
        fig["long_split"] = str(json.loads((runs / "l2" / "batch.json").read_text())["split_s"])
        fig["worker_peak_rss_mb"] = cpu()[1]
    fig["speedup_three"] = t_seq / fig["batch_three_s"]
    fig["speedup_three_auto"] = t_seq / fig["batch_three_auto_s"]
    fig["speedup_long_split"] = fig["batch_long_unsplit_s"] / fig["batch_long_split_s"]
    if pin:
        fig["speedup_three_vs_1core"] = pin[0] / fig["batch_three_s"]
        fig["speedup_three_auto_vs_1core"] = pin[0] / fig["batch_three_auto_s"]
    fig["loadavg"] = os.getloadavg()
    print(f"\n{a.workers} workers, flights {a.duration:.0f} s and {a.long:.0f} s at {w}x{h}, "
          f"load average {fig['loadavg'][0]:.1f} (cluster start {fig['cluster_start_s']:.1f} s)\n")
    print("| run | wall s | flights done at s | worker CPU s | cores busy | speed-up |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")

    def row(name: str, wall: float, done: float | None, cpu_s: float, speed: str) -> None:
        d = "-" if done is None else f"{done:.1f}"
        print(f"| {name} | {wall:.1f} | {d} | {cpu_s:.1f} | {cpu_s / wall:.2f} | {speed} |")

    if pin:
        row("3 flights, sequential `analyze`, 1 core", pin[0], None, pin[1],
            f"{pin[0] / t_seq:.2f}x")
    row("3 flights, sequential `analyze`", t_seq, None, c_seq, "1.00x")
    row(f"3 flights, `batch --workers {a.workers}`", fig["batch_three_s"],
        fig["batch_three_flights_s"], fig["batch_three_cpu_s"], f"{fig['speedup_three']:.2f}x")
    row(f"3 flights, `batch --workers {a.workers} --split-s auto` ({fig['auto_split']})",
        fig["batch_three_auto_s"], fig["batch_three_auto_flights_s"],
        fig["batch_three_auto_cpu_s"], f"{fig['speedup_three_auto']:.2f}x")
    if pin:
        row("long video, `analyze`, 1 core", pin[2], None, pin[3], "-")
    row("long video, `analyze` in-process", t_one, None, c_one, "-")
    row("long video, batch, one task", fig["batch_long_unsplit_s"],
        fig["batch_long_unsplit_flights_s"], fig["batch_long_unsplit_cpu_s"], "1.00x")
    row(f"long video, batch, split ({fig['long_split']})", fig["batch_long_split_s"],
        fig["batch_long_split_flights_s"], fig["batch_long_split_cpu_s"],
        f"{fig['speedup_long_split']:.2f}x")
    print(f"\ncommands: 3 x `tarspot analyze` {cli_seq:.1f} s, `tarspot batch --workers "
          f"{a.workers}` {cli_batch:.1f} s (start-up included): {cli_seq / cli_batch:.2f}x")
    if pin:
        print(f"\nvs sequential analyze on 1 core: batch {fig['speedup_three_vs_1core']:.2f}x, "
              f"batch --split-s auto {fig['speedup_three_auto_vs_1core']:.2f}x")
    print(f"\npeak RSS: analyze in-process {fig['analyze_peak_rss_mb']:.0f} MB, "
          f"largest worker {fig['worker_peak_rss_mb']:.0f} MB")
    if a.json:
        a.json.write_text(json.dumps(fig, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
