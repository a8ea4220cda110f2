"""Dry-leaf colour segmentation: MATLAB-exact colour maths, threshold sets, the LUT segmenter.

Public API (see docs/dev/contracts.md, section Colour)::

    from tarspot.color import LutSegmenter, paper_sets, postprocess, frame_scores
    seg = LutSegmenter(paper_sets())          # rgb, hsv, ycbcr, lab
    masks = seg.masks(image_rgb)              # {name: (H, W) bool}
"""

from __future__ import annotations

from tarspot.color.lut import LutSegmenter, ReferenceSegmenter, Segmenter
from tarspot.color.segment import frame_scores, postprocess, vegetation_mask
from tarspot.color.thresholds import (
    ThresholdError,
    ThresholdSet,
    load_thresholds,
    paper_sets,
    resolve_sets,
)

__all__ = [
    "LutSegmenter",
    "ReferenceSegmenter",
    "Segmenter",
    "ThresholdError",
    "ThresholdSet",
    "frame_scores",
    "load_thresholds",
    "paper_sets",
    "postprocess",
    "resolve_sets",
    "vegetation_mask",
]
