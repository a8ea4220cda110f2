"""Splitting one long video into time segments analyzed as separate tasks, merged in order.

A flight longer than ``1.5 × split_s`` is cut into ``round(duration / split_s)`` equal segments
on the video clock. Each segment is one Dask task running ``pipeline.analyze`` restricted to its
time range (``AnalyzeOptions.time_range_s = (t0, t1)``, half-open; the reader seeks to the keyframe
at or before ``t0``), writing into ``flights/<id>/segments/<k>/``. A final task merges the
segments' per-frame checkpoints, in segment order, into the flight folder and runs analyze once
more over the whole video: every frame is already in the checkpoint, so that run only does the
flight-level work (suspect clustering, grid, quality, exports, report) — the outputs are those of
an unsplit run.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tarspot.batch.manifest import FlightSpec
from tarspot.batch.tasks import FlightOutcome, run_flight

log = logging.getLogger(__name__)

SEGMENTS_DIR = "segments"


def plan_segments(duration_s: float, split_s: float, *, start_s: float = 0.0
                  ) -> list[tuple[float, float]]:
    """Equal time ranges covering ``[start_s, start_s + duration_s)``; one range if short.

    The last range ends at +inf so no frame past the nominal duration (pts rounding, a longer
    final chapter) is lost.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)) or split_s <= 0:
        return [(start_s, math.inf)]
    n = max(1, round(duration_s / split_s))
    if duration_s < 1.5 * split_s:
        n = 1
    step = duration_s / n
    edges = [start_s + k * step for k in range(n)] + [math.inf]
    return [(edges[k], edges[k + 1]) for k in range(n)]


def supports_time_range() -> bool:
    """True when ``AnalyzeOptions`` has the ``time_range_s`` field a split needs."""
    try:
        from tarspot.pipeline import AnalyzeOptions
    except ImportError:
        return False
    return "time_range_s" in {f.name for f in dataclasses.fields(AnalyzeOptions)}


def plan_for(spec: FlightSpec, split_s: float | None) -> list[tuple[float, float]] | None:
    """The segments of ``spec`` for ``split_s``, or None to run it as one task."""
    if not split_s:
        return None
    if not supports_time_range():
        log.warning("--split-s ignored: this tarspot's AnalyzeOptions has no time_range_s field")
        return None
    try:
        from tarspot.video.reader import open_video

        v = open_video(spec.video)
        duration, start = float(v.duration_s), float(getattr(v, "start_s", 0.0) or 0.0)
    except Exception as e:  # unreadable here: let the flight task report the real error
        log.info("cannot plan segments of %s (%s): running it whole", spec.flight_id, e)
        return None
    plan = plan_segments(duration, split_s, start_s=start)
    return plan if len(plan) > 1 else None


def segment_dir(flight_dir: str | Path, k: int) -> Path:
    return Path(flight_dir) / SEGMENTS_DIR / f"{k:03d}"


def run_segment(spec: FlightSpec, seg_dir: str, time_range_s: tuple[float, float], *,
                k: int, token: str = "", task_key: str = "", force: bool = False
                ) -> FlightOutcome:
    """Analyze one time segment of a flight (a Dask task; errors as values)."""
    o = run_flight(spec, seg_dir, token=token, task_key=task_key, force=force,
                   time_range_s=time_range_s, outputs=())
    return dataclasses.replace(o, segment=k)


def merge_split(spec: FlightSpec, flight_dir: str, parts: Sequence[FlightOutcome], *,
                token: str = "", task_key: str = "", force: bool = False) -> FlightOutcome:
    """Merge a split flight's segments (in order) and finish it with one analyze over the whole.

    A failed segment fails the flight with that segment's error (its time range named).
    """
    t0 = time.monotonic()
    failed = [p for p in parts if not p.ok]
    if failed:
        p = failed[0]
        return dataclasses.replace(
            p, out_dir=flight_dir, segment=None,
            error=f"segment {p.segment}: {p.error}", elapsed_s=sum(q.elapsed_s for q in parts))
    from tarspot import pipeline

    seg_dirs = [segment_dir(flight_dir, p.segment if p.segment is not None else k)
                for k, p in enumerate(parts)]
    merge_fn = getattr(pipeline, "merge_checkpoints", None)
    if merge_fn is None:
        from tarspot.errors import DependencyError

        return FlightOutcome(
            flight_id=spec.flight_id, field=spec.field, date=spec.date, status="failed",
            out_dir=flight_dir, source=spec.source, error_type="DependencyError",
            error=str(DependencyError("merging segments needs tarspot.pipeline.merge_checkpoints")),
            elapsed_s=time.monotonic() - t0)
    merge_fn([str(d) for d in seg_dirs], flight_dir)
    o = run_flight(spec, flight_dir, token=token, task_key=task_key, force=True)
    return dataclasses.replace(o, elapsed_s=o.elapsed_s + sum(p.elapsed_s for p in parts))


def submit_split(client: Any, spec: FlightSpec, flight_dir: str,
                 plan: Sequence[tuple[float, float]], *, token: str, force: bool, key: str) -> Any:
    """Submit the segment tasks and the merge task of one flight; returns the merge future."""
    futs = []
    for k, rng in enumerate(plan):
        skey = f"{key}-seg{k:03d}"
        futs.append(client.submit(run_segment, spec, str(segment_dir(flight_dir, k)), rng, k=k,
                                  token=token, task_key=skey, force=force, key=skey, pure=False))
    return client.submit(merge_split, spec, flight_dir, futs, token=token, task_key=key,
                         force=force, key=key, pure=False)
