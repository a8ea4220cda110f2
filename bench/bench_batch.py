"""Benchmark ``tarspot batch`` on this machine (issue 8).

Side by side, on synthetic surveys (real DataFlash log + H.264 video from the analyze tests'
builder, built once and cached in ``--workdir``):

1. three flights analyzed one after another with ``pipeline.analyze`` at its defaults (what a
   loop over ``tarspot analyze`` does: multi-threaded) vs ``run_batch`` on a 2-worker
   LocalCluster, without and with ``split_s="auto"`` (three equal flights on two workers cannot
   beat 1.5x without splitting one);
2. one long video: ``analyze``, one batch task, and split into segments on the same 2 workers;
3. the same as commands a user types, start-up included (``tarspot analyze`` x 3 vs
   ``tarspot batch``);
4. sequential ``analyze`` confined to one core: what analyze's own threads gain, and so the
   ideal bound of two single-threaded workers.

In-process rows are steady state: the sequential side analyzes a small warm-up survey first, the
batch side runs a warm-up batch (its worker plugin loads imports, colour table and numba; one
task per worker); the LocalCluster start-up is timed separately. CPU seconds: the analysing
process for ``analyze``; every worker plus the client process (which hosts the LocalCluster's
scheduler and nannies) for the batch; the children's rusage for the commands. "cores busy" =
CPU s / wall s. ``--repeat N`` interleaves N repetitions and reports medians (ranges of the
speed-ups). Run:

    python bench/bench_batch.py --repeat 3      # 3 x 60 s and 1 x 180 s at 640x360
    python bench/bench_batch.py --quick         # 3 x 20 s and 1 x 60 s at 320x180 (a smoke run)
    python bench/bench_batch.py --json out.json

Prints a Markdown table (the one in docs/scale.md) with the load average, since the machine may
be shared: the speed-ups need idle cores.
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


def client_and_workers_cpu(client: Any) -> tuple[float, float]:
    """CPU seconds of the whole batch side: the worker processes plus this process (the client,
    and for a LocalCluster the scheduler and the nannies), and the largest worker's peak RSS."""
    w, rss = workers_cpu(client)
    return w + _proc_cpu()[0], rss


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
    """Sequential analyze (its default threads) of the 3 flights and of the long video confined
    to ONE core (a subprocess pinned with sched_setaffinity): how much analyze's own threads
    gain over a single core, and so the ideal bound of two single-core workers."""
    import subprocess

    code = PINNED.format(warm=warm, short=short, long=long, runs=runs)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    out: list[float] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def _children_cpu() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_cmd(args: list[str]) -> tuple[float, float]:
    """(wall s, CPU s) of one command; the CPU includes its children (a LocalCluster's workers
    are children of the ``tarspot batch`` process, reaped by it, so they count)."""
    import subprocess

    c0, t0 = _children_cpu(), time.perf_counter()
    r = subprocess.run(args, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(args[3:6])} failed ({r.returncode}): {r.stderr[-2000:]}")
    return wall, cpu


def cli_runs(short: Path, manifest: Path, runs: Path, workers: int) -> dict[str, tuple[float, float]]:
    """What a user types, start-up included (imports, LUT, and for batch the LocalCluster):
    a shell loop of three ``tarspot analyze`` vs one ``tarspot batch``, without and with
    ``--split-s auto``. Values: (wall s, CPU s)."""
    tarspot = [sys.executable, "-m", "tarspot", "-q"]
    out: dict[str, tuple[float, float]] = {}
    walls, cpus = 0.0, 0.0
    for i in (1, 2, 3):
        w, c = run_cmd([*tarspot, "analyze", str(short / "flight.mp4"), str(short / "flight.bin"),
                        "--out", str(runs / "cli_seq" / f"f{i}"), "--overwrite", "--no-resume",
                        "--sync", "manual", "--time-offset", "5.0"])
        walls, cpus = walls + w, cpus + c
    out["seq"] = (walls, cpus)
    for name, extra in (("batch", []), ("batch_auto", ["--split-s", "auto"])):
        out[name] = run_cmd([*tarspot, "batch", str(manifest), "--workers", str(workers),
                             "--out", str(runs / f"cli_{name}"), "--overwrite",
                             "--no-dashboard", *extra])
    return out


def _split_label(out: Path) -> str:
    segs = json.loads((out / "batch.json").read_text()).get("segments") or {}
    return ", ".join(f"{k} in {v}" for k, v in segs.items()) or "no split"


def cpu_idle_pct(seconds: float = 2.0) -> float:
    """Share (%) of all CPUs idle over ``seconds`` (Linux /proc/stat; 100 elsewhere)."""
    def read() -> list[int]:
        with open("/proc/stat", encoding="ascii") as fh:
            return [int(x) for x in fh.readline().split()[1:9]]
    try:
        a = read()
        time.sleep(seconds)
        b = read()
    except OSError:
        return 100.0
    d = [y - x for x, y in zip(a, b)]
    return 100.0 * (d[3] + d[4]) / max(1, sum(d))


def wait_idle(pct: float, max_wait_s: float) -> float:
    """Wait (at most ``max_wait_s``) until the machine is at least ``pct`` % idle; returns the
    idle share measured last. Other users' jobs make both sides slower, the batch more."""
    end = time.monotonic() + max_wait_s
    idle = cpu_idle_pct()
    while idle < pct and time.monotonic() < end:
        idle = cpu_idle_pct()
    return idle


def _median(xs: list[float]) -> float:
    ys = sorted(xs)
    n = len(ys)
    return ys[n // 2] if n % 2 else 0.5 * (ys[n // 2 - 1] + ys[n // 2])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/tarspot-bench-batch"))
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per flight (x3)")
    ap.add_argument("--long", type=float, default=180.0, help="seconds of the long video")
    ap.add_argument("--size", default="640x360", help="video WIDTHxHEIGHT")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1,
                    help="repeat every measurement (interleaved) and report medians and ranges")
    ap.add_argument("--no-cli", action="store_true", help="skip the command-line rows")
    ap.add_argument("--wait-idle", type=float, default=0.0, metavar="PCT",
                    help="before each repetition wait (up to 10 min) until the CPUs are at least "
                         "PCT %% idle (e.g. 90 on a shared machine)")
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
    mw = read_manifest(write_manifest(root / "warm.csv", [("w1", warm), ("w2", warm)]))
    runs = root / "runs"
    shutil.rmtree(runs, ignore_errors=True)

    def opts(out: Path) -> AnalyzeOptions:
        return AnalyzeOptions(out_dir=str(out), sync="manual", time_offset_s=5.0, overwrite=True)

    rows: dict[str, list[tuple[float, float]]] = {}  # name -> [(wall, cpu)] per repetition
    flights_done: dict[str, list[float]] = {}
    loads: list[tuple[float, float, float]] = []
    splits: dict[str, str] = {}

    def add(name: str, wall: float, cpu: float) -> None:
        rows.setdefault(name, []).append((wall, cpu))

    analyze(warm / "flight.mp4", warm / "flight.bin", opts(runs / "warm"))
    fig: dict[str, Any] = {"flight_s": a.duration, "long_s": a.long, "size": f"{w}x{h}",
                           "workers": a.workers, "repeat": a.repeat, "cluster_start_s": [],
                           "batch_warm_up_s": []}
    peak_worker = 0.0
    idles: list[float] = []
    for _rep in range(a.repeat):
        if a.wait_idle:
            idles.append(wait_idle(a.wait_idle, 600.0))
        loads.append(os.getloadavg())
        # the sequential side runs with no cluster alive (an idle LocalCluster's scheduler,
        # nannies and workers use ~0.05-0.1 core for heartbeats and monitors)
        wall, c, _ = cpu_timed(lambda: [analyze(short / "flight.mp4", short / "flight.bin",
                                                opts(runs / "seq" / f"f{i}")) for i in (1, 2, 3)],
                               _proc_cpu)
        add("seq3", wall, c)
        wall, c, _ = cpu_timed(lambda: analyze(long / "flight.mp4", long / "flight.bin",
                                               opts(runs / "seq_long")), _proc_cpu)
        add("long_analyze", wall, c)
        t_start = time.perf_counter()
        with open_client(workers=a.workers, dashboard=False) as (client, info):
            fig["cluster_start_s"].append(time.perf_counter() - t_start)

            def batch(man: Any, out: str, client: Any = client, info: Any = info,
                      **kw: Any) -> Any:
                res = run_batch(man, runs / out, client=client, cluster=info, overwrite=True,
                                **kw)
                bad = [o for o in res.flights if not o.ok]
                if bad:
                    raise SystemExit(f"bench flight failed: {bad[0].error}")
                return res

            def cpu(client: Any = client) -> tuple[float, float]:
                return client_and_workers_cpu(client)

            # the product's own warm-up (its worker plugin: imports, colour table, numba), then
            # one task on each worker, as the sequential side's warm-up analyze
            fig["batch_warm_up_s"].append(timed(lambda: batch(mw, "warm"))[0])
            for name, man, kw in (("batch3", m3, {}), ("batch3_auto", m3, {"split_s": "auto"}),
                                  ("long_batch", m1, {}), ("long_split", m1, {"split_s": "auto"})):
                wall, c, r = cpu_timed(lambda man=man, kw=kw, name=name: batch(man, name, **kw),
                                       cpu)
                add(name, wall, c)
                flights_done.setdefault(name, []).append(r.flights_elapsed_s)
                splits[name] = _split_label(runs / name)
            peak_worker = max(peak_worker, cpu()[1])
        loads.append(os.getloadavg())
    fig["worker_peak_rss_mb"] = peak_worker
    fig["analyze_peak_rss_mb"] = _proc_cpu()[1]
    pin = pinned_baseline(warm, short, long, runs) if hasattr(os, "sched_setaffinity") else None
    if not a.no_cli:
        for _rep in range(a.repeat):
            if a.wait_idle:
                idles.append(wait_idle(a.wait_idle, 600.0))
            loads.append(os.getloadavg())
            for k, v in cli_runs(short, root / "three.csv", runs, a.workers).items():
                add(f"cli_{k}", *v)
            loads.append(os.getloadavg())
    fig["rows"] = rows
    fig["flights_done_s"] = flights_done
    fig["splits"] = splits
    fig["pinned_1core"] = pin
    fig["loadavg"] = loads
    fig["idle_pct_at_start"] = idles

    def med(name: str, i: int = 0) -> float:
        return _median([v[i] for v in rows[name]])

    def ratios(base: str, name: str) -> list[float]:
        return [b[0] / x[0] for b, x in zip(rows[base], rows[name])]

    def speed(base: str, name: str) -> str:
        rs = ratios(base, name)
        txt = f"{_median(rs):.2f}x"
        return txt + (f" ({min(rs):.2f}-{max(rs):.2f})" if len(rs) > 1 else "")

    fig["speedup_three"] = _median(ratios("seq3", "batch3"))
    fig["speedup_three_auto"] = _median(ratios("seq3", "batch3_auto"))
    fig["speedup_long_split"] = _median(ratios("long_batch", "long_split"))
    fig["speedup_long_split_vs_analyze"] = _median(ratios("long_analyze", "long_split"))
    la = [x[0] for x in loads]
    print(f"\n{a.workers} workers, 3 x {a.duration:.0f} s flights and one {a.long:.0f} s video at "
          f"{w}x{h}; {a.repeat} interleaved repetition(s), load average (1 min) "
          f"{min(la):.2f}-{max(la):.2f} (cluster start {_median(fig['cluster_start_s']):.1f} s, "
          f"batch warm-up {_median(fig['batch_warm_up_s']):.1f} s)"
          + (f"; CPUs idle at the repetitions' start: "
             f"{', '.join(f'{x:.0f} %' for x in idles)}" if idles else "") + "\n")
    print("| run | wall s | flights done at s | CPU s | cores busy | speed-up |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")

    def row(label: str, name: str, sp: str) -> None:
        fd = flights_done.get(name)
        d = "-" if not fd else f"{_median(fd):.2f}"
        wall, c = med(name), med(name, 1)
        print(f"| {label} | {wall:.2f} | {d} | {c:.2f} | {c / wall:.2f} | {sp} |")

    if pin:
        print(f"| 3 flights, sequential `analyze`, 1 core | {pin[0]:.2f} | - | {pin[1]:.2f} | "
              f"{pin[1] / pin[0]:.2f} | - |")
    row("3 flights, sequential `analyze`", "seq3", "1.00x")
    row(f"3 flights, `batch --workers {a.workers}`", "batch3", speed("seq3", "batch3"))
    row(f"3 flights, `batch --workers {a.workers} --split-s auto` ({splits['batch3_auto']})",
        "batch3_auto", speed("seq3", "batch3_auto"))
    if pin:
        print(f"| long video, `analyze`, 1 core | {pin[2]:.2f} | - | {pin[3]:.2f} | "
              f"{pin[3] / pin[2]:.2f} | - |")
    row("long video, `analyze`", "long_analyze", "-")
    row("long video, batch, one task", "long_batch", "1.00x")
    row(f"long video, batch, split ({splits['long_split']})", "long_split",
        speed("long_batch", "long_split") + f"; vs `analyze` {speed('long_analyze', 'long_split')}")
    if "cli_seq" in rows:
        row("commands: 3 x `tarspot analyze`", "cli_seq", "1.00x")
        row(f"commands: `tarspot batch --workers {a.workers}`", "cli_batch",
            speed("cli_seq", "cli_batch"))
        row(f"commands: `tarspot batch --workers {a.workers} --split-s auto`", "cli_batch_auto",
            speed("cli_seq", "cli_batch_auto"))
    t3, c3 = med("seq3"), med("seq3", 1)
    fig["ideal_bound_three"] = a.workers * t3 / c3
    print(f"\nsequential `analyze` keeps {c3 / t3:.2f} cores busy: {a.workers} workers doing the "
          f"same CPU work can be at most {a.workers} / {c3 / t3:.2f} = "
          f"{fig['ideal_bound_three']:.2f}x faster (no batch overhead, perfect balance)")
    if pin:
        print(f"analyze's own threads vs one core (wall): {pin[0] / t3:.2f}x (3 flights), "
              f"{pin[2] / med('long_analyze'):.2f}x (long video)")
    print(f"\npeak RSS: analyze in-process {fig['analyze_peak_rss_mb']:.0f} MB, "
          f"largest worker {fig['worker_peak_rss_mb']:.0f} MB")
    if a.json:
        a.json.write_text(json.dumps(fig, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
