"""``tarspot sync``: align a video's clock to a flight log and write a pose per sampled frame."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click

from tarspot.cli.common import echo_json, format_mapping, overwrite_option

EPILOG = """\b
Examples:
  tarspot sync GH010042.MP4 flight.ulg --out frames.csv
  tarspot sync GH010042.MP4 flight.bin --distance 3 --plot sync.png
  tarspot sync clip.mp4 flight.log --method flow --overlap 0.6 --out frames.csv
  tarspot sync GH010042.MP4 flight.log --method manual --time-offset 12.35 --every 0.5

Methods: gps (camera GPSU vs log UTC), gyro (camera GYRO vs log IMU, ~1 ms), flow (optical flow
vs body rates, for videos without telemetry), trigger (log camera triggers matched to frames),
manual (--time-offset S: t_log = t_video + S), auto (default: gps seed refined by gyro or flow).
The alignment is t_log = a * t_video + b; frames.csv holds one row per sampled frame: frame
index, video/log/UTC time, NED position, lat/lon/alt, height above ground, attitude, body rates,
speed and the time to the nearest log sample.
"""


@click.command("sync", epilog=EPILOG)
@click.argument("video", type=click.Path(path_type=Path))
@click.argument("log", type=click.Path(path_type=Path))
@click.option(
    "--method",
    type=click.Choice(["auto", "gps", "gyro", "flow", "trigger", "manual"]),
    default="auto",
    show_default=True,
    help="Alignment method.",
)
@click.option("--time-offset", "time_offset_s", type=float, default=None,
              help="Seconds to add to video time to get log time (manual; seeds auto).")  # fmt: skip
@click.option("--every", "every_s", type=float, default=None,
              help="Keep one frame every S seconds (default 1 s).")  # fmt: skip
@click.option("--distance", "distance_m", type=float, default=None,
              help="Keep a frame every M metres travelled (mapillary-style).")  # fmt: skip
@click.option("--overlap", type=float, default=None,
              help="Keep frames whose ground footprints overlap by at most this fraction.")  # fmt: skip
@click.option("--camera", "camera_spec", default=None,
              help="Camera for --overlap footprints: hero8-linear (default), hero8-wide or a file.")  # fmt: skip
@click.option("--ground-alt", "ground_alt_m", type=float, default=None,
              help="Ground altitude AMSL (m) for agl_m (default: height above home/origin).")  # fmt: skip
@click.option("--out", "-o", "out", type=click.Path(path_type=Path), default=Path("frames.csv"),
              show_default=True, help="CSV with a pose per sampled frame.")  # fmt: skip
@click.option("--no-frames", is_flag=True, help="Only print the alignment; write no CSV.")
@click.option("--plot", "plot", type=click.Path(path_type=Path), default=None,
              help="PNG of the correlation peak and the aligned signals.")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@overwrite_option
def command(
    video: Path,
    log: Path,
    method: str,
    time_offset_s: float | None,
    every_s: float | None,
    distance_m: float | None,
    overlap: float | None,
    camera_spec: str | None,
    ground_alt_m: float | None,
    out: Path,
    no_frames: bool,
    plot: Path | None,
    as_json: bool,
    overwrite: bool,
) -> None:
    """Time-align VIDEO (GoPro chapters joined) to flight LOG and write frames.csv.

    Prints the alignment (offset, drift, residual, method, confidence and what was tried).
    """
    from tarspot.cli.main import verbosity
    from tarspot.errors import InputError, OutputExistsError
    from tarspot.logs import read_flight
    from tarspot.progress import ProgressBar
    from tarspot.sync import align, select_frames
    from tarspot.video import open_video

    for p in (video, log):
        if not p.exists():
            raise InputError(f"{p}: no such file")
    if sum(x is not None for x in (every_s, distance_m, overlap)) > 1:
        raise InputError("give only one of --every, --distance, --overlap")
    if method == "manual" and time_offset_s is None:
        raise InputError("--method manual needs --time-offset SECONDS")
    for name, val in (("--every", every_s), ("--distance", distance_m)):
        if val is not None and not (math.isfinite(val) and val > 0):
            raise InputError(f"{name} must be a positive number (got {val})")
    if overlap is not None and not (0.0 <= overlap < 1.0):
        raise InputError(f"--overlap must be in [0, 1) (got {overlap})")
    if not no_frames and not overwrite and out.exists():
        raise OutputExistsError(f"{out} exists (use --overwrite to replace it)")
    if plot is not None and plot.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"--plot {plot}: use a .png or .jpg file name (the plot is an image)")
    if plot is not None and not overwrite and plot.exists():
        raise OutputExistsError(f"{plot} exists (use --overwrite to replace it)")
    show = verbosity().progress
    v = open_video(video)
    camera = None
    if camera_spec is not None and not no_frames:
        from tarspot.geo.camera import Camera

        # before the (long) log read and alignment, so a typo fails at once
        camera = Camera.load(camera_spec, width=v.width, height=v.height)
    with ProgressBar("reading log", enabled=show) as bar:
        flight = read_flight(log, progress=bar)
    with ProgressBar(f"sync ({method})", enabled=show) as bar:
        al = align(v, flight, method=method, time_offset_s=time_offset_s, progress=bar)

    result: dict[str, Any] = {"video": str(video), "log": str(log), **al.to_dict()}
    result["video_span_s"] = [v.start_s, v.duration_s]
    result["video_span_log_s"] = [float(al.to_log(v.start_s)), float(al.to_log(v.duration_s))]
    if flight.utc_offset_s is not None:
        from tarspot.video.info import _iso

        u = flight.utc_offset_s
        result["video_start_utc"] = _iso(float(al.to_log(v.start_s)) + u)
    if not no_frames:
        if every_s is None and distance_m is None and overlap is None:
            every_s = 1.0
        times = select_frames(
            v,
            flight,
            al,
            every_s=every_s,
            distance_m=distance_m,
            overlap=overlap,
            camera=camera,
            ground_alt_m=ground_alt_m,
        )
        table = frames_table(v, flight, al, times, ground_alt_m=ground_alt_m)
        missing = [
            name
            for name, col in (("attitude", "roll_rad"), ("position", "north_m"))
            if table[col].isna().all()
        ]
        if missing:
            result.setdefault("warnings", []).append(
                f"log has no {' or '.join(missing)}: those columns of {out.name} are empty"
            )
        from tarspot.atomic import atomic_open

        with atomic_open(out, "w", overwrite=True) as fh:
            table.to_csv(fh, index=False, float_format="%.9g")
        result["frames"] = int(len(table))
        result["frames_csv"] = str(out)
    if plot is not None:
        import cv2

        from tarspot.atomic import write_bytes
        from tarspot.sync import sync_plot

        ext = ".jpg" if plot.suffix.lower() in (".jpg", ".jpeg") else ".png"
        ok, buf = cv2.imencode(ext, cv2.cvtColor(sync_plot(al), cv2.COLOR_RGB2BGR))
        if not ok:
            raise InputError(f"could not encode the plot for {plot}")
        write_bytes(plot, buf.tobytes(), overwrite=True)
        result["plot"] = str(plot)
    if as_json:
        echo_json(result)
        return
    summary = {
        "method": al.method,
        "offset_s": round(al.b, 6),
        "drift_ppm": round(al.drift_ppm, 2),
        "residual_ms": None if not math.isfinite(al.residual_s) else round(al.residual_s * 1e3, 3),
        "confidence": round(al.confidence, 3),
        "video_start_log_s": round(result["video_span_log_s"][0], 6),
        "video_start_utc": result.get("video_start_utc"),
    }
    click.echo(format_mapping(summary))
    for n in al.notes:
        click.echo(f"  - {n}")
    if al.confidence < 0.5:
        click.echo("  ! low confidence: check the --plot before trusting frame positions", err=True)
    for w in result.get("warnings", []):
        click.echo(f"  ! {w}", err=True)
    if "frames" in result:
        click.echo(f"wrote {result['frames']} frames to {out}")
    if plot is not None:
        click.echo(f"wrote {plot}")


def frames_table(
    v: Any, flight: Any, al: Any, times: Any, *, ground_alt_m: float | None = None
) -> Any:
    """frames.csv rows: frame_index, times (video, log, UTC) and the pose columns."""
    import numpy as np
    import pandas as pd

    from tarspot.sync import frame_poses

    poses = frame_poses(flight, al, times, ground_alt_m=ground_alt_m)
    ft = v.frame_times()
    idx = np.clip(np.searchsorted(ft, np.asarray(times) - 1e-6), 0, max(len(ft) - 1, 0))
    poses.insert(0, "frame_index", idx.astype(np.int64))
    if flight.utc_offset_s is not None:
        utc = pd.to_datetime(poses["t_log_s"] + flight.utc_offset_s, unit="s", utc=True)
        poses.insert(3, "utc", utc.dt.strftime("%Y-%m-%dT%H:%M:%S.%fZ"))
    return poses
