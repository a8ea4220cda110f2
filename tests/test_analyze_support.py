"""A tiny synthetic survey for the analyze tests: a real DataFlash log (tarspot's writer), a ground
texture with known diseased plants, frames ray-cast through the real camera model, H.264 via PyAV.

Independent of the simulator's renderer on purpose: it checks the analyzer against a truth we
construct here. Kept small (320x180, 10 fps) so the whole fixture builds in a few seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

GREEN = np.array([58, 118, 42], float)
DRY = np.array([205, 172, 88], float)  # inside the paper's RGB, HSV, YCbCr and Lab sets


@dataclass
class Survey:
    video: Path
    log: Path
    offset_s: float
    plants_ne: np.ndarray        # (K, 2) diseased plant centres, local NED metres
    plant_radius_m: float
    tex_origin_ne: tuple[float, float]
    tex_res_m: float
    dry_mask: np.ndarray         # texture-resolution truth mask
    flight: object


def make_texture(rng, n_range, e_range, res, plants, radius):
    import cv2

    h = int((n_range[1] - n_range[0]) / res)
    w = int((e_range[1] - e_range[0]) / res)
    base = rng.normal(0, 1, (h // 4 + 1, w // 4 + 1)).astype(np.float32)
    base = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0, 1, (h, w)).astype(np.float32)
    shade = 1.0 + 0.18 * base + 0.10 * fine
    tex = np.clip(GREEN[None, None, :] * shade[..., None], 0, 255)
    rows = (n_range[1] - plants[:, 0]) / res  # row 0 = north edge
    cols = (plants[:, 1] - e_range[0]) / res
    dry = np.zeros((h, w), np.uint8)
    for r, c in zip(rows, cols):
        cv2.circle(dry, (int(round(c)), int(round(r))), int(round(radius / res)), 1, -1)
    m = dry.astype(bool)
    tex[m] = np.clip(DRY[None, :] * (1.0 + 0.06 * fine[m, None]), 0, 255)
    return tex.astype(np.uint8), m


def build_survey(tmp: Path, *, duration_s: float = 30.0, fps: float = 10.0, offset_s: float = 5.0,
                 seed: int = 3, attitude: bool = True, setpoints: bool = True,
                 width: int = 320, height: int = 180) -> Survey:
    import av
    import cv2

    from tarspot.geo.camera import Camera
    from tarspot.geo.project import pixels_to_ground
    from tarspot.logs import write_flight
    from tarspot.logs.synth import demo_flight

    rng = np.random.default_rng(seed)
    fl = demo_flight(duration_s + offset_s + 4.0, rate_hz=50.0, seed=seed)
    if not attitude:
        fl = fl.replace(attitude=fl.attitude.iloc[0:0])
    if not setpoints:
        fl = fl.replace(setpoints=fl.setpoints.iloc[0:0])
    log = write_flight(fl, tmp / "flight.bin")
    n_range, e_range, res = (-25.0, 85.0), (-25.0, 45.0), 0.05
    # diseased plants along the flown legs (north 0..60 at east 0 and 10, ...), kept sparse
    plants = np.array([[8, 1.5], [20, -2.0], [33, 0.5], [47, 2.5], [55, -1.0],
                       [12, 9.0], [26, 11.5], [40, 8.0], [52, 10.5], [30, 5.0]], float)
    radius = 0.35
    tex, dry = make_texture(rng, n_range, e_range, res, plants, radius)
    cam = Camera.load("hero8-linear", width=width, height=height)
    uu, vv = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    path = tmp / "flight.mp4"
    with av.open(str(path), "w") as cont:
        st = cont.add_stream("libx264", rate=int(fps))
        st.width, st.height, st.pix_fmt = width, height, "yuv420p"
        st.options = {"g": "10", "crf": "18", "preset": "ultrafast"}
        n_frames = int(duration_s * fps)
        for k in range(n_frames):
            t_log = k / fps + offset_s
            p = fl.at("position", [t_log]).iloc[0]
            a = fl.at("attitude", [t_log]).iloc[0] if attitude else None
            att = (a.roll_rad, a.pitch_rad, a.yaw_rad) if a is not None else _truth_attitude(t_log, seed, duration_s + offset_s + 4.0)
            dn, de, ok = pixels_to_ground(cam, uu.ravel(), vv.ravel(), roll_rad=att[0], pitch_rad=att[1],
                                          yaw_rad=att[2], height_m=-p.down_m)
            n = p.north_m + dn.reshape(height, width)
            e = p.east_m + de.reshape(height, width)
            mx = ((e - e_range[0]) / res - 0.5).astype(np.float32)
            my = ((n_range[1] - n) / res - 0.5).astype(np.float32)
            img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts = k
            frame.time_base = Fraction(1, int(fps))
            for pkt in st.encode(frame):
                cont.mux(pkt)
        for pkt in st.encode():
            cont.mux(pkt)
    return Survey(video=path, log=log, offset_s=offset_s, plants_ne=plants, plant_radius_m=radius,
                  tex_origin_ne=(n_range[1], e_range[0]), tex_res_m=res, dry_mask=dry, flight=fl)


_ATT_CACHE: dict = {}


def _truth_attitude(t_log, seed, dur):
    from tarspot.logs.synth import demo_flight

    key = (seed, dur)
    if key not in _ATT_CACHE:
        _ATT_CACHE[key] = demo_flight(dur, rate_hz=50.0, seed=seed)
    a = _ATT_CACHE[key].at("attitude", [t_log]).iloc[0]
    return a.roll_rad, a.pitch_rad, a.yaw_rad


def truth_cell_fraction(s: Survey, grid) -> dict[tuple[int, int], float]:
    """Dry share per grid cell from the texture truth (cells inside the texture)."""
    import pandas as pd

    sub = s.dry_mask[::4, ::4]
    rows, cols = np.indices(sub.shape)
    n = s.tex_origin_ne[0] - (rows.ravel() * 4 + 0.5) * s.tex_res_m
    e = s.tex_origin_ne[1] + (cols.ravel() * 4 + 0.5) * s.tex_res_m
    i, j = grid.cell_of(n, e)
    g = pd.DataFrame({"i": i, "j": j, "d": sub.ravel().astype(float)}).groupby(["i", "j"])["d"].mean()
    return {(int(a), int(b)): float(v) for (a, b), v in g.items()}


def nearest_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each row of a, distance to the nearest row of b (inf if b empty)."""
    if len(b) == 0:
        return np.full(len(a), math.inf)
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    return d.min(axis=1)
