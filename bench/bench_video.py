"""Video benchmarks: decode throughput (full vs keyframe-only vs OpenCV grab) and sync cost.

Usage::

    python bench/bench_video.py                       # synthetic 1080p clip + 10-min flight
    python bench/bench_video.py --video GH010042.MP4  # decode numbers on your own file
    python bench/bench_video.py --quick               # smaller, for a smoke run

1. Decode throughput on the same file: PyAV full decode with RGB conversion (what
   ``Video.frames()`` yields), PyAV keyframe-only (``skip_frame="NONKEY"``), and OpenCV
   ``VideoCapture.grab()`` (demux + decode, no colour conversion).
2. Sync time for a 10-minute flight: a GoPro-like recording with GPMF (gyro 200 Hz, GPS 18 Hz)
   and an in-memory flight log with a 250 Hz IMU, aligned with ``method="auto"`` (gps seed + gyro
   refinement) from a cold ``open_video``; compared with fully decoding the same recording, and
   with the full-decode time a 10-minute clip at the decode benchmark's resolution would take.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from tarspot.flight import Flight
from tarspot.sync import align
from tarspot.video import open_video
from tarspot.video.gopro_write import GoProWriter

FPS = 30000 / 1001
UTC0 = 1_700_000_000.0
B_TRUE, A_TRUE = 42.5, 1.0 + 30e-6


def body_rates(t: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(3)
    w = np.zeros((len(t), 3))
    for k in range(3):
        for _ in range(20):
            f = rng.uniform(0.05, 2.0)
            w[:, k] += rng.normal(0, 0.25) * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3))
    return w


def make_clip(path: Path, *, width: int, height: int, seconds: float, telemetry: bool) -> Path:
    n = int(round(seconds * FPS))
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (height, width + n % 7 + 64, 3), dtype=np.uint8)
    with GoProWriter(path, width=width, height=height, fps=29.97, preset="ultrafast", crf=28,
                     start_utc_s=UTC0 + B_TRUE, gpmf=telemetry) as w:  # fmt: skip
        for k in range(n):
            x = (k * 3) % 64
            w.add_frame(np.ascontiguousarray(base[:, x : x + width]))
        if telemetry:
            tv = np.arange(0.0, n / FPS, 1 / 200.7)
            wb = body_rates(A_TRUE * tv + B_TRUE)
            w.add_gyro(tv, np.column_stack([wb[:, 1], -wb[:, 0], wb[:, 2]]))  # a rotated mount
            tg = np.arange(0.0, n / FPS, 1 / 18.0)
            w.add_gps(tg, 38.6, -90.4, 200.0, 5.0, 5.0, utc_s=UTC0 + A_TRUE * tg + B_TRUE)
    return path


def timed(fn):  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def decode_bench(path: Path) -> dict[str, float]:
    import cv2

    v = open_video(path)
    n_all = v.n_frames_estimate
    t_full, n_full = timed(lambda: sum(1 for _ in open_video(path).frames()))
    t_key, n_key = timed(lambda: sum(1 for _ in open_video(path).frames(keyframes_only=True)))

    def grab() -> int:
        cap = cv2.VideoCapture(str(path))
        n = 0
        while cap.grab():
            n += 1
        cap.release()
        return n

    t_cv, n_cv = timed(grab)
    return {
        "frames": n_all,
        "resolution": f"{v.width}x{v.height}",
        "full_fps": n_full / t_full,
        "keyframe_fps_of_video": n_all / t_key,  # video frames covered per second
        "keyframes_decoded": n_key,
        "opencv_grab_fps": n_cv / t_cv,
        "full_s": t_full,
        "keyframe_s": t_key,
        "opencv_s": t_cv,
    }


def flight(t_end: float) -> Flight:
    t = np.arange(0.0, t_end, 1 / 250.0)
    w = body_rates(t)
    imu = pd.DataFrame({"t_s": t, "gx_rad_s": w[:, 0], "gy_rad_s": w[:, 1], "gz_rad_s": w[:, 2],
                        "ax_m_s2": 0.0, "ay_m_s2": 0.0, "az_m_s2": -9.81})  # fmt: skip
    tg = np.arange(0.0, t_end, 0.2)
    gps = pd.DataFrame({"t_s": tg, "lat_deg": 38.6, "lon_deg": -90.4, "alt_m": 200.0, "fix_type": 3,
                        "satellites": 12, "hdop": 0.8, "speed_m_s": 5.0, "utc_s": UTC0 + tg})  # fmt: skip
    return Flight.build(imu=imu, gps=gps)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--video", type=Path, help="decode-benchmark this file instead of a synthetic clip"
    )
    ap.add_argument("--quick", action="store_true", help="720p 10 s clip, 3-minute flight")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        if args.video:
            clip = args.video
        else:
            w, h, s = (1280, 720, 10.0) if args.quick else (1920, 1080, 20.0)
            print(f"encoding a {w}x{h} {s:.0f} s test clip ...", file=sys.stderr)
            clip = make_clip(d / "GH010001.MP4", width=w, height=h, seconds=s, telemetry=False)
        dec = decode_bench(clip)
        res["decode"] = dec
        minutes = 3.0 if args.quick else 10.0
        print(
            f"encoding a {minutes:.0f}-minute GoPro-like recording (320x180 + GPMF) ...",
            file=sys.stderr,
        )
        rec = make_clip(
            d / "GH010002.MP4", width=320, height=180, seconds=minutes * 60, telemetry=True
        )
        fl = flight(minutes * 60 + 120)

        def do_sync():  # type: ignore[no-untyped-def]
            return align(open_video(rec), fl)

        t_sync, al = timed(do_sync)
        t_dec_small, n_small = timed(lambda: sum(1 for _ in open_video(rec).frames()))
        est_full = minutes * 60 * FPS / dec["full_fps"]
        tv = np.linspace(0, minutes * 60, 100)
        err = float(np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE))))
        res["sync"] = {
            "minutes": minutes,
            "method": al.method,
            "sync_s": t_sync,
            "max_error_ms": err * 1e3,
            "full_decode_same_recording_s": t_dec_small,
            "ratio_vs_same_recording": t_sync / t_dec_small,
            "full_decode_at_decode_resolution_est_s": est_full,
            "ratio_vs_decode_resolution": t_sync / est_full,
        }
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"\nDecode throughput, {dec['resolution']}, {dec['frames']} frames (same file):")
    print(f"  {'mode':<28}{'time s':>9}{'video fps':>12}{'x full':>9}")
    full = dec["full_fps"]
    for label, t, fps in (
        ("PyAV full decode + RGB", dec["full_s"], dec["full_fps"]),
        ("PyAV keyframes only + RGB", dec["keyframe_s"], dec["keyframe_fps_of_video"]),
        ("OpenCV grab (no RGB)", dec["opencv_s"], dec["opencv_grab_fps"]),
    ):
        print(f"  {label:<28}{t:>9.2f}{fps:>12.1f}{fps / full:>9.2f}")
    s = res["sync"]
    assert isinstance(s, dict)
    print(f"\nSync of a {s['minutes']:.0f}-minute flight ({s['method']}): {s['sync_s']:.2f} s, "
          f"max error {s['max_error_ms']:.3f} ms")  # fmt: skip
    print(f"  full decode of the same 320x180 recording: {s['full_decode_same_recording_s']:.1f} s "
          f"-> sync = {100 * s['ratio_vs_same_recording']:.1f} %")  # fmt: skip
    print(f"  full decode of {s['minutes']:.0f} min at {dec['resolution']} (estimated): "
          f"{s['full_decode_at_decode_resolution_est_s']:.0f} s -> sync = "
          f"{100 * s['ratio_vs_decode_resolution']:.2f} %  (target < 10 %)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
