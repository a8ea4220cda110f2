"""Video ingest: PyAV frames on presentation time, GoPro chapters, GPMF telemetry, ``info``."""

from __future__ import annotations

from tarspot.video.gpmf import Telemetry, parse_payload, parse_telemetry
from tarspot.video.reader import Chapter, Frame, Video, find_chapters, open_video

__all__ = [
    "Chapter",
    "Frame",
    "Telemetry",
    "Video",
    "find_chapters",
    "open_video",
    "parse_payload",
    "parse_telemetry",
]
