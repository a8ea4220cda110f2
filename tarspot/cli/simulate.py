"""``tarspot simulate``: fly a simulated survey and write real-format logs, truth and video."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from tarspot.cli.common import dumps, echo_json, format_mapping, json_option, overwrite_option
from tarspot.errors import InputError, OutputExistsError

EPILOG = """Examples:

\b
  tarspot simulate --out flight.bin
  tarspot simulate --scenario matched --controller pd --seed 3 --out pd.ulg --truth truth.csv
  tarspot simulate --trajectory survey --scenario full --out survey.bin --summary run.json \\
      --video survey.mp4 --truth-geojson plants.geojson
  tarspot simulate --compare --runs 10 --scenario matched --out compare.md
"""


def _autopilot_for(path: Path, given: str | None) -> str:
    if given:
        return given
    return "px4" if path.suffix.lower() in (".ulg", ".mcap") else "ardupilot"


def _check_new(paths: list[Path | None], overwrite: bool) -> None:
    if overwrite:
        return
    for p in paths:
        if p is not None and p.exists():
            raise OutputExistsError(f"{p} exists (use --overwrite to replace it)")


def _check_video_options(kw: dict[str, Any]) -> None:
    """Validate the renderer's options before simulating, so a typo does not cost a simulation
    and leave a half set of outputs (the log written, no video) behind."""
    import math

    from tarspot.geo.camera import Camera
    from tarspot.sim.field import FieldConfig

    if Path(kw["video"]).suffix.lower() not in (".mp4", ".mov"):
        raise InputError(f"--video {kw['video']}: use an .mp4 (or .mov) file name")
    fps = kw["fps"]
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"--fps must be a positive number of frames per second (got {fps})")
    chapter_s = kw["chapter_s"]
    if chapter_s is not None:
        if not (math.isfinite(chapter_s) and chapter_s > 0):
            raise InputError(f"--chapter-s must be positive seconds (got {chapter_s})")
        from tarspot.video.gopro_write import chapter_path

        chapter_path(kw["video"], 1)  # a GoPro name is needed to number the chapters
    cam = Camera.load(kw["camera"], resolution=kw["resolution"])
    if cam.width % 2 or cam.height % 2:
        raise InputError(
            f"--resolution must be even for H.264 4:2:0 (got {cam.width}x{cam.height})"
        )
    FieldConfig.load(kw["field_spec"])


def write_truth(truth: Any, path: Path, *, overwrite: bool = True) -> Path:
    """Truth table as CSV (any other suffix than .parquet) or Parquet."""
    from tarspot.atomic import atomic_open, atomic_path
    from tarspot.errors import DependencyError

    if path.suffix.lower() in (".parquet", ".pq"):
        try:
            with atomic_path(path, overwrite=overwrite) as tmp:
                truth.to_parquet(tmp, index=False)
        except ImportError:
            raise DependencyError(
                "writing Parquet needs pyarrow (pip install pyarrow); or use a .csv truth path"
            ) from None
        return path
    with atomic_open(path, "w", overwrite=overwrite) as fh:
        truth.to_csv(fh, index=False, float_format="%.9g")
    return path


@click.command("simulate", epilog=EPILOG)
@click.option("--controller", type=click.Choice(["backstepping", "pd"]), default=None,
              help="Controller (default: the scenario's, backstepping).")  # fmt: skip
@click.option("--variant", type=click.Choice(["printed", "consistent"]), default=None,
              help="Backstepping law: as printed (typos fixed) or Lyapunov-consistent.")  # fmt: skip
@click.option("--gains", default=None, metavar="PRESET|FILE",
              help="Backstepping gains: table1 (diverges at T=0.01 s), table1-beta3fix, retuned, or a TOML.")  # fmt: skip
@click.option("--sign", type=click.Choice(["sgn", "sat", "tanh"]), default=None,
              help="Robust sign term.")  # fmt: skip
@click.option("--p-source", type=click.Choice(["nominal", "commanded", "lowpass"]), default=None,
              help="The p = g + u_z used by the x/y laws (nominal: g).")  # fmt: skip
@click.option("--scenario", "scenario_spec", default="full", show_default=True,
              metavar="PRESET|FILE", help="nominal, matched, wind, gps, full, or a scenario TOML.")  # fmt: skip
@click.option("--trajectory", default=None, metavar="circle|survey|FILE",
              help="The paper's circle, a lawnmower survey, or a waypoint CSV.")  # fmt: skip
@click.option("--duration", type=float, default=None, metavar="S",
              help="Simulated seconds (default: the whole mission incl. take-off and landing).")  # fmt: skip
@click.option("--seed", type=int, default=None, help="Random seed (default: the scenario's).")
@click.option("--perfect-state", is_flag=True, help="Feed the controller the true state.")
@click.option("--out", "out", type=click.Path(path_type=Path), default=None,
              help="Flight log (.bin/.log/.ulg/.mcap/.csv); with --compare a .md report.")  # fmt: skip
@click.option("--autopilot", type=click.Choice(["ardupilot", "px4"]), default=None,
              help="Whose log to write (default from the extension: .ulg/.mcap px4, else ardupilot).")  # fmt: skip
@click.option("--truth", type=click.Path(path_type=Path), default=None,
              help="Truth table (true state, estimate, reference, commands, wind): .csv or .parquet.")  # fmt: skip
@click.option("--summary", type=click.Path(path_type=Path), default=None,
              help="Run summary JSON (config, seed, versions, metrics).")  # fmt: skip
@click.option("--compare", is_flag=True, help="BS vs PD over --runs seeds (Tables 2-3 layout).")
@click.option("--runs", type=click.IntRange(1, 1000), default=10, show_default=True)
@click.option("--video", type=click.Path(path_type=Path), default=None,
              help="Also render a GoPro-like MP4 of the flight.")  # fmt: skip
@click.option("--field", "field_spec", default=None, help="Field TOML for the renderer.")
@click.option("--camera", default="hero8-linear", show_default=True,
              help="hero8-linear, hero8-wide or a lens file.")  # fmt: skip
@click.option("--resolution", default="720p", show_default=True)
@click.option("--fps", type=float, default=29.97, show_default=True)
@click.option("--clock-offset", type=float, default=0.0, show_default=True, metavar="S",
              help="Camera clock offset against the log clock.")  # fmt: skip
@click.option("--clock-drift-ppm", type=float, default=0.0, show_default=True, metavar="P")
@click.option("--truth-geojson", type=click.Path(path_type=Path), default=None,
              help="Ground truth of diseased plants (from the renderer).")  # fmt: skip
@click.option("--no-gpmf", is_flag=True, help="Plain MP4 without the GoPro telemetry track.")
@click.option("--chapter-s", type=float, default=None, metavar="S",
              help="Split the video into GoPro chapters of S seconds.")  # fmt: skip
@overwrite_option
@json_option
def command(**kw: Any) -> None:
    """Simulate a quadrotor survey flight closed-loop and write what a Pixhawk would log.

    The paper's robust backstepping (or the PD baseline) flies the paper's circle, a lawnmower
    crop survey or a waypoint CSV, with matched perturbations, wind (Dryden), GPS/IMU errors and
    a Kalman estimate in the loop. Writes the flight log in a real format (read back by the
    same code as real logs), optionally the truth table, a run summary and a GoPro-like video.
    A diverging run stops, writes what was simulated and exits with code 3.
    """
    from tarspot.cli.main import verbosity
    from tarspot.progress import ProgressBar

    show = verbosity().progress
    sc = _scenario(kw)
    if kw["compare"]:
        _run_compare(sc, kw, show)
        return
    out: Path | None = kw["out"]
    if out is None:
        raise InputError("--out is required (the flight log to write, e.g. --out flight.bin)")
    if out.suffix.lower() not in (".bin", ".log", ".ulg", ".mcap", ".csv"):
        raise InputError(f"{out}: unknown log extension (use .bin, .log, .ulg, .mcap or .csv)")
    _check_new([out, kw["truth"], kw["summary"], kw["video"], kw["truth_geojson"]], kw["overwrite"])
    if kw["video"]:
        _check_video_options(kw)
    from tarspot.logs import write_flight
    from tarspot.sim.run import simulate

    with ProgressBar("simulate", enabled=show) as bar:
        result = simulate(sc, progress=bar)
    flight = result.to_flight(autopilot=_autopilot_for(out, kw["autopilot"]))
    write_flight(flight, out, overwrite=True)
    if kw["truth"]:
        write_truth(result.truth, kw["truth"])
    summary = result.summary()
    summary["outputs"] = {"log": str(out)}
    if kw["truth"]:
        summary["outputs"]["truth"] = str(kw["truth"])
    if kw["video"] and not result.diverged:
        from tarspot.sim.render import render_survey

        with ProgressBar("render", enabled=show) as bar:
            rs = render_survey(
                result,
                kw["video"],
                field=kw["field_spec"],
                camera=kw["camera"],
                resolution=kw["resolution"],
                fps=kw["fps"],
                clock_offset_s=kw["clock_offset"],
                clock_drift_ppm=kw["clock_drift_ppm"],
                truth_path=kw["truth_geojson"],
                gpmf=not kw["no_gpmf"],
                chapter_s=kw["chapter_s"],
                seed=result.seed,
                progress=bar,
            )
        summary["outputs"]["video"] = [str(p) for p in getattr(rs, "video_paths", (kw["video"],))]
        if kw["truth_geojson"]:
            summary["outputs"]["truth_geojson"] = str(kw["truth_geojson"])
    if kw["summary"]:
        from tarspot.atomic import write_text

        write_text(kw["summary"], dumps(summary) + "\n")
    _report(summary, kw["as_json"])
    result.raise_if_diverged()


def _scenario(kw: dict[str, Any]) -> Any:
    from tarspot.sim.scenario import Scenario

    sc = Scenario.load(kw["scenario_spec"])
    ctrl: dict[str, Any] = {}
    for opt, key in (("controller", "kind"), ("variant", "variant"), ("gains", "gains"),
                     ("sign", "sign"), ("p_source", "p_source")):  # fmt: skip
        if kw.get(opt) is not None:
            ctrl[key] = kw[opt]
    over: dict[str, Any] = {}
    if ctrl:
        over["controller"] = ctrl
    traj = kw.get("trajectory")
    if traj is not None:
        if traj in ("circle", "survey"):
            over["trajectory"] = {"kind": traj}
        else:
            p = Path(traj)
            if not p.is_file():
                raise InputError(f"--trajectory {traj!r}: not circle, survey, nor a waypoint CSV file")
            over["trajectory"] = {"kind": "waypoints", "file": str(p)}
    if kw.get("duration") is not None:
        d = kw["duration"]
        if not (d > 0 and d < float("inf")):
            raise InputError(f"--duration must be a positive number of seconds (got {d})")
        over["duration_s"] = d
    if kw.get("seed") is not None:
        over["seed"] = kw["seed"]
    if kw.get("perfect_state"):
        over["sensors"] = {"perfect_state": True}
    return sc.with_overrides(over) if over else sc


def _run_compare(sc: Any, kw: dict[str, Any], show: bool) -> None:
    from tarspot.atomic import write_text
    from tarspot.progress import ProgressBar
    from tarspot.sim.compare import compare

    out: Path | None = kw["out"]
    paths: list[Path | None] = []
    if out is not None:
        paths = [out.with_suffix(".md"), out.with_suffix(".csv"), out.with_suffix(".json")]
        _check_new(paths, kw["overwrite"])
    bs = {k: v for k, v in sc.to_dict()["controller"].items()}
    bs["kind"] = "backstepping"
    with ProgressBar("compare", enabled=show) as bar:
        res = compare(sc, runs=kw["runs"], bs=bs, progress=bar)
    if out is not None:
        write_text(paths[0], res.to_markdown())  # type: ignore[arg-type]
        write_text(paths[1], res.to_csv())  # type: ignore[arg-type]
        write_text(paths[2], res.to_json() + "\n")  # type: ignore[arg-type]
    if kw["as_json"]:
        click.echo(res.to_json())
    else:
        click.echo(res.to_markdown())


def _report(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        echo_json(summary)
        return
    m = summary["metrics"]
    keys = [
        "tracking_s", "iae_true_x_m_s", "iae_true_y_m_s", "iae_true_z_m_s", "iae_est_x_m_s",
        "iae_est_y_m_s", "iae_est_z_m_s", "j_tau_phi_nm", "j_tau_theta_nm", "j_u_s_n",
        "j_tau_psi_nm", "motor_saturation_frac", "rms_tilt_rad", "diverged",
    ]  # fmt: skip
    view = {
        "controller": summary["controller"].get("name"),
        "scenario": summary["config"].get("name"),
        "seed": summary["seed"],
        "duration_s": summary["duration_s"],
        "wall_s": summary["wall_s"],
        "metrics": {k: m.get(k) for k in keys if k in m},
        "outputs": summary.get("outputs", {}),
    }
    if m.get("diverged"):
        view["metrics"]["divergence"] = f"{m.get('divergence_reason')} at {m.get('divergence_t_s')} s"
    click.echo(format_mapping(view))
