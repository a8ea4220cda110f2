"""``tarspot analyze``: video + flight log -> suspects, severity grid, flight quality, report."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from tarspot.cli.common import echo_json, json_option, overwrite_option

EPILOG = """\b
Examples:
  tarspot analyze sample_data/flight.mp4 sample_data/flight.log
  tarspot analyze GH010042.MP4 00000042.BIN --out maps/field7 --cell 5 --grid-align track
  tarspot analyze flight.mp4 flight.ulg --reference circle:r=5,period=360,z=2.3 --json
  tarspot analyze flight.mp4 flight.log --sync manual --time-offset 12.48 --canopy-height 2.2
"""


def _float_list(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
    try:
        parts = tuple(float(x) for x in value.split(","))
    except ValueError:
        raise click.BadParameter("expected comma-separated numbers") from None
    return parts


@click.command("analyze", epilog=EPILOG)
@click.argument("video", type=click.Path(path_type=Path))
@click.argument("log", type=click.Path(path_type=Path))
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path),
              help="Output folder [default: tarspot-out/<video name>/].")
@overwrite_option
@click.option("--no-resume", is_flag=True, help="Ignore a checkpoint left by an interrupted run.")
@click.option("--sync", default="auto", show_default=True,
              type=click.Choice(["auto", "gps", "gyro", "flow", "trigger", "manual"]),
              help="How to align the video clock to the log.")
@click.option("--time-offset", type=float, help="Log time of video time 0 (s): manual sync / auto seed.")
@click.option("--every", "every_s", type=float, help="Candidate frame every N seconds [default 0.2].")
@click.option("--distance", "distance_m", type=float, help="Candidate frame every N metres flown.")
@click.option("--overlap", type=float, help="Candidate frames with at most this footprint overlap (0..1).")
@click.option("--keyframes-only/--all-frames", "keyframes_only", default=None,
              help="Decode only keyframes (fast) [default: automatic].")
@click.option("--time-range", nargs=2, type=float, help="Analyze only video times A..B (s).")
@click.option("--max-blur", type=float, default=0.5, show_default=True,
              help="Drop frames whose sharpness is below this fraction of the rolling per-scene baseline (0..1 typical).")
@click.option("--blur-window", "blur_window_s", type=float, default=5.0, show_default=True,
              help="Rolling sharpness baseline window (s).")
@click.option("--thin-cell", "thin_cell_m", type=float,
              help="Keep the sharpest frame per ground cell of this size (m); 0 = off [default: auto].")
@click.option("--space", default="lab", show_default=True,
              help="Threshold set (colour space or set name) that drives the map.")
@click.option("--thresholds", help="Threshold sets: TOML/createMask.m file, folder or names [default: the paper's four].")
@click.option("--min-area", "min_area_px", type=int, default=4, show_default=True, help="Smallest blob (pixels).")
@click.option("--camera", default="hero8-linear", show_default=True,
              help="Lens: hero8-linear, hero8-wide, or a TOML/JSON/Gyroflow file.")
@click.option("--ground-alt", "ground_alt_m", type=float, help="Ground altitude AMSL (m) [default: log's relative altitude].")
@click.option("--canopy-height", "canopy_height_m", type=float, default=0.0, show_default=True,
              help="Height of the target leaves above ground (m).")
@click.option("--gps-sigma", "gps_sigma_m", type=float, help="GNSS error per axis (m) [default: from fix type, 1.27].")
@click.option("--canopy-radius", "canopy_radius_m", type=float, default=0.4, show_default=True,
              help="Count dry pixels only within this distance of green plants (m); 0 = everywhere.")
@click.option("--max-off-nadir", "max_off_nadir_deg", type=float, default=60.0, show_default=True,
              help="Ignore blobs seen further than this from the vertical (deg).")
@click.option("--cell", "cell_m", type=float, default=5.0, show_default=True, help="Severity grid cell (m).")
@click.option("--grid-align", default="north", show_default=True, help="Grid orientation: north, track or degrees.")
@click.option("--severity", "severity_limits", callback=_float_list,
              help="Dry-area fractions for classes 1,2,3 [default 0.001,0.01,0.05].")
@click.option("--severity-background", "severity_background_k", type=float, default=0.0, show_default=True,
              help="Class 1 starts at this multiple of the survey's background dry fraction "
                   "(colour false positives on soil); 0 = fixed limits.")
@click.option("--grid-min-area", "grid_min_area_m2", type=float, default=0.002, show_default=True,
              help="Grid counts dry pixels only of blobs at least this large on the ground (m², nadir GSD).")
@click.option("--full-looks-only", is_flag=True,
              help="Grid dry share from frames that saw >= 1/4 of a cell (border slivers left out).")
@click.option("--link-max", "link_max_m", type=float, default=2.5, show_default=True,
              help="Never merge detections further apart than this into one suspect (m).")
@click.option("--reference", help="Tracking reference: circle:r=5,period=360,z=2.3 or a CSV [default: setpoints].")
@click.option("--tracking-window", nargs=2, type=float,
              help="Score IAE/J only between log times A and B (s), e.g. the tracking phase.")
@click.option("--thumbnails", type=int, default=12, show_default=True, help="Top suspects shown with a picture.")
@click.option("--workers", type=click.IntRange(1, 64), default=2, show_default=True,
              help="Threads: 2 decodes in one while the other segments; 1 runs everything inline.")
@click.option("--threads", type=click.IntRange(1, 1024), default=None,
              help="CPU thread budget of the decoder, OpenCV and numba [default: all cores].")
@click.option("--no-report", is_flag=True, help="Skip report.html.")
@json_option
def command(video: Path, log: Path, out_dir: Path | None, overwrite: bool, no_resume: bool,
            time_range: tuple[float, float] | None, tracking_window: tuple[float, float] | None,
            no_report: bool, as_json: bool, **kw: Any) -> None:
    """Map suspect dry-leaf (tar spot) plants and report flight quality from a GoPro video + log.

    Aligns the video to the Pixhawk log, samples and sharpness-screens frames, segments them in all
    four colour spaces, georeferences the dry-leaf blobs and writes suspects, a 5 m severity grid,
    the flight track and footprints (GeoJSON, CSV + WKT, KML), frames.csv, quality.json and a
    self-contained offline report.html. An interrupted run resumes from its checkpoint.
    """
    from tarspot.cli.main import verbosity
    from tarspot.pipeline import AnalyzeOptions, analyze
    from tarspot.progress import ProgressBar

    if kw.get("severity_limits") is None:
        kw.pop("severity_limits")
    opts = AnalyzeOptions(
        out_dir=str(out_dir) if out_dir else None,
        overwrite=overwrite,
        resume=not no_resume,
        time_range_s=(float(time_range[0]), float(time_range[1])) if time_range else None,
        tracking_window_s=(float(tracking_window[0]), float(tracking_window[1])) if tracking_window else None,
        report=not no_report,
        **{k.replace("time_offset", "time_offset_s"): v for k, v in kw.items()},
    )
    with ProgressBar("analyze", enabled=verbosity().progress) as bar:
        result = analyze(video, log, opts, progress=bar)
    s = result.summary
    if as_json:
        echo_json(s)
        return
    click.echo(f"suspects: {s['suspects']} ({s['suspects_confirmed']} confirmed)")
    click.echo(f"infected cells: {s['infected_cells']} of {s['grid_cells']} ({s['cell_m']:g} m grid)")
    if opts.canopy_height_m == 0:
        # the default puts the leaves on the ground: over a grown crop every offset from the
        # nadir point is then too long by AGL / (AGL - leaf height), 1.3-1.5x at 4-6 m over maize
        click.echo("positions: leaves taken at ground level; over a grown crop give their height "
                   "(--canopy-height M)")
    click.echo(f"frames: {s['frames_sampled']} sampled, {s['frames_kept']} analyzed, "
               f"{s['frames_blurred']} too blurred, {s['frames_failed']} failed to decode")
    click.echo(f"flight quality: {s['quality_headline']}")
    from tarspot.quality import format_tables, quality_tables

    click.echo(format_tables(quality_tables(result.quality)))
    q = result.quality
    if q.controls:
        click.echo(f"(J in the log's control unit: {q.controls[0].unit or 'unknown'}; "
                   f"logged at {q.controls[0].rate_hz:.0f} Hz)")
    if not q.tracking:
        click.echo(q.tracking_note)
    for w in s["warnings"]:
        click.echo(f"warning: {w}", err=True)
    click.echo(f"outputs: {result.out_dir}/ (open report.html)")
