"""``tarspot calibrate``: fit colour thresholds from labelled pixels (or import a createMask.m)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from tarspot.cli.common import echo_json, format_table, json_option, overwrite_option

EPILOG = """\b
Examples:
  tarspot calibrate --pair leaf.jpg leaf_dry.png --validate leaf2.jpg leaf2_dry.png --name field7
  tarspot calibrate --labelme frame_0300.json --space lab --name field7 --createmask
  tarspot calibrate --pair GH010042.MP4@300 f300_mask.png --out thresholds/
  tarspot calibrate --import createMask.m --name matlab_lab --out thresholds/

Label masks: any image of the same size, nonzero = dry leaf. LabelMe JSON: shapes labelled "dry"
(or --positive LABEL) are dry leaf, "ignore" shapes are left out, all else is negative. An image
may be a video frame, VIDEO@INDEX. Writes <out>/<name>_<space>.toml per space (or <name>.toml for
one space), optionally createMask_<name>.m for MATLAB.
"""


def _metrics_cells(m: Any, prefix: str) -> dict[str, Any]:
    if m is None:
        return {}
    return {
        f"{prefix}_P": m.precision,
        f"{prefix}_R": m.recall,
        f"{prefix}_F1": m.f1,
        f"{prefix}_IoU": m.iou,
    }


def _bounds(s: Any) -> str:
    parts = []
    for k, ch in enumerate(s.channels):
        wrap = " wrap" if k == 0 and s.hue_wrap else ""
        parts.append(f"{ch} {s.lo[k]:g}..{s.hi[k]:g}{wrap}")
    return ", ".join(parts) + (" (inverted)" if s.invert else "")


@click.command("calibrate", epilog=EPILOG)
@click.option(
    "--pair",
    "-p",
    "pairs",
    nargs=2,
    multiple=True,
    metavar="IMAGE MASK",
    help="Training image (or VIDEO@INDEX) and its label mask; repeatable.",
)
@click.option(
    "--labelme",
    "-l",
    "labelme",
    multiple=True,
    type=click.Path(path_type=Path),
    help="Training LabelMe JSON (polygons/rectangles); repeatable.",
)
@click.option(
    "--validate",
    "vpairs",
    nargs=2,
    multiple=True,
    metavar="IMAGE MASK",
    help="Validation image and label mask (scored, not fitted); repeatable.",
)
@click.option(
    "--validate-labelme",
    "vlabelme",
    multiple=True,
    type=click.Path(path_type=Path),
    help="Validation LabelMe JSON; repeatable.",
)
@click.option(
    "--import",
    "import_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Import a MATLAB createMask.m (or .toml) instead of fitting; scores it on any labels.",
)
@click.option(
    "--space",
    type=click.Choice(["rgb", "hsv", "ycbcr", "lab", "all"]),
    default="all",
    show_default=True,
    help="Colour space(s) to fit.",
)
@click.option(
    "--metric",
    type=click.Choice(["f1", "f2", "f0.5", "iou", "mcc", "balanced_accuracy"]),
    default="f1",
    show_default=True,
    help="What the thresholds maximise on the training pixels.",
)
@click.option(
    "--name",
    default="calibrated",
    show_default=True,
    help="Set name (file name and mask name); per-space suffix when fitting several spaces.",
)
@click.option(
    "--positive",
    "positive",
    multiple=True,
    help="LabelMe label(s) meaning dry leaf (default: dry, dry_leaf, tarspot, positive).",
)
@click.option(
    "--out",
    "-o",
    "out_dir",
    type=click.Path(path_type=Path),
    default=Path("thresholds"),
    show_default=True,
    help="Directory for the TOML (and .m) files.",
)
@click.option(
    "--createmask", "createmask", is_flag=True, help="Also write createMask_<name>.m for MATLAB."
)
@click.option("--dry-run", is_flag=True, help="Report only; write nothing.")
@overwrite_option
@json_option
def command(
    pairs: tuple[tuple[str, str], ...],
    labelme: tuple[Path, ...],
    vpairs: tuple[tuple[str, str], ...],
    vlabelme: tuple[Path, ...],
    import_path: Path | None,
    space: str,
    metric: str,
    name: str,
    positive: tuple[str, ...],
    out_dir: Path,
    createmask: bool,
    dry_run: bool,
    overwrite: bool,
    as_json: bool,
) -> None:
    """Fit dry-leaf colour thresholds that maximise F1 on labelled pixels, per colour space.

    Reports precision, recall, F1 and IoU per space on the training labels and on --validate
    labels side by side, so you can choose the space (the paper chose Lab), and writes the sets as
    TOML threshold files usable with `tarspot segment --thresholds`.
    """
    from tarspot.cli.main import verbosity
    from tarspot.color.run import LabelSource, calibrate_files
    from tarspot.progress import ProgressBar

    train = [LabelSource(image=i, mask=m) for i, m in pairs] + [
        LabelSource(labelme=str(j)) for j in labelme
    ]
    val = [LabelSource(image=i, mask=m) for i, m in vpairs] + [
        LabelSource(labelme=str(j)) for j in vlabelme
    ]
    spaces = ("rgb", "hsv", "ycbcr", "lab") if space == "all" else (space,)
    with ProgressBar("calibrate", enabled=verbosity().progress) as bar:
        summary = calibrate_files(
            train,
            out_dir,
            validate=val,
            import_path=import_path,
            spaces=spaces,
            metric=metric,
            name=name,
            positive_labels=positive or None,
            write_createmask=createmask,
            write=not dry_run,
            overwrite=overwrite,
            progress=bar,
        )
    rows = []
    for f in summary.fits:
        row: dict[str, Any] = {"set": f.set.name, "space": f.set.space}
        row.update(_metrics_cells(f.train, "train"))
        row.update(_metrics_cells(f.validate, "val"))
        rows.append(row)
    if as_json:
        echo_json(
            {
                "sets": [
                    {
                        **f.set.to_dict(),
                        "train": f.train.as_dict() if f.train is not None else None,
                        "validate": f.validate.as_dict() if f.validate is not None else None,
                    }
                    for f in summary.fits
                ],
                "files": [str(p) for p in summary.files],
            }
        )
        return
    click.echo(format_table(rows))
    for f in summary.fits:
        click.echo(f"{f.set.name}: {_bounds(f.set)}")
    for p in summary.files:
        click.echo(f"wrote {p}")
