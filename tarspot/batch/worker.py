"""Once per Dask worker process: warm it up for analyze tasks (a ``WorkerPlugin``).

Importing this module imports ``distributed``; :func:`tarspot.batch.engine.run_batch` imports it
only when it runs, so ``import tarspot.batch`` stays Dask-free.

A fresh worker process would otherwise pay, inside its first task, the imports of the analysis
stack (pandas, OpenCV, PyAV, scikit-image, the tarspot modules: about a second), loading the
16 MiB colour table from its disk cache and loading numba's compiled LUT gather. The plugin does
all of it when it is attached to a worker - on registration for the workers already there, at
start-up for workers that join later - and caps OpenCV's thread pool at the task thread budget
(:func:`tarspot.batch.tasks.task_threads`). What it loads stays in the process: the table and the
kernel are memoized by :mod:`tarspot.color.lut`, so no task of the batch (or of a later batch on
the same cluster) loads them again.
"""

from __future__ import annotations

import asyncio
import hashlib
import importlib
import logging
import time
from collections.abc import Iterable
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

log = logging.getLogger(__name__)

#: Modules an analyze task and a field reduce import (the heavy third-party ones through them).
WARM_MODULES = (
    "cv2",
    "av",
    "tarspot.pipeline",
    "tarspot.logs",
    "tarspot.sync",
    "tarspot.video.reader",
    "tarspot.geo.camera",
    "tarspot.geo.project",
    "tarspot.detect",
    "tarspot.quality",
    "tarspot.export",
    "tarspot.report",
    "tarspot.batch.reduce",
)


def warm_process(thresholds: Iterable[str | None], threads: int | None) -> dict[str, Any]:
    """Import the analysis stack and load the colour tables of ``thresholds`` in this process.

    Never raises: a failure here only means the first task does the work itself (and reports
    any real error as the flight's). Returns what was done, with timings, for diagnostics.
    """
    t0 = time.monotonic()
    done: dict[str, Any] = {"modules": [], "luts": [], "errors": []}
    for name in WARM_MODULES:
        try:
            importlib.import_module(name)
            done["modules"].append(name)
        except Exception as e:  # an optional part missing: the task will say so if it matters
            done["errors"].append(f"import {name}: {type(e).__name__}: {e}")
    if threads is not None:
        from tarspot.batch.tasks import limit_threads

        limit_threads(threads)  # OpenCV's pool is process-wide; numba's is set per task thread
    try:
        import numpy as np

        from tarspot.color import LutSegmenter, resolve_sets
    except Exception as e:
        done["errors"].append(f"colour tables: {type(e).__name__}: {e}")
    else:
        for spec in dict.fromkeys(thresholds):
            try:
                seg = LutSegmenter(resolve_sets(spec), workers=threads)
                seg.bits(np.zeros((2, 2, 3), np.uint8))  # loads (or compiles) the numba kernel
                done["luts"].append(spec)
            except TypeError:  # a tarspot whose LutSegmenter has no ``workers``
                try:
                    LutSegmenter(resolve_sets(spec)).bits(np.zeros((2, 2, 3), np.uint8))
                    done["luts"].append(spec)
                except Exception as e:
                    done["errors"].append(f"thresholds {spec!r}: {type(e).__name__}: {e}")
            except Exception as e:  # a bad spec fails its flights with a proper message
                done["errors"].append(f"thresholds {spec!r}: {type(e).__name__}: {e}")
    done["elapsed_s"] = time.monotonic() - t0
    for err in done["errors"]:
        log.info("worker warm-up: %s", err)
    return done


class WarmUp(WorkerPlugin):
    """Warm every worker for the batch's analyze tasks (see the module docstring).

    Parameters
    ----------
    thresholds : iterable of str or None
        The threshold specs (``AnalyzeOptions.thresholds``) of the flights; None = the default
        sets. Their colour tables are loaded.
    """

    idempotent = True  # same name = same thresholds: registering again is a no-op

    def __init__(self, thresholds: Iterable[str | None] = (None,)) -> None:
        self.thresholds = tuple(dict.fromkeys(thresholds)) or (None,)
        digest = hashlib.sha256(repr(sorted(map(repr, self.thresholds))).encode()).hexdigest()
        self.name = f"tarspot-warm-up-{digest[:12]}"
        self.result: dict[str, Any] | None = None

    async def setup(self, worker: Any) -> None:
        from tarspot.batch.tasks import task_threads

        threads = task_threads(in_worker=True)
        # In a thread: the worker's event loop keeps answering the scheduler meanwhile.
        self.result = await asyncio.get_running_loop().run_in_executor(
            None, warm_process, self.thresholds, threads)


def register_warm_up(client: Any, thresholds: Iterable[str | None]) -> None:
    """Register :class:`WarmUp` for ``thresholds`` on ``client``'s cluster (waits for the workers
    there now; later workers run it when they start). Failures are logged, never raised."""
    plugin = WarmUp(thresholds)
    try:
        client.register_plugin(plugin, name=plugin.name)
    except Exception:  # an old scheduler or a worker that died meanwhile: tasks warm themselves
        log.debug("worker warm-up plugin not registered", exc_info=True)
