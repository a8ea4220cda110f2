"""Simulator speed: one full-scenario circle flight and a 10-seed BS-vs-PD comparison.

Run: ``/work/venv/bin/python bench/bench_sim.py``. Targets (issue 3): >= 100 simulated s per
wall s for one 360 s flight (full scenario) and ``--compare --runs 10`` (20 flights) in 60 s.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path


def main() -> None:
    t0 = time.perf_counter()
    from tarspot.logs import write_flight
    from tarspot.sim.compare import compare
    from tarspot.sim.run import simulate
    from tarspot.sim.scenario import Scenario

    t_import = time.perf_counter() - t0
    sc = Scenario.load("full")
    t0 = time.perf_counter()
    res = simulate(sc)  # first call: loads (or compiles) the cached numba kernels
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = simulate(sc)
    t_sim = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        write_flight(res.to_flight(), Path(d) / "flight.bin")
        t_log = time.perf_counter() - t0
    sim_s = res.duration_s
    mission = res.metrics()["tracking_s"]
    print(f"import tarspot.sim + logs: {t_import:.2f} s")
    print(f"full scenario circle: {sim_s:.1f} simulated s ({mission:.0f} s lap + take-off/landing)")
    print(f"  first simulate (kernel cache load): {t_first:.2f} s -> {sim_s / t_first:.0f} sim s / wall s")
    print(f"  simulate:                           {t_sim:.2f} s -> {sim_s / t_sim:.0f} sim s / wall s")
    print(f"  simulate + to_flight + .bin:        {t_sim + t_log:.2f} s -> "
          f"{sim_s / (t_sim + t_log):.0f} sim s / wall s")
    t0 = time.perf_counter()
    cmp = compare(sc, runs=10)
    t_cmp = time.perf_counter() - t0
    print(f"compare --runs 10 (20 flights, full): {t_cmp:.1f} s (target <= 60 s); "
          f"{20 * sim_s / t_cmp:.0f} sim s / wall s")
    print(f"  divergences: {cmp.divergences}")


if __name__ == "__main__":
    main()
