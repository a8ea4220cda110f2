"""``tarspot info VIDEO``: a plain-data description of a video and its GPMF telemetry."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.video.reader import open_video


def _iso(unix_s: float) -> str:
    return pd.Timestamp(unix_s, unit="s", tz="UTC").isoformat().replace("+00:00", "Z")


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def describe_video(path: str | Path) -> dict[str, Any]:
    """Describe a video (chapters joined) for ``tarspot info``.

    Keys: ``format, source, codec, resolution, width, height, fps, duration_s, frames,
    keyframe_interval_s, chapters`` (file -> offset/duration/frames), ``camera`` (model,
    firmware, serial, lens from the MP4 header or GPMF), ``creation_time`` (as written: GoPro
    writes local time labelled UTC), ``telemetry`` (payloads, devices), ``gps`` (lock fraction,
    UTC span from GPSU, camera UTC - video clock), ``streams`` (GPMF stream -> count, rate_hz,
    timing, name), ``warnings``.
    """
    v = open_video(path)
    hdr = v.header
    tel = v.telemetry
    chapters = {
        ch.path.name: {
            "offset_s": round(ch.offset_s, 6),
            "duration_s": round(ch.duration_s, 6),
            "frames": ch.n_frames,
            "codec": ch.codec,
        }
        for ch in v.chapters
    }
    camera: dict[str, Any] = {
        "model": hdr.get("model") or (tel.model if tel is not None else "") or None,
        "firmware": hdr.get("firmware"),
        "serial": hdr.get("camera_serial"),
    }
    udta = hdr.get("udta_gpmf", {})
    for key, name in (("VFOV", "lens_mode"), ("EISE", "stabilisation"), ("SROT", "readout_ms")):
        if key in udta:
            camera[name] = udta[key]
    out: dict[str, Any] = {
        "format": "mp4",
        "source": str(v.path),
        "codec": v.codec,
        "resolution": f"{v.width}x{v.height}",
        "width": v.width,
        "height": v.height,
        "fps": _r(v.fps),
        "duration_s": _r(v.duration_s),
        "start_s": _r(v.start_s, 6),
        "frames": v.n_frames_estimate,
        "keyframe_interval_s": _r(v.keyframe_interval_s),
        "chapters": chapters,
        "camera": camera,
        "creation_time": v.creation_time,
        "creation_time_note": (
            "as written; GoPro cameras write local time labelled UTC - use GPS time"
            if v.creation_time
            else None
        ),
    }
    streams: dict[str, Any] = {}
    warnings: list[str] = []
    if tel is None:
        out["telemetry"] = None
        warnings.append("no GPMF telemetry track (gyro/gps sync unavailable; flow or manual)")
    else:
        out["telemetry"] = {
            "payloads": tel.n_payloads,
            "bad_payloads": tel.bad_payloads,
            "device": tel.device,
            "devices": list(tel.devices),
        }
        for key, s in tel.streams.items():
            label = s.fourcc if len(tel.devices) == 1 else key
            streams[label] = {
                "count": s.count,
                "rate_hz": _r(s.rate_hz),
                "timing": s.timing,
                "name": s.name,
            }
        gps: dict[str, Any] = {"lock_fraction": _r(tel.gps_lock_fraction, 4)}
        g = tel.gpsu[tel.gpsu["fix"] >= 2] if len(tel.gpsu) else tel.gpsu
        if len(g):
            d = (g["utc_s"] - g["t_s"]).to_numpy()
            if len(d) >= 3:
                d = d[1:]  # the first payload's GPSU is stale on real cameras
            off = float(np.median(d))
            gps.update(
                utc_start=_iso(v.start_s + off),
                utc_end=_iso(v.duration_s + off),
                locked_gpsu=int(len(g)),
                gpsu_payloads=int(len(tel.gpsu)),
            )
        out["gps"] = gps
        warnings.extend(tel.warnings)
    warnings.extend(v.warnings)
    if v.decode_errors:
        warnings.append(f"{v.decode_errors} decode errors")
    out["warnings"] = warnings
    out["streams"] = streams
    return out
