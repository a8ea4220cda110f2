"""``tarspot segment``: dry-leaf masks, figure-style images, montage and scores for images/videos."""

from __future__ import annotations

from pathlib import Path

import click

from tarspot.cli.common import overwrite_option

EPILOG = """\b
Examples:
  tarspot segment sample_data/flight.mp4 --every 5 --out seg/
  tarspot segment field.jpg --out seg/
  tarspot segment GH010042.MP4 --every 2 --space lab --out seg/
  tarspot segment clip.mp4 --frames 0,300,600-900:150 --thresholds my_lab.toml --out seg/
  tarspot segment leaf.png --thresholds createMask.m --out seg/ --overwrite

Writes per frame <label>_<set>_mask.png (0/255), <label>_<set>.jpg (areas not of interest
black, as in the paper's Figures 16-17) and <label>_montage.jpg, plus scores.csv (dry share of the
frame and of the plant pixels per set, green share, sharpness). Masks are pixel-identical to
MATLAB's Color Thresholder with the same thresholds.
"""


@click.command("segment", epilog=EPILOG)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--thresholds",
    "-t",
    "thresholds",
    multiple=True,
    type=click.Path(path_type=Path),
    help="Threshold file (.toml or MATLAB createMask.m) or directory; repeatable. "
    "Default: the paper's four sets (thresholds/).",
)
@click.option(
    "--space",
    type=click.Choice(["rgb", "hsv", "ycbcr", "lab", "all"]),
    default="all",
    show_default=True,
    help="Keep only the sets of this colour space.",
)
@click.option(
    "--out",
    "-o",
    "out_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="Output directory (created).",
)
@click.option(
    "--every",
    "every_s",
    type=float,
    default=None,
    help="Video: one frame every S seconds (default 1 s when --frames is not given).",
)
@click.option(
    "--frames",
    "frames",
    default=None,
    help="Video: frame indices, e.g. 0,30,60 or 100-400:50 (inclusive ranges).",
)
@click.option(
    "--open-px",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Opening radius in pixels applied to the masks (0 = raw MATLAB masks).",
)
@click.option(
    "--min-area-px",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Drop blobs smaller than this many pixels.",
)
@click.option(
    "--min-area-m2",
    type=click.FloatRange(min=0),
    default=None,
    help="Drop blobs smaller than this ground area in m^2 (needs --gsd-m).",
)
@click.option(
    "--gsd-m",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Ground sample distance in metres per pixel, for --min-area-m2.",
)
@click.option(
    "--canopy-px",
    type=click.IntRange(min=1),
    default=None,
    help="Keep only dry pixels within this many pixels of green vegetation (--veg-index).",
)
@click.option(
    "--veg-index",
    type=click.Choice(["exg", "exgr", "cive", "ngrdi", "vari", "gli"]),
    default="exg",
    show_default=True,
    help="Vegetation index for veg_frac and --canopy-px.",
)
@click.option(
    "--format",
    "image_format",
    type=click.Choice(["jpg", "png"]),
    default="jpg",
    show_default=True,
    help="Format of the masked images and the montage (masks are PNG).",
)
@click.option("--no-images", is_flag=True, help="Write only scores.csv.")
@overwrite_option
def command(
    inputs: tuple[Path, ...],
    thresholds: tuple[Path, ...],
    space: str,
    out_dir: Path,
    every_s: float | None,
    frames: str | None,
    open_px: int,
    min_area_px: int,
    min_area_m2: float | None,
    gsd_m: float | None,
    canopy_px: int | None,
    veg_index: str,
    image_format: str,
    no_images: bool,
    overwrite: bool,
) -> None:
    """Segment dry leaves in IMAGE_OR_VIDEO... with colour thresholds in RGB, HSV, YCbCr and Lab.

    Images are read with OpenCV (PNG, JPEG, TIFF, ...); videos (MP4/MOV, GoPro chapters joined)
    are sampled with --every or --frames; a directory stands for the images and videos in it.
    """
    from tarspot.cli.main import verbosity
    from tarspot.color.io import parse_frame_list
    from tarspot.color.run import SegmentOptions, segment_files
    from tarspot.color.thresholds import ThresholdError, resolve_sets
    from tarspot.progress import ProgressBar

    sets = resolve_sets(list(thresholds) if thresholds else None)
    if space != "all":
        sets = tuple(s for s in sets if s.space == space)
        if not sets:
            raise ThresholdError(f"no threshold set in space {space!r} among the given files")
    opts = SegmentOptions(
        every_s=every_s,
        frames=tuple(parse_frame_list(frames)) if frames is not None else None,
        open_px=open_px,
        min_area_px=min_area_px,
        min_area_m2=min_area_m2,
        gsd_m=gsd_m,
        canopy_px=canopy_px,
        veg_index=veg_index,
        image_format=image_format,
        write_images=not no_images,
        overwrite=overwrite,
    )
    show = verbosity().progress
    with (
        ProgressBar("colour table", enabled=show) as lut_bar,
        ProgressBar("segment", enabled=show) as bar,
    ):
        summary = segment_files(
            list(inputs), sets, out_dir, opts, progress=bar, lut_progress=lut_bar
        )
    names = ", ".join(s.name for s in sets)
    click.echo(
        f"segmented {summary.n_frames} frame(s) with {names}; wrote {len(summary.files)} file(s) "
        f"to {summary.out_dir} (scores.csv)"
    )
