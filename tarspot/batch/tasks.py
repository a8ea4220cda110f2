"""The work one Dask task does: analyze one flight (or one time segment of it), or reduce a field.

Task functions are plain module-level functions with picklable arguments, so they run the same in a
LocalCluster process, on a remote ``dask worker``, or called directly in tests. They never raise
for a flight's failure: the error comes back as a value (:class:`FlightOutcome` with
``status="failed"``) so one bad flight does not stop the others.

Idempotence: a flight's outputs are written by ``pipeline.analyze`` (atomically, deterministic
names) into ``flights/<flight_id>/``; a ``flight.json`` completion record, written last and
atomically, carries the fingerprint of the inputs and options. A task whose record matches returns
at once, so a task re-run by Dask after a worker was lost, or a rerun of the batch, does no work
twice.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import logging
import os
import socket
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from tarspot import atomic
from tarspot.batch.manifest import FlightSpec
from tarspot.pipeline import OUTPUT_FILES

log = logging.getLogger(__name__)

PROGRESS_TOPIC = "tarspot-batch-progress"
FLIGHT_RECORD = "flight.json"
#: Files ``pipeline.analyze`` writes into a flight folder; all must exist for "complete".
FLIGHT_OUTPUTS = OUTPUT_FILES

Status = Literal["done", "skipped", "failed"]


@dataclass(frozen=True)
class FlightOutcome:
    """What became of one flight (or one segment of it).

    Attributes
    ----------
    flight_id, field, date, source : str
        From the manifest (``date`` may be None: then the flight's own UTC date is used).
    status : {"done", "skipped", "failed"}
        ``skipped`` = outputs were already complete for these inputs and options.
    out_dir : str
        The flight's output folder.
    summary : dict or None
        ``AnalyzeResult.summary`` (JSON-able) when the flight succeeded.
    error, error_type, detail : str or None
        One-line message, exception class name and traceback text of a failure.
    elapsed_s : float
        Wall time of the task.
    worker : str or None
        Address (or host) of the worker that ran it.
    segment : int or None
        Segment number for a split flight's partial task.
    frames_total : float or None
        Candidate frames analyze reported for this task (its progress total).
    """

    flight_id: str
    field: str
    date: str | None
    status: Status
    out_dir: str
    summary: dict[str, Any] | None = None
    error: str | None = None
    error_type: str | None = None
    detail: str | None = None
    elapsed_s: float = 0.0
    worker: str | None = None
    source: str = ""
    segment: int | None = None
    frames_total: float | None = None

    @property
    def ok(self) -> bool:
        return self.status != "failed"

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------- progress from workers
class _WorkerProgress:
    """A ``progress(done, total, unit)`` callback that forwards (throttled) to the client.

    On a Dask worker it publishes events on :data:`PROGRESS_TOPIC` (``Worker.log_event``), which the
    client subscribes to; outside a worker (tests calling the task directly) it does nothing.
    """

    def __init__(self, token: str, task: str, flight_id: str, *, min_interval_s: float = 0.5):
        self.token, self.task, self.flight_id = token, task, flight_id
        self.min_interval_s = min_interval_s
        self._last = 0.0
        self.frames_total: float | None = None
        self._worker: Any = None
        try:
            from distributed import get_worker

            self._worker = get_worker()
        except (ImportError, ValueError):
            self._worker = None

    def __call__(self, done: float, total: float | None = None, unit: str = "it") -> None:
        if unit == "frames" and total is not None:
            self.frames_total = float(total)
        if self._worker is None:
            return
        now = time.monotonic()
        final = total is not None and done >= total
        if not final and now - self._last < self.min_interval_s:
            return
        self._last = now
        self.emit(done, total, unit)

    def emit(self, done: float, total: float | None, unit: str, state: str = "running") -> None:
        if self._worker is None:
            return
        try:
            self._worker.log_event(
                PROGRESS_TOPIC,
                {"token": self.token, "task": self.task, "flight": self.flight_id,
                 "done": float(done), "total": None if total is None else float(total),
                 "unit": unit, "state": state},
            )
        except Exception:  # progress must never fail a flight
            log.debug("progress event dropped", exc_info=True)


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return socket.gethostname()


THREADS_ENV = "TARSPOT_TASK_THREADS"


def task_threads(*, in_worker: bool | None = None) -> int | None:
    """The CPU thread budget of one analyze task on this process, or None (no limit).

    Dask's convention: a worker thread runs one task, and a task uses one core (the nanny sets
    ``OMP_NUM_THREADS=1`` and friends for the same reason). So inside a Dask worker an analyze
    runs single-threaded - FFmpeg's decoder, OpenCV's pool and numba's LUT gather on one thread,
    frames decoded inline - and N single-threaded workers on N cores never oversubscribe them.
    ``TARSPOT_TASK_THREADS=N`` in the workers' environment gives each task N threads (for
    workers with fewer task slots than cores); ``0`` lifts the limit. Outside a Dask worker
    (tests calling a task directly): no limit. ``in_worker`` says where this runs when known
    (a worker plugin's setup runs outside a task, where Dask's ``get_worker`` cannot tell).
    """
    override = os.environ.get(THREADS_ENV, "").strip()
    if override:
        try:
            n = int(override)
        except ValueError:
            log.warning("%s=%r is not an integer: ignored", THREADS_ENV, override)
        else:
            return n if n > 0 else None
    if in_worker is None:
        try:
            from distributed import get_worker

            get_worker()
            in_worker = True
        except (ImportError, ValueError):
            in_worker = False
    return 1 if in_worker else None


def limit_threads(n: int | None) -> None:
    """Cap OpenCV's pool (process-wide) and numba's parallel kernels (this thread) at ``n``.

    For a tarspot whose ``AnalyzeOptions`` has no ``threads`` field; with it, analyze applies the
    budget itself (FFmpeg's decoder threads included). ``None``: no change.
    """
    if n is None:
        return
    try:
        import cv2

        cv2.setNumThreads(max(1, n))
    except Exception:  # cv2 missing or odd build: nothing to limit
        pass
    try:
        import numba

        numba.set_num_threads(max(1, min(int(getattr(numba.config, "NUMBA_NUM_THREADS", n)), n)))
    except Exception:  # numba missing or its threading layer refuses: leave it
        pass


# ---------------------------------------------------------------------------- completion records
def read_record(flight_dir: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The ``flight.json`` record of a flight folder, or None when absent or unreadable."""
    p = Path(flight_dir) / FLIGHT_RECORD
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def is_complete(flight_dir: str | os.PathLike[str], fingerprint: str) -> dict[str, Any] | None:
    """The record when ``flight_dir`` holds complete outputs for ``fingerprint``, else None."""
    rec = read_record(flight_dir)
    if not rec or rec.get("fingerprint") != fingerprint or rec.get("status") != "done":
        return None
    d = Path(flight_dir)
    if not all((d / name).is_file() for name in rec.get("outputs", FLIGHT_OUTPUTS)):
        return None
    return rec


def _write_record(flight_dir: Path, spec: FlightSpec, fingerprint: str, outcome: FlightOutcome,
                  outputs: Sequence[str]) -> None:
    from tarspot import __version__

    rec = {
        "tarspot": __version__,
        "flight_id": spec.flight_id,
        "field": spec.field,
        "date": spec.date,
        "videos": [str(p) for p in spec.videos],
        "log": str(spec.log),
        "options": {k: _jsonable(v) for k, v in spec.options},
        "fingerprint": fingerprint,
        "status": outcome.status,
        "finished_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "elapsed_s": round(outcome.elapsed_s, 3),
        "worker": outcome.worker,
        "outputs": list(outputs),
        "summary": outcome.summary,
    }
    atomic.write_text(flight_dir / FLIGHT_RECORD, json.dumps(_jsonable(rec), indent=2) + "\n")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _jsonable(dataclasses.asdict(x))
    if hasattr(x, "item") and callable(x.item):
        try:
            return x.item()
        except (TypeError, ValueError):
            pass
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return str(x)


# ---------------------------------------------------------------------------- analyze adapter
AnalyzeFn = Callable[..., Any]


def _default_analyze() -> AnalyzeFn:
    from tarspot.pipeline import analyze

    return analyze


def _usable_cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def build_options(spec: FlightSpec, out_dir: Path, *,
                  time_range_s: tuple[float, float] | None = None,
                  options_cls: type | None = None,
                  extra: Mapping[str, Any] | None = None,
                  thread_scale: int = 1) -> Any:
    """The ``AnalyzeOptions`` for ``spec``: its overrides, the flight folder, overwrite allowed.

    The batch owns the flight folder (the completion record decides what is redone), so analyze is
    allowed to replace what an interrupted run left there; it resumes from its own checkpoint.
    ``thread_scale``: the task may use that many worker slots' thread budgets (a task the batch
    expects to run while other slots are idle), at most the cores this process may use.
    """
    if options_cls is None:
        from tarspot.pipeline import AnalyzeOptions

        options_cls = AnalyzeOptions
    names = {f.name for f in dataclasses.fields(options_cls)}
    kw: dict[str, Any] = dict(spec.options)
    if "out_dir" in names:
        kw["out_dir"] = str(out_dir)
    if "overwrite" in names:
        kw["overwrite"] = True
    if "resume" in names:
        kw["resume"] = True
    budget = task_threads()
    if budget is not None and thread_scale > 1:
        budget = max(1, min(budget * int(thread_scale), _usable_cpus()))
    if "threads" in names:
        kw["threads"] = budget
    if "workers" in names and budget is not None:
        # decode ahead in a second thread only when the task may use two cores
        kw["workers"] = 1 if budget < 2 else 2
    if time_range_s is not None:
        if "time_range_s" not in names:
            from tarspot.errors import DependencyError

            raise DependencyError(
                "splitting a video needs AnalyzeOptions.time_range_s, which this tarspot lacks"
            )
        kw["time_range_s"] = (float(time_range_s[0]), float(time_range_s[1]))
    for k, v in (extra or {}).items():
        if k in names:
            kw[k] = v
    return options_cls(**kw)


def _summary_of(result: Any) -> dict[str, Any] | None:
    summary = getattr(result, "summary", None)
    if summary is None and isinstance(result, Mapping):
        summary = dict(result)
    if summary is None:
        return None
    if dataclasses.is_dataclass(summary) and not isinstance(summary, type):
        summary = dataclasses.asdict(summary)
    out = _jsonable(summary)
    return out if isinstance(out, dict) else {"value": out}


def run_flight(
    spec: FlightSpec,
    flight_dir: str,
    *,
    token: str = "",
    task_key: str = "",
    force: bool = False,
    analyze_fn: AnalyzeFn | None = None,
    outputs: Sequence[str] = FLIGHT_OUTPUTS,
    time_range_s: tuple[float, float] | None = None,
    options_cls: type | None = None,
    extra_options: Mapping[str, Any] | None = None,
    thread_scale: int = 1,
) -> FlightOutcome:
    """Analyze one flight into ``flight_dir``; never raises for the flight's own errors.

    Parameters
    ----------
    spec : FlightSpec
        The flight (paths absolute; on a cluster they must name shared storage).
    flight_dir : str
        Output folder (``<batch out>/flights/<flight_id>``).
    token, task_key : str
        Batch token and Dask key, tagged onto progress events.
    force : bool
        Recompute even when the completion record says the outputs are complete.
    analyze_fn : callable, optional
        The analysis (default :func:`tarspot.pipeline.analyze`; same signature).
    outputs : sequence of str
        Files a complete flight folder holds (checked before skipping).
    time_range_s : (float, float), optional
        Analyze only this video-time range (a segment of a split flight).
    options_cls : type, optional
        The options dataclass (default :class:`tarspot.pipeline.AnalyzeOptions`).
    extra_options : mapping, optional
        Further option values set by the batch (applied when the options class has the field).
    thread_scale : int
        Worker slots' thread budgets this task may use (:func:`build_options`).
    """
    t0 = time.monotonic()
    out = Path(flight_dir)
    fp = spec.fingerprint()
    if time_range_s is not None:
        fp = f"{fp}:{time_range_s[0]!r}:{time_range_s[1]!r}"
    base: dict[str, Any] = dict(flight_id=spec.flight_id, field=spec.field, date=spec.date,
                                out_dir=str(out), source=spec.source)
    worker = _worker_name()
    if not force:
        rec = is_complete(out, fp)
        if rec is not None:
            return FlightOutcome(status="skipped", summary=rec.get("summary"), worker=worker,
                                 elapsed_s=time.monotonic() - t0, **base)
    reporter = _WorkerProgress(token, task_key, spec.flight_id)
    try:
        missing = spec.missing_inputs()
        if missing:
            from tarspot.errors import InputError

            raise InputError("; ".join(missing))
        fn = analyze_fn or _default_analyze()
        options = build_options(spec, out, time_range_s=time_range_s, options_cls=options_cls,
                                extra=extra_options, thread_scale=thread_scale)
        if not hasattr(options, "threads"):
            limit_threads(task_threads())
        reporter.emit(0, None, "frames", state="started")
        result = fn(spec.video, spec.log, options, progress=reporter)
        outcome = FlightOutcome(status="done", summary=_summary_of(result), worker=worker,
                                elapsed_s=time.monotonic() - t0,
                                frames_total=reporter.frames_total, **base)
        _write_record(out, spec, fp, outcome, outputs)
        reporter.emit(1, 1, "flight", state="done")
        return outcome
    except KeyboardInterrupt:
        raise
    except Exception as e:  # errors are values: the batch goes on
        from tarspot.errors import TarspotError

        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if not isinstance(e, TarspotError):
            msg = f"internal error: {type(e).__name__}: {msg}"
        reporter.emit(1, 1, "flight", state="failed")
        log.info("flight %s failed: %s", spec.flight_id, msg)
        return FlightOutcome(status="failed", error=msg, error_type=type(e).__name__,
                             detail=traceback.format_exc(), worker=worker,
                             elapsed_s=time.monotonic() - t0, **base)
