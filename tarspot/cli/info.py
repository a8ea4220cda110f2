"""``tarspot info``: describe a flight log or a video."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from tarspot.cli.common import echo_json, format_mapping, format_table, json_option
from tarspot.errors import InputError


def is_video(path: Path) -> bool:
    """True when the file looks like an ISO-BMFF (MP4/MOV) container."""
    with open(path, "rb") as fh:
        head = fh.read(12)
    return len(head) >= 8 and head[4:8] in (b"ftyp", b"moov", b"mdat", b"free", b"wide")


def describe(path: Path) -> dict[str, Any]:
    """The ``info`` dictionary for a log or a video (format detected from content)."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected a log or video file")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: file is empty")
    if is_video(path):
        from tarspot.video.info import describe_video

        return describe_video(path)
    from tarspot.logs import read_flight

    return read_flight(path).summary()


@click.command(
    "info",
    epilog="Examples:\n\n  tarspot info sample_data/flight.log\n\n"
    "  tarspot info sample_data/flight.mp4 --json",
)
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@json_option
def command(paths: tuple[Path, ...], as_json: bool) -> None:
    """Describe flight logs (ULog, DataFlash .bin/.log, MCAP, CSV) or videos (MP4 + GPMF).

    Prints format, vehicle/firmware, duration, start UTC, every stream with its rate and count,
    GPS quality, extent, and whether setpoints and camera triggers exist. For a video: codec,
    resolution, fps, chapters, camera and telemetry streams.
    """
    results = [describe(p) for p in paths]
    if as_json:
        echo_json(results[0] if len(results) == 1 else results)
        return
    for p, info in zip(paths, results):
        click.echo(f"== {p}")
        streams = info.pop("streams", None)
        click.echo(format_mapping(info))
        if isinstance(streams, dict) and streams:
            rows = [{"stream": k, **v} for k, v in streams.items()]
            click.echo("streams:")
            click.echo(format_table(rows))
