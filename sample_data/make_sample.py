"""Regenerate the bundled sample survey: flight.log, flight.mp4 (+ GPMF), truth.geojson.

Usage (from the repository root)::

    python sample_data/make_sample.py                 # writes into sample_data/
    python sample_data/make_sample.py --out /tmp/s --video-s 3 --resolution 320x180

Everything is seeded (scenario.toml ``seed``, field.toml ``seed``, ``--seed``), so the same
command writes the same truth and log and the same decoded frames.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

#: The sample's camera clock: started 17.3 s after the autopilot log, 25 ppm fast.
CLOCK_OFFSET_S = 17.3
CLOCK_DRIFT_PPM = 25.0
VIDEO_S = 40.0
#: Ames, Iowa in July: CDT, UTC-5 (GoPro writes local time labelled as UTC).
TZ_OFFSET_MIN = -300


def make_sample(
    out: Path,
    *,
    video_s: float = VIDEO_S,
    resolution: str = "1280x720",
    seed: int = 0,
    crf: int = 34,
    noise_sigma: float = 1.2,
    preset: str = "medium",
    progress: Any = None,
) -> dict[str, Any]:
    """Simulate the sample flight and render it; returns a summary dict."""
    from tarspot.logs import write_flight
    from tarspot.sim.render import render_survey
    from tarspot.sim.run import simulate

    out.mkdir(parents=True, exist_ok=True)
    result = simulate(HERE / "scenario.toml")
    result.raise_if_diverged()
    log_path = write_flight(result.to_flight(autopilot="ardupilot"), out / "flight.log")
    summary = render_survey(
        result,
        out / "flight.mp4",
        field=HERE / "field.toml",
        camera="hero8-linear",
        resolution=resolution,
        fps=29.97,
        clock_offset_s=CLOCK_OFFSET_S,
        clock_drift_ppm=CLOCK_DRIFT_PPM,
        truth_path=out / "truth.geojson",
        duration_s=video_s,
        seed=seed,
        crf=crf,
        preset=preset,
        noise_sigma=noise_sigma,
        tz_offset_min=TZ_OFFSET_MIN,
        progress=progress,
    )
    info = summary.as_dict()
    info["log"] = str(log_path)
    info["flight_s"] = result.duration_s
    return info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE, help="output folder (default: sample_data/)")
    ap.add_argument("--video-s", type=float, default=VIDEO_S, help="video length, seconds")
    ap.add_argument("--resolution", default="1280x720")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--crf", type=int, default=34, help="H.264 quality (higher = smaller)")
    ap.add_argument("--preset", default="medium", help="x264 speed preset")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from tarspot.progress import ProgressBar

    with ProgressBar("render") as bar:
        info = make_sample(
            args.out,
            video_s=args.video_s,
            resolution=args.resolution,
            seed=args.seed,
            crf=args.crf,
            preset=args.preset,
            progress=bar,
        )
    json.dump(info, sys.stdout, indent=2, default=str)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
