"""Closed-loop quadrotor simulator: the paper's robust backstepping vs PD, wind, GPS, real logs.

Entry point: :func:`tarspot.sim.run.simulate` (imported lazily here to keep ``import
tarspot.sim`` light). See ``docs/simulator.md`` for the model, conventions and errata.
"""

from __future__ import annotations

from typing import Any

from tarspot.color.lut import ensure_numba_cache_dir

# every simulator module compiles numba kernels with cache=True: on a read-only install their
# cache must go to the user's cache folder, and NUMBA_CACHE_DIR only counts before numba's import
ensure_numba_cache_dir()

__all__ = ["Scenario", "SimResult", "simulate"]


def __getattr__(name: str) -> Any:
    if name in ("simulate", "SimResult"):
        from tarspot.sim import run

        return getattr(run, name)
    if name == "Scenario":
        from tarspot.sim.scenario import Scenario

        return Scenario
    raise AttributeError(name)
