"""Log ingest benchmarks: tarspot's readers against the plain third-party loops.

1. A DataFlash ``.bin`` of ``--size-mb`` written by tarspot's writer: tarspot's reader vs a plain
   pymavlink ``recv_match()`` loop over the same file (target: >= 10x faster).
2. A ULog of about the same size: tarspot's reader vs ``pyulog.ULog(path)`` (target: not slower).
3. A simulator-sized flight (360 s at 100 Hz, every stream): write and read time per format.

Run: ``python bench/bench_logs.py`` (about 100 MB, a couple of minutes) or ``--size-mb 5`` for a
quick look. Figures go to stdout as a table.
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def timed(fn: Callable[[], Any], repeat: int = 1) -> tuple[float, Any]:
    best = float("inf")
    out = None
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def build_flight(target_bytes: int, ext: str, rate_hz: float) -> Any:
    """A demo flight whose log in format ``ext`` is about ``target_bytes`` long."""
    from tarspot.logs import write_flight
    from tarspot.logs.synth import demo_flight

    with tempfile.TemporaryDirectory() as d:
        probe = write_flight(demo_flight(20.0, rate_hz=rate_hz), Path(d) / f"probe{ext}")
        per_s = probe.stat().st_size / 20.0
    duration = max(10.0, target_bytes / per_s)
    return demo_flight(duration, rate_hz=rate_hz)


def pymavlink_loop(path: Path) -> int:
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path))
    n = 0
    while r.recv_match() is not None:
        n += 1
    r.close()
    return n


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--size-mb", type=float, default=100.0, help="size of the large logs (default 100)"
    )
    ap.add_argument(
        "--rate-hz", type=float, default=100.0, help="estimator rate of the large flights"
    )
    ap.add_argument(
        "--repeat", type=int, default=2, help="best of N for tarspot's and pyulog's reads"
    )
    ap.add_argument(
        "--skip-sim", action="store_true", help="skip the per-format 360 s flight table"
    )
    ap.add_argument(
        "--dir", type=Path, default=None, help="where to write the logs (default: a temp dir)"
    )
    args = ap.parse_args(argv)

    from tarspot.logs import read_flight, write_flight
    from tarspot.logs.synth import demo_flight

    target = int(args.size_mb * 1e6)
    tmp = tempfile.TemporaryDirectory()
    d = args.dir or Path(tmp.name)
    d.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, str, str]] = []

    # -- DataFlash
    flight = build_flight(target, ".bin", args.rate_hz)
    t_w, path = timed(lambda: write_flight(flight, d / "big.bin"))
    size = path.stat().st_size
    print(
        f"DataFlash: {size / 1e6:.1f} MB, {flight.duration_s:.0f} s flight, written in {t_w:.2f} s "
        f"({size / 1e6 / t_w:.0f} MB/s)",
        flush=True,
    )
    t_ts, got = timed(lambda: read_flight(path), args.repeat)
    n_msgs = got.meta.n_messages
    print(f"  tarspot read_flight: {t_ts:.2f} s ({n_msgs / t_ts / 1e6:.2f} M msg/s)", flush=True)
    t_pm, n_pm = timed(lambda: pymavlink_loop(path))
    print(
        f"  pymavlink recv_match loop: {t_pm:.2f} s ({n_pm / t_pm / 1e3:.0f} k msg/s, {n_pm} msgs)",
        flush=True,
    )
    rows.append(
        (
            "DataFlash .bin ingest",
            f"{t_ts:.2f} s vs pymavlink {t_pm:.2f} s",
            f"{t_pm / t_ts:.1f}x (target >= 10x)",
        )
    )
    del got

    # -- ULog
    flight_u = build_flight(target, ".ulg", args.rate_hz)
    t_wu, upath = timed(lambda: write_flight(flight_u, d / "big.ulg"))
    usize = upath.stat().st_size
    print(
        f"ULog: {usize / 1e6:.1f} MB, written in {t_wu:.2f} s ({usize / 1e6 / t_wu:.0f} MB/s)",
        flush=True,
    )
    from pyulog import ULog

    t_py, u = timed(lambda: ULog(str(upath)), args.repeat)
    n_u = sum(len(x.data["timestamp"]) for x in u.data_list)
    del u
    print(f"  pyulog ULog(path): {t_py:.2f} s ({n_u / t_py / 1e6:.2f} M msg/s)", flush=True)
    t_tu, _ = timed(lambda: read_flight(upath), args.repeat)
    print(f"  tarspot read_flight: {t_tu:.2f} s", flush=True)
    rows.append(
        (
            "ULog ingest",
            f"{t_tu:.2f} s vs pyulog {t_py:.2f} s",
            f"{t_py / t_tu:.1f}x (target >= 1x)",
        )
    )

    # -- simulator-sized flight, every format
    if not args.skip_sim:
        sim = demo_flight(360.0, rate_hz=100.0, imu_rate_hz=200.0)
        print("360 s flight at 100 Hz (IMU 200 Hz), every stream:", flush=True)
        for ext in (".bin", ".log", ".ulg", ".mcap", ".csv"):
            t_w, p = timed(lambda ext=ext: write_flight(sim, d / f"sim{ext}"))
            t_r, _ = timed(lambda p=p: read_flight(p))
            mb = p.stat().st_size / 1e6
            print(f"  {ext:5s} {mb:7.1f} MB  write {t_w:6.2f} s  read {t_r:6.2f} s", flush=True)
            rows.append(
                (f"360 s @ 100 Hz {ext}", f"{mb:.1f} MB", f"write {t_w:.2f} s, read {t_r:.2f} s")
            )

    print()
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print(f"{'benchmark':{w0}}  {'times':{w1}}  ratio / result")
    for a, b, c in rows:
        print(f"{a:{w0}}  {b:{w1}}  {c}")
    tmp.cleanup()


if __name__ == "__main__":
    main()
