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
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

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


def _lpt_makespan(tasks: Sequence[float], workers: int) -> float:
    """Longest-processing-time-first schedule length of ``tasks`` on ``workers`` (what Dask's
    scheduler approximates for independent tasks of known size)."""
    load = [0.0] * max(1, workers)
    for t in sorted(tasks, reverse=True):
        i = load.index(min(load))
        load[i] += t
    return max(load)


def tail_thread_scales(sizes: Sequence[float], slots: int) -> list[int]:
    """How many worker slots' thread budgets each task may use, from the expected schedule.

    The tasks (``sizes``, in submission order = longest first) are laid out as Dask runs them on
    ``slots`` single-threaded slots (each starts on the first free slot); a task gets
    ``slots // (tasks running when it starts)``. Tasks of a full round get 1; a task expected to
    run while other slots have nothing left to do - the third of three equal flights on two
    workers, a single flight - gets the idle slots' cores too, instead of leaving them idle.
    Results do not depend on threads, so this only changes how fast the tail finishes.
    """
    if slots <= 1 or not sizes:
        return [1] * len(sizes)
    free = [0.0] * slots
    spans: list[tuple[float, float]] = []
    for x in sizes:
        i = free.index(min(free))
        start = free[i]
        free[i] = start + max(float(x), 0.0)
        spans.append((start, free[i]))
    out = []
    for start, end in spans:
        t = start + 1e-6 * max(end - start, 1e-9)
        running = sum(1 for a, b in spans if a <= t < b) or 1
        out.append(max(1, slots // running))
    return out


def plan_pieces(duration_s: float, pieces: int, *, start_s: float = 0.0
                ) -> list[tuple[float, float]]:
    """``pieces`` equal time ranges covering ``[start_s, start_s + duration_s)`` (last one open)."""
    if pieces <= 1 or not (duration_s > 0 and math.isfinite(duration_s)):
        return [(start_s, math.inf)]
    step = duration_s / pieces
    edges = [start_s + k * step for k in range(pieces)] + [math.inf]
    return [(edges[k], edges[k + 1]) for k in range(pieces)]


def _piece_costs(durations: Sequence[float], pieces: Sequence[int], overhead_s: float
                 ) -> list[float]:
    out: list[float] = []
    for d, n in zip(durations, pieces):
        out += [d] if n <= 1 else [d / n + overhead_s] * n
    return out


def auto_pieces(durations_s: Sequence[float], workers: int, *, overhead_s: float = 5.0,
                max_pieces: int = 16) -> list[int]:
    """How many segments to cut each flight into so the tasks balance over ``workers``.

    ``durations_s`` are the flights' video lengths (work is taken as proportional to them; an
    unknown length counts as 0 and is never split). Starting from one task per flight, one more
    segment is given to the flight whose split shortens the estimated wall time most - the
    longest-processing-time-first schedule of all tasks, a segment of a split flight costing
    ``d / n + overhead_s`` (its own setup, decode from a keyframe, the segment's finish and its
    share of the merge) - until no split shortens it. Only what pays is split: three equal
    flights on two workers -> one of them in halves (tasks 1, 1, 1/2, 1/2: 1.5 flights per
    worker, one extra setup instead of three), one long video on two workers -> halves, two or
    four equal flights -> no split.
    """
    d = [float(x) if x and math.isfinite(x) and x > 0 else 0.0 for x in durations_s]
    pieces = [1] * len(d)
    if workers <= 1 or not any(d):
        return pieces
    best = _lpt_makespan(_piece_costs(d, pieces, overhead_s), workers)
    for _ in range(max_pieces * workers):
        trial: tuple[float, int] | None = None
        tried: set[tuple[float, int]] = set()
        for i, (x, n) in enumerate(zip(d, pieces)):
            if x <= 0 or n >= max_pieces or (x, n) in tried:
                continue
            tried.add((x, n))
            cand = list(pieces)
            cand[i] += 1
            est = _lpt_makespan(_piece_costs(d, cand, overhead_s), workers)
            if est < best - 1e-9 and (trial is None or est < trial[0]):
                trial = (est, i)
        if trial is None:
            break
        best = trial[0]
        pieces[trial[1]] += 1
    return pieces


def video_duration_s(spec: FlightSpec) -> tuple[float, float, tuple[float, ...]] | None:
    """(duration, start, keyframe times) of a flight's video on the joined timeline (from the
    MP4 sample tables, no decoding), or None if the video is unreadable here."""
    try:
        from tarspot.video.reader import open_video

        v = open_video(spec.video)
        try:
            kt = tuple(float(x) for x in v.keyframe_times())
        except Exception:  # no index: boundaries stay where the plan put them
            kt = ()
        return float(v.duration_s), float(getattr(v, "start_s", 0.0) or 0.0), kt
    except Exception as e:  # unreadable here: the flight task will report the real error
        log.info("cannot read the duration of %s (%s)", spec.flight_id, e)
        return None


def snap_to_keyframes(plan: Sequence[tuple[float, float]], keyframes: Sequence[float]
                      ) -> list[tuple[float, float]]:
    """Move each inner boundary of ``plan`` onto the nearest keyframe (within a quarter segment).

    A segment then starts decoding right at a keyframe instead of decoding from the previous
    one up to its first frame, and the frame on the boundary is the keyframe itself.
    """
    if len(plan) < 2 or not len(keyframes):
        return list(plan)
    kt = np.asarray(sorted(keyframes), float)
    edges = [plan[0][0]] + [b for _, b in plan[:-1]] + [plan[-1][1]]
    for i in range(1, len(edges) - 1):
        seg = min(edges[i] - edges[i - 1], edges[i + 1] - edges[i]) if math.isfinite(
            edges[i + 1]) else edges[i] - edges[i - 1]
        j = int(np.argmin(np.abs(kt - edges[i])))
        if abs(kt[j] - edges[i]) <= seg / 4 and edges[i - 1] < kt[j]:
            edges[i] = float(kt[j])
    return [(edges[i], edges[i + 1]) for i in range(len(edges) - 1)]


def supports_time_range() -> bool:
    """True when ``AnalyzeOptions`` has the ``time_range_s`` field a split needs."""
    try:
        from tarspot.pipeline import AnalyzeOptions
    except ImportError:
        return False
    return "time_range_s" in {f.name for f in dataclasses.fields(AnalyzeOptions)}


def plan_for(spec: FlightSpec, split_s: float | None,
             span: tuple[float, float, tuple[float, ...]] | None = None, *,
             pieces: int | None = None) -> list[tuple[float, float]] | None:
    """The segments of ``spec`` (boundaries on keyframes), or None to run it as one task.

    Either ``split_s`` (segments of about that length, :func:`plan_segments`) or ``pieces``
    (that many equal segments, :func:`plan_pieces`). ``span`` is :func:`video_duration_s` of
    the video if already known.
    """
    if not split_s and not (pieces and pieces > 1):
        return None
    if not supports_time_range():
        log.warning("--split-s ignored: this tarspot's AnalyzeOptions has no time_range_s field")
        return None
    span = span or video_duration_s(spec)
    if span is None:
        return None
    if pieces and pieces > 1:
        plan = plan_pieces(span[0], pieces, start_s=span[1])
    else:
        plan = plan_segments(span[0], float(split_s or 0), start_s=span[1])
    return snap_to_keyframes(plan, span[2]) if len(plan) > 1 else None


def segment_dir(flight_dir: str | Path, k: int) -> Path:
    return Path(flight_dir) / SEGMENTS_DIR / f"{k:03d}"


def analyze_range(rng: tuple[float, float]) -> tuple[float, float]:
    """``AnalyzeOptions.time_range_s`` for the half-open segment ``[t0, t1)``.

    analyze keeps candidates with ``t0 <= t <= t1``; pulling a finite end in by 1 µs (far below a
    frame period) gives a frame sitting exactly on a boundary to the later segment only.
    """
    t0, t1 = rng
    return (float(t0), float(t1) - 1e-6 if math.isfinite(t1) else math.inf)


def _segment_extra() -> dict[str, Any]:
    # A segment's own report is never read: skip it (report is not part of the fingerprint).
    return {"report": False, "keep_checkpoint": True}


def _checkpoint_of(spec: FlightSpec, out_dir: Path, options: Any) -> Any:
    from tarspot import pipeline

    key = pipeline.fingerprint(spec.videos[0], spec.log, options.validated())
    return pipeline.Checkpoint(out_dir, key)


def run_segment(spec: FlightSpec, seg_dir: str, time_range_s: tuple[float, float], *,
                k: int, token: str = "", task_key: str = "", force: bool = False,
                thread_scale: int = 1) -> FlightOutcome:
    """Analyze one time segment of a flight (a Dask task; errors as values).

    Complete = its completion record matches and its checkpoint (what the merge reads) exists.
    """
    from tarspot.batch.tasks import build_options

    rng = analyze_range(time_range_s)
    try:
        ck = _checkpoint_of(spec, Path(seg_dir),
                            build_options(spec, Path(seg_dir), time_range_s=rng,
                                          extra=_segment_extra()))
        outputs: tuple[str, ...] = (str(ck.path.relative_to(Path(seg_dir))),)
    except Exception:  # bad options or inputs: run_flight reports them as the failure
        outputs = ()
    o = run_flight(spec, seg_dir, token=token, task_key=task_key, force=force,
                   time_range_s=rng, outputs=outputs, extra_options=_segment_extra(),
                   thread_scale=thread_scale)
    return dataclasses.replace(o, segment=k)


def merge_split(spec: FlightSpec, flight_dir: str, parts: Sequence[FlightOutcome],
                plan: Sequence[tuple[float, float]], *, token: str = "", task_key: str = "",
                force: bool = False) -> FlightOutcome:
    """Merge a split flight's segments (in order) and finish it with one analyze over the whole.

    The segments' checkpoint records are concatenated in time order into the flight's own
    checkpoint (their frame positions offset by the candidates of the segments before), so the
    final analyze resumes with every frame done and only runs the flight-level steps. A failed
    segment fails the flight with that segment's error.
    """
    from tarspot.batch.tasks import build_options

    t0 = time.monotonic()
    parts = sorted(parts, key=lambda p: p.segment if p.segment is not None else 0)
    spent = sum(p.elapsed_s for p in parts)
    failed = [p for p in parts if not p.ok]
    if failed:
        p = failed[0]
        a, b = plan[p.segment or 0]
        return dataclasses.replace(
            p, out_dir=flight_dir, segment=None, elapsed_s=spent,
            error=f"segment {p.segment} ({a:.1f}-{b:.1f} s): {p.error}")
    base = dict(flight_id=spec.flight_id, field=spec.field, date=spec.date, out_dir=flight_dir,
                source=spec.source)
    try:
        records: list[dict[str, Any]] = []
        offset = 0
        for p in parts:
            k = p.segment if p.segment is not None else 0
            sdir = segment_dir(flight_dir, k)
            sopts = build_options(spec, sdir, time_range_s=analyze_range(plan[k]),
                                  extra=_segment_extra())
            recs = _checkpoint_of(spec, sdir, sopts).load()
            local_max = 0
            for r in recs:
                r = {key: v for key, v in r.items() if key != "key"}
                local_max = max(local_max, int(r["pos_end"]))
                r["pos_end"] = offset + int(r["pos_end"])
                records.append(r)
            # positions index the candidate frames; a segment's total is what analyze reported
            offset += int(p.frames_total) if p.frames_total is not None else local_max
        out = Path(flight_dir)
        ck = _checkpoint_of(spec, out, build_options(spec, out))
        ck.open([])
        try:
            for r in records:
                ck.append(r)
        finally:
            ck.close()
    except Exception as e:
        import traceback

        return FlightOutcome(status="failed", error=f"merging segments: {type(e).__name__}: {e}",
                             error_type=type(e).__name__, detail=traceback.format_exc(),
                             elapsed_s=spent + time.monotonic() - t0, **base)  # type: ignore[arg-type]
    # The final run's progress would count the frames a second time: no token, no events.
    o = run_flight(spec, flight_dir, token="", task_key=task_key, force=True)
    if o.ok:
        shutil.rmtree(Path(flight_dir) / SEGMENTS_DIR, ignore_errors=True)
    return dataclasses.replace(o, elapsed_s=o.elapsed_s + spent,
                               frames_total=sum(p.frames_total or 0 for p in parts))


#: Dask priority of a split flight's merge task: run it as soon as its segments are done (it
#: is short, and the flight's result - and its field's reduce - wait on it).
MERGE_PRIORITY = 1_000_000


def size_priority(size: float) -> int:
    """Dask priority of a task of ``size`` (higher runs first: longest task first)."""
    return int(round(min(max(size, 0.0), 1e5) * 10))


def submit_split(client: Any, spec: FlightSpec, flight_dir: str,
                 plan: Sequence[tuple[float, float]], *, token: str, force: bool, key: str,
                 size: float = 0.0, thread_scales: Sequence[int] = ()) -> Any:
    """Submit the segment tasks and the merge task of one flight; returns the merge future.

    ``size`` is the flight's work estimate (the unit of :func:`size_priority`): each segment gets
    the priority of its share. ``thread_scales``: per segment (:func:`tail_thread_scales`).
    """
    futs = []
    for k, rng in enumerate(plan):
        skey = f"{key}-seg{k:03d}"
        scale = thread_scales[k] if k < len(thread_scales) else 1
        futs.append(client.submit(run_segment, spec, str(segment_dir(flight_dir, k)), rng, k=k,
                                  token=token, task_key=skey, force=force, key=skey, pure=False,
                                  priority=size_priority(size / len(plan)),
                                  thread_scale=scale))
    return client.submit(merge_split, spec, flight_dir, futs, list(plan), token=token,
                         task_key=key, force=force, key=key, pure=False, priority=MERGE_PRIORITY)
