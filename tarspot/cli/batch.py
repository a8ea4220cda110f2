"""``tarspot batch``: analyze the flights of a manifest on Dask (laptop or cluster)."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import click

from tarspot.cli.common import echo_json, format_table, json_option
from tarspot.errors import InputError

EPILOG = """\b
Examples:
  tarspot batch season.csv --out out/season
  tarspot batch season.toml --workers 2 --out out/season
  tarspot batch season.csv --scheduler tcp://10.0.0.5:8786 --out /shared/out/season
  tarspot batch long.csv --workers 2 --split-s auto --out out/long

\b
Manifest (CSV; TOML: [defaults] + [[flight]] tables with the same keys):
  id,video,log,field,date,camera,time_offset_s
  n1,GX010001.MP4;GX020001.MP4,flight1.bin,north,2026-06-12,hero8-linear,
  s1,GX010002.MP4,flight2.ulg,south,2026-06-12,,0.4

\b
Every other column is an analyze option (camera, space, thresholds, time_offset_s, every_s,
...). Outputs: flights/<id>/ (what `tarspot analyze` writes), fields/<field>/<date>/ (merged
suspects and severity grid), season.csv, flights.csv, suspects.geojson, grid.geojson,
batch.json and report.html (index). A rerun skips complete flights and resumes partial ones.
Needs Dask: pip install "tarspot[dask]".
"""


def _parse_options(pairs: tuple[str, ...]) -> dict[str, str]:
    out: dict[str, str] = {}
    for p in pairs:
        if "=" not in p:
            raise InputError(f"--option {p!r}: expected KEY=VALUE")
        k, v = p.split("=", 1)
        if not k.strip():
            raise InputError(f"--option {p!r}: empty key")
        out[k.strip()] = v.strip()
    return out


def _parse_split(value: str | None) -> float | str | None:
    if value is None:
        return None
    if value.strip().lower() == "auto":
        return "auto"
    try:
        v = float(value)
    except ValueError:
        raise InputError(f"--split-s: expected seconds or 'auto', got {value!r}") from None
    if not v >= 1.0:
        raise InputError(f"--split-s: segments must be at least 1 s, got {value}")
    return v


def _quiet_dask(verbose: int) -> None:
    """Dask logs cluster start/stop at INFO through its own handlers: keep that for -vv."""
    import logging

    level = logging.INFO if verbose >= 2 else (logging.WARNING if verbose == 1 else logging.ERROR)
    for name in ("distributed", "dask", "tornado", "bokeh"):
        logging.getLogger(name).setLevel(level)
    for name in list(logging.root.manager.loggerDict):
        if name.startswith(("distributed.", "dask.")):
            logging.getLogger(name).setLevel(level)


class _StatusLine:
    """Renders :class:`tarspot.batch.BatchStatus` through a ProgressBar on stderr."""

    def __init__(self, enabled: bool) -> None:
        from tarspot.progress import ProgressBar

        self.bar = ProgressBar("batch", enabled=enabled)
        self.enabled = enabled
        self._last = 0.0

    def status(self, st: Any) -> None:
        self.bar.label = st.line()
        self.bar(st.flights_progress, st.flights_total, "flights")

    def flight(self, o: Any) -> None:
        if not self.enabled:
            return
        if o.status == "failed":
            msg = f"failed  {o.flight_id}: {o.error}"
        elif o.status == "skipped":
            msg = f"up to date  {o.flight_id}"
        else:
            s = o.summary or {}
            n = s.get("n_suspects", s.get("suspects"))
            msg = f"done  {o.flight_id} ({o.elapsed_s:.0f} s" + (f", {n} suspects)" if n is not None else ")")
        if self.bar._tty and self.bar._shown:
            sys.stderr.write("\r\x1b[K")
        click.echo(f"batch: {msg}", err=True)

    def close(self) -> None:
        self.bar.close()


@click.command("batch", epilog=EPILOG)
@click.argument("manifest", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Batch output folder [default: tarspot-out/<manifest name>].")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Start a local Dask cluster with N single-threaded worker processes "
                   "[default: one per CPU].")
@click.option("--scheduler", default=None, metavar="tcp://HOST:8786",
              help="Attach to a running Dask scheduler (default: $DASK_SCHEDULER_ADDRESS if set).")
@click.option("--split-s", default=None, metavar="SECONDS|auto",
              help="Split videos longer than 1.5x this into segments of about this length, "
                   "analyzed as separate tasks and merged in order (few long flights on many "
                   "workers); 'auto' splits only the flights whose split balances the work over "
                   "the workers. A split flight can differ from `tarspot analyze` at segment "
                   "boundaries.")
@click.option("--option", "options", multiple=True, metavar="KEY=VALUE",
              help="Analyze option for every flight (manifest values win), e.g. --option space=hsv.")
@click.option("--no-dashboard", is_flag=True, help="Do not serve the Dask dashboard locally.")
@click.option("--overwrite", is_flag=True,
              help="Recompute every flight even when its outputs are complete (and allow a "
                   "non-batch --out folder).")
@json_option
def command(manifest: Path, out_dir: Path | None, workers: int | None, scheduler: str | None,
            split_s: str | None, options: tuple[str, ...], no_dashboard: bool,
            overwrite: bool, as_json: bool) -> None:
    """Analyze every flight of MANIFEST on Dask, then merge them per field and date.

    One Dask task per flight runs the same analysis as `tarspot analyze`; a failed flight is
    reported and the others go on. Without --scheduler a LocalCluster is started on this machine;
    with it (or DASK_SCHEDULER_ADDRESS) the batch runs on that cluster, whose workers must see
    the videos, logs and --out folder under the same paths (shared storage).
    """
    from tarspot.batch.cluster import open_client, require_dask
    from tarspot.cli.main import verbosity

    require_dask()
    from tarspot.batch.engine import run_batch
    from tarspot.batch.manifest import read_manifest

    verb = verbosity()
    _quiet_dask(verb.verbose)
    split = _parse_split(split_s)
    m = read_manifest(manifest, defaults=_parse_options(options))
    out = out_dir if out_dir is not None else Path("tarspot-out") / manifest.stem
    line = _StatusLine(verb.progress)
    t0 = time.monotonic()
    with open_client(workers=workers, scheduler=scheduler, dashboard=not no_dashboard) as (
        client, info):
        if verb.progress:
            where = "local cluster" if info.local else "cluster"
            click.echo(f"batch: {len(m)} flights on {where} {info.address} "
                       f"({info.n_workers} workers, {info.n_threads} threads)", err=True)
            click.echo("batch: dashboard " + (info.dashboard or "not available (pip install bokeh)"),
                       err=True)
        try:
            result = run_batch(m, out, client=client, cluster=info, overwrite=overwrite,
                               split_s=split, on_status=line.status, on_flight=line.flight)
        finally:
            line.close()
    summary = result.summary()
    if as_json:
        echo_json(summary)
    else:
        rows = [r for f in result.fields for r in f.season]
        cols = ["field", "date", "flights", "failed_flights", "cells", "infected_area_m2",
                "cells_sev1", "cells_sev2", "cells_sev3", "suspects", "usable_frac_min"]
        click.echo(format_table(rows, [c for c in cols if not rows or c in rows[0]]))
        click.echo(f"\n{summary['done']} analyzed, {summary['skipped']} up to date, "
                   f"{summary['failed']} failed in {time.monotonic() - t0:.1f} s")
        for f in result.failed:
            click.echo(f"  failed {f.flight_id} ({f.source}): {f.error}")
        for fo in result.fields:
            if fo.status == "failed":
                click.echo(f"  field {fo.field}: merge failed: {fo.error}")
        click.echo(f"outputs: {result.outputs.out_dir}  (index: {result.outputs.report_html})")
    if result.failed or any(f.status == "failed" for f in result.fields):
        n = len(result.failed)
        click.echo(f"tarspot: error: {n} of {len(result.flights)} flights failed "
                   f"(details in {result.outputs.batch_json})", err=True)
        raise click.exceptions.Exit(2)
