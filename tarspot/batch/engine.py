"""Running a batch on a Dask client: submit one task per flight, a reduce per field, then the index.

The same code path serves a LocalCluster and a remote scheduler: :func:`run_batch` only talks to a
``distributed.Client``. Tasks read inputs and write outputs by path, so on a cluster the manifest's
paths and ``out_dir`` must be on storage every worker (and this client) sees under the same path.

Keys are deterministic within a run (``tarspot-flight-<id>-<fingerprint>-<run token>``), so a retry
or resubmission reuses one task instead of duplicating it; tasks are submitted with ``pure=False``
(an explicit key, never a hash of the arguments).
"""

from __future__ import annotations

import datetime as _dt
import logging
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tarspot.batch import segments as seg
from tarspot.batch.cluster import ClusterInfo
from tarspot.batch.manifest import FlightSpec, Manifest
from tarspot.batch.reduce import (
    BatchOutputs,
    FieldOutcome,
    field_dir_name,
    reduce_field,
    write_batch_outputs,
)
from tarspot.batch.tasks import PROGRESS_TOPIC, FlightOutcome, is_complete, run_flight
from tarspot.errors import OutputExistsError
from tarspot.progress import ProgressFn

log = logging.getLogger(__name__)


@dataclass
class BatchStatus:
    """Live counts for a progress display (updated from worker events and finished tasks)."""

    flights_total: int
    flights_done: int = 0
    flights_failed: int = 0
    flights_skipped: int = 0
    frames_done: float = 0.0
    frames_total: float = 0.0
    running: dict[str, float] = field(default_factory=dict)
    """Share (0..1) of its candidate frames each unfinished, started flight has done."""

    @property
    def flights_finished(self) -> int:
        return self.flights_done + self.flights_failed + self.flights_skipped

    @property
    def flights_progress(self) -> float:
        """Finished flights plus the done share of the running ones (for a progress bar)."""
        return self.flights_finished + sum(self.running.values())

    def line(self) -> str:
        fr = f"frames {self.frames_done:.0f}"
        if self.frames_total:
            fr += f"/{self.frames_total:.0f}"
        extra = f", {self.flights_failed} failed" if self.flights_failed else ""
        extra += f", {self.flights_skipped} up to date" if self.flights_skipped else ""
        return f"flights {self.flights_finished}/{self.flights_total}{extra}; {fr}"


@dataclass(frozen=True)
class BatchResult:
    """Everything a batch produced.

    Attributes
    ----------
    flights : tuple of FlightOutcome
        One per manifest flight, in manifest order.
    fields : tuple of FieldOutcome
        One per field, in order of first appearance.
    outputs : BatchOutputs
        Batch-level files.
    cluster : ClusterInfo or None
        What the batch ran on.
    elapsed_s : float
        Wall time.
    flights_elapsed_s : float
        Wall time until the last flight finished (the rest is field merges and batch outputs).
    """

    flights: tuple[FlightOutcome, ...]
    fields: tuple[FieldOutcome, ...]
    outputs: BatchOutputs
    cluster: ClusterInfo | None
    elapsed_s: float
    flights_elapsed_s: float = 0.0

    @property
    def failed(self) -> tuple[FlightOutcome, ...]:
        return tuple(o for o in self.flights if not o.ok)

    def summary(self) -> dict[str, Any]:
        """A JSON-able summary (what ``tarspot batch --json`` prints)."""
        return {
            "out_dir": str(self.outputs.out_dir),
            "flights": len(self.flights),
            "done": sum(o.status == "done" for o in self.flights),
            "skipped": sum(o.status == "skipped" for o in self.flights),
            "failed": len(self.failed),
            "failures": [{"flight_id": o.flight_id, "source": o.source, "error": o.error}
                         for o in self.failed],
            "fields": [{"field": f.field, "status": f.status, "error": f.error,
                        "season": list(f.season)} for f in self.fields],
            "report": str(self.outputs.report_html),
            "elapsed_s": round(self.elapsed_s, 2),
            "flights_elapsed_s": round(self.flights_elapsed_s, 2),
            "cluster": None if self.cluster is None else {
                "address": self.cluster.address, "local": self.cluster.local,
                "workers": self.cluster.n_workers, "dashboard": self.cluster.dashboard},
        }


BATCH_MARK = "batch.json"


def _check_out_dir(out_dir: Path, *, overwrite: bool) -> None:
    """A batch folder is reused (rerun = resume); a foreign non-empty folder needs --overwrite."""
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise OutputExistsError(f"{out_dir} exists and is not a folder")
    entries = [p for p in out_dir.iterdir() if not p.name.startswith(".")]
    ours = (out_dir / BATCH_MARK).is_file() or (out_dir / "flights").is_dir()
    if entries and not ours and not overwrite:
        raise OutputExistsError(
            f"{out_dir} exists and is not a tarspot batch folder (use --overwrite to write into it)"
        )


def flight_key(spec: FlightSpec, fingerprint: str, token: str) -> str:
    """The Dask key of a flight's task: named by flight, inputs and batch run.

    Within a run the key is fixed, so Dask's retries after a lost worker and any resubmission
    reuse one task; a new run (another token) never picks up a result an earlier run left on a
    long-lived scheduler (e.g. before ``--overwrite`` or after outputs were deleted).
    """
    return f"tarspot-flight-{spec.flight_id}-{fingerprint[:10]}-{token}"


def run_batch(
    manifest: Manifest,
    out_dir: str | Path,
    *,
    client: Any,
    cluster: ClusterInfo | None = None,
    overwrite: bool = False,
    split_s: float | str | None = None,
    progress: ProgressFn | None = None,
    on_status: Callable[[BatchStatus], None] | None = None,
    on_flight: Callable[[FlightOutcome], None] | None = None,
    flight_fn: Callable[..., FlightOutcome] = run_flight,
) -> BatchResult:
    """Analyze every flight of ``manifest`` on ``client``, reduce per field, write the batch index.

    Parameters
    ----------
    manifest : Manifest
        Flights to run (:func:`tarspot.batch.read_manifest`).
    out_dir : path
        Batch folder: ``flights/<id>/`` (analyze outputs + ``flight.json``), ``fields/<field>/``,
        and the batch-level files. A rerun into the same folder skips complete flights and lets
        analyze resume partial ones from their checkpoints.
    client : distributed.Client
        Where to run (:func:`tarspot.batch.open_client`).
    overwrite : bool
        Recompute every flight even when complete; allow writing into a non-batch folder.
    split_s : float or "auto", optional
        Split each video longer than ``1.5 × split_s`` into segments of about ``split_s`` seconds,
        analyzed as separate tasks and merged in order (needs ``AnalyzeOptions.time_range_s``).
        ``"auto"``: split only the flights whose split balances the tasks over the cluster's
        worker threads (:func:`tarspot.batch.segments.auto_pieces`), if any. A split flight
        equals the unsplit one except at segment boundaries (docs/scale.md).
    progress : callable, optional
        ``progress(frames_done, frames_total, "frames")`` across all workers.
    on_status, on_flight : callable, optional
        Called with the live :class:`BatchStatus` (throttled by the caller) and with each flight's
        outcome as it finishes.
    flight_fn : callable
        The per-flight task (default :func:`tarspot.batch.tasks.run_flight`; tests substitute a
        trivial one with the same signature).
    """
    from distributed import as_completed

    t0 = time.monotonic()
    out = Path(out_dir).resolve()
    _check_out_dir(out, overwrite=overwrite)
    (out / "flights").mkdir(parents=True, exist_ok=True)
    token = uuid.uuid4().hex[:12]
    status = BatchStatus(flights_total=len(manifest.flights))
    lock = threading.RLock()

    def notify() -> None:
        if progress is not None:
            progress(status.frames_done, status.frames_total or None, "frames")
        if on_status is not None:
            on_status(status)

    per_task: dict[str, tuple[float, float | None]] = {}
    task_flight: dict[str, str] = {}
    finished: set[str] = set()

    def on_event(event: Any) -> None:
        _, msg = event if isinstance(event, tuple) and len(event) == 2 else (None, event)
        if not isinstance(msg, dict) or msg.get("token") != token:
            return
        with lock:
            if msg.get("unit") == "frames":
                per_task[str(msg.get("task"))] = (float(msg.get("done") or 0.0),
                                                  msg.get("total"))
                task_flight[str(msg.get("task"))] = str(msg.get("flight"))
                status.frames_done = sum(d for d, _ in per_task.values())
                status.frames_total = sum(t for _, t in per_task.values() if t)
                fid = str(msg.get("flight"))
                if fid not in finished:
                    mine = [v for k, v in per_task.items() if task_flight.get(k) == fid]
                    tot = sum(t or 0.0 for _, t in mine)
                    status.running[fid] = min(sum(d for d, _ in mine) / tot, 1.0) if tot else 0.0
            notify()

    subscribed = False
    try:
        client.subscribe_topic(PROGRESS_TOPIC, on_event)
        subscribed = True
    except Exception:  # an old scheduler without events: counts of flights still work
        log.debug("cannot subscribe to progress events", exc_info=True)

    outcomes: dict[str, FlightOutcome] = {}
    flight_futures: dict[str, Any] = {}
    plans: dict[str, list[tuple[float, float]] | None] = {}
    try:
        todo: list[FlightSpec] = []
        for spec in manifest.flights:
            fdir = out / "flights" / spec.flight_id
            rec = None if overwrite else is_complete(fdir, spec.fingerprint())
            if rec is not None:
                outcomes[spec.flight_id] = FlightOutcome(
                    flight_id=spec.flight_id, field=spec.field, date=spec.date,
                    status="skipped", out_dir=str(fdir), summary=rec.get("summary"),
                    source=spec.source, worker=rec.get("worker"))
            else:
                todo.append(spec)
        if todo:
            from tarspot.batch.worker import register_warm_up

            register_warm_up(client, [s.option_dict().get("thresholds") for s in todo])
        spans: dict[str, tuple[float, float, tuple[float, ...]] | None] = {}
        pieces: dict[str, int] = {}
        split_len: float | None = None
        if split_s == "auto":
            spans = {s.flight_id: seg.video_duration_s(s) for s in todo}
            threads = int(sum(client.nthreads().values())) or 1
            durations = [(spans[s.flight_id] or (0.0,))[0] for s in todo]
            pieces = dict(zip((s.flight_id for s in todo), seg.auto_pieces(durations, threads)))
            log.info("auto split over %d worker threads: %s", threads, ", ".join(
                f"{fid} in {n}" for fid, n in pieces.items() if n > 1) or "no split")
        elif split_s is not None:
            split_len = float(split_s)
            spans = {s.flight_id: seg.video_duration_s(s) for s in todo}
        for spec in todo:
            n = pieces.get(spec.flight_id, 1)
            plans[spec.flight_id] = (
                seg.plan_for(spec, split_len, spans.get(spec.flight_id), pieces=n)
                if (split_len or n > 1) else None)
        # Longest task first: submitted in that order (a cluster with free slots starts tasks
        # as they arrive) and with that Dask priority (a saturated one runs its queue by it).
        # Sizes are the videos' durations where known (a split), else their bytes; a split
        # flight's segments count their share; equal sizes keep the manifest order.
        sizes = {s.flight_id: _task_size(s, spans.get(s.flight_id)) for s in todo}

        def piece(s: FlightSpec) -> float:
            return sizes[s.flight_id] / max(1, len(plans[s.flight_id] or ()))

        order = sorted(todo, key=lambda s: -piece(s))
        # A task expected to run while other worker slots have nothing left (the last of three
        # flights on two workers, a lone flight) may use their threads too.
        n_tasks = [len(plans[s.flight_id] or ()) or 1 for s in order]
        slots = int(sum(client.nthreads().values())) or 1
        scales = iter(seg.tail_thread_scales(
            [piece(s) for s, n in zip(order, n_tasks) for _ in range(n)], slots))
        for spec, n in zip(order, n_tasks):
            fdir = out / "flights" / spec.flight_id
            fp = spec.fingerprint()
            plan = plans[spec.flight_id]
            key = flight_key(spec, fp, token)
            mine = [next(scales) for _ in range(n)]
            if plan:
                flight_futures[spec.flight_id] = seg.submit_split(
                    client, spec, str(fdir), plan, token=token, force=overwrite, key=key,
                    size=sizes[spec.flight_id], thread_scales=mine)
            else:
                kw = {"thread_scale": mine[0]} if mine[0] > 1 else {}
                flight_futures[spec.flight_id] = client.submit(
                    flight_fn, spec, str(fdir), token=token, task_key=key, force=overwrite,
                    key=key, pure=False, priority=seg.size_priority(sizes[spec.flight_id]),
                    **kw)
        with lock:
            for o in outcomes.values():
                status.flights_skipped += 1
                if on_flight:
                    on_flight(o)
            notify()
        # One reduce per field, submitted now with the flight futures as dependencies, so a field
        # is merged as soon as its own flights are done.
        field_futures: dict[str, Any] = {}
        fields = manifest.fields()
        for name, specs in fields.items():
            deps = [flight_futures.get(s.flight_id, outcomes.get(s.flight_id)) for s in specs]
            key = "tarspot-field-" + field_dir_name(name) + "-" + token
            field_futures[name] = client.submit(
                _reduce_task, name, deps, str(out / "fields" / field_dir_name(name)),
                force=overwrite, key=key, pure=False)
        by_future = {f.key: fid for fid, f in flight_futures.items()}
        for fut in as_completed(list(flight_futures.values()), loop=client.loop):
            fid = by_future[fut.key]
            try:
                o = fut.result()
            except Exception as e:  # the task itself crashed (e.g. KilledWorker after retries)
                spec = next(s for s in manifest.flights if s.flight_id == fid)
                o = FlightOutcome(flight_id=fid, field=spec.field, date=spec.date,
                                  status="failed", out_dir=str(out / "flights" / fid),
                                  error=f"task failed on the cluster: {type(e).__name__}: {e}",
                                  error_type=type(e).__name__, source=spec.source)
            outcomes[fid] = o
            with lock:
                finished.add(fid)
                status.running.pop(fid, None)
                if o.status == "failed":
                    status.flights_failed += 1
                elif o.status == "skipped":
                    status.flights_skipped += 1
                else:
                    status.flights_done += 1
                if o.ok:
                    # a finished flight counts all its frames even if the last event was dropped
                    for k in [k for k in per_task if task_flight.get(k) == fid]:
                        d, t = per_task[k]
                        per_task[k] = (t or d, t)
                    status.frames_done = sum(d for d, _ in per_task.values())
                if on_flight:
                    on_flight(o)
                notify()
        t_flights = time.monotonic() - t0
        field_outcomes = []
        for name, fut in field_futures.items():
            try:
                try:
                    field_outcomes.append(fut.result())
                    continue
                except Exception:
                    # A flight task that crashed (not a flight error, which is a value) takes its
                    # field's reduce down with it: merge again from the outcomes as values.
                    deps = [outcomes[s.flight_id] for s in fields[name]]
                    fut = client.submit(
                        _reduce_task, name, deps,
                        str(out / "fields" / field_dir_name(name)), force=overwrite,
                        key="tarspot-field-" + field_dir_name(name) + "-" + token + "-again",
                        pure=False)
                    field_outcomes.append(fut.result())
            except Exception as e:
                field_outcomes.append(FieldOutcome(
                    field=name, status="failed", out_dir=str(out / "fields" / field_dir_name(name)),
                    error=f"reduce task failed on the cluster: {type(e).__name__}: {e}"))
    finally:
        if subscribed:
            try:
                client.unsubscribe_topic(PROGRESS_TOPIC)
            except Exception:
                log.debug("unsubscribe failed", exc_info=True)
    flights_in_order = tuple(outcomes[s.flight_id] for s in manifest.flights)
    elapsed = time.monotonic() - t0
    meta = {
        "manifest": str(manifest.path),
        "out_dir": str(out),
        "cluster": cluster.address if cluster else None,
        "workers": cluster.n_workers if cluster else None,
        "dashboard": cluster.dashboard if cluster else None,
        "split_s": split_s,
        "segments": {fid: len(p) for fid, p in plans.items() if p},
        "finished_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "elapsed_s": round(elapsed, 2),
        "flights_elapsed_s": round(t_flights, 2),
    }
    outputs = write_batch_outputs(out, flights_in_order, field_outcomes, meta=meta)
    return BatchResult(flights=flights_in_order, fields=tuple(field_outcomes), outputs=outputs,
                       cluster=cluster, elapsed_s=time.monotonic() - t0,
                       flights_elapsed_s=t_flights)


def _task_size(spec: FlightSpec, span: tuple[float, float, tuple[float, ...]] | None) -> float:
    """A flight's work estimate for ordering the tasks: video seconds if known, else MB."""
    if span is not None:
        return float(span[0])
    try:
        return sum(p.stat().st_size for p in spec.videos) / 1e6
    except OSError:
        return 0.0


def _reduce_task(field: str, deps: Sequence[FlightOutcome], field_dir: str, *,
                 force: bool) -> FieldOutcome:
    """Dask wrapper: the dependencies arrive resolved as FlightOutcome values."""
    return reduce_field(field, list(deps), field_dir, force=force)
