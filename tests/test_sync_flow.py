"""Optical-flow sync on a plain MP4 (no telemetry) whose image motion follows known body rates."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pandas as pd
import pytest

from tarspot.flight import Flight
from tarspot.sync import Alignment, align_flow
from tarspot.video import open_video

FPS = 30000 / 1001
A_TRUE = 1.0 + 60e-6
B_TRUE = 37.2
W, H = 192, 144
HFOV_DEG = 92.6
F_PX = (W / 2) / np.tan(np.radians(HFOV_DEG) / 2)
R_CB = np.array(
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
)  # nadir, image top to the nose


def _components(seed: int = 5) -> list[tuple[int, float, float, float]]:
    rng = np.random.default_rng(seed)
    return [
        (k, rng.uniform(0.1, 1.5), rng.normal(0, 0.05), rng.uniform(0, 6.3))
        for k in range(3)
        for _ in range(12)
    ]


def angles(t: np.ndarray) -> np.ndarray:
    """Bounded camera rotation angles (rad) about camera x, y, z."""
    a = np.zeros((len(t), 3))
    for k, f, amp, ph in _components():
        a[:, k] += amp * np.sin(2 * np.pi * f * t + ph)
    return a


def camera_rates(t: np.ndarray) -> np.ndarray:
    w = np.zeros((len(t), 3))
    for k, f, amp, ph in _components():
        w[:, k] += amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t + ph)
    return w


@pytest.fixture(scope="module")
def plain_video(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("flow") / "clip.mp4"
    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur((rng.random((600, 600)) * 255).astype(np.uint8), (0, 0), 2.0)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    n = int(40 * FPS)
    tv = np.arange(n) / FPS
    ang = angles(A_TRUE * tv + B_TRUE)  # the camera moves on the log's (true) clock
    c = av.open(str(path), "w")
    s = c.add_stream("libx264", rate=Fraction(30000, 1001))
    s.width, s.height, s.pix_fmt = W, H, "yuv420p"
    s.options = {"preset": "ultrafast", "crf": "18"}
    for k in range(n):
        ax, ay, az = ang[k]
        m = cv2.getRotationMatrix2D((300.0, 300.0), np.degrees(az), 1.0)
        m[0, 2] += F_PX * ay - (300 - W / 2)
        m[1, 2] += -F_PX * ax - (300 - H / 2)
        img = cv2.warpAffine(tex, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        frame = av.VideoFrame.from_ndarray(np.repeat(img[:, :, None], 3, axis=2), format="rgb24")
        for p in s.encode(frame):
            c.mux(p)
    for p in s.encode():
        c.mux(p)
    c.close()
    return path


def rates_flight() -> Flight:
    t = np.arange(0.0, 120.0, 1 / 200.0)
    wb = camera_rates(t) @ R_CB.T
    rates = pd.DataFrame({"t_s": t, "p_rad_s": wb[:, 0], "q_rad_s": wb[:, 1], "r_rad_s": wb[:, 2]})
    tp = t[::20]
    pos = pd.DataFrame({"t_s": tp, "north_m": 0.0, "east_m": 0.0, "down_m": -10.0})
    return Flight.build(rates=rates, position=pos)


def test_flow_recovers_offset_within_a_frame(plain_video: Path) -> None:
    v = open_video(plain_video)
    assert v.telemetry is None
    al = align_flow(v, rates_flight(), max_duration_s=20.0)
    tv = v.frame_times()
    err = np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE)))
    print(f"flow sync error {err * 1e3:.2f} ms, confidence {al.confidence:.2f}")
    assert err < 1 / FPS
    assert al.method == "flow" and al.confidence > 0.5


def test_auto_without_telemetry_uses_flow_and_says_so(
    plain_video: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Through the CLI: a video without GPMF falls back to flow with a warning."""
    import json

    from tarspot.cli.main import main
    from tarspot.logs import write_flight
    from tarspot.video.info import describe_video

    info = describe_video(plain_video)
    assert info["telemetry"] is None and any("no GPMF" in w for w in info["warnings"])
    log = write_flight(rates_flight(), tmp_path / "rates.csv")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["sync", str(plain_video), str(log), "--no-frames", "--json"])
    cap = capsys.readouterr()
    assert e.value.code == 0, cap.err
    out = json.loads(cap.out)
    assert out["method"] == "flow"
    assert any("no GPMF telemetry" in n for n in out["notes"])
    assert "no GPMF telemetry" in cap.err  # the warning on stderr
    v = open_video(plain_video)
    tv = v.frame_times()
    al = Alignment(a=out["a"], b=out["offset_s"])
    assert np.max(np.abs(al.to_log(tv) - (A_TRUE * tv + B_TRUE))) < 1 / FPS
