"""Shared test helpers for the analysis tests: an inline pinhole camera with the contracted
projection signature (so detect/grid tests do not depend on tarspot.geo.camera internals)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

R_BC = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class PinholeCam:
    width: int = 640
    height: int = 360
    fx: float = 320.0
    fy: float = 320.0
    cx: float = 320.0
    cy: float = 180.0
    name: str = "test-pinhole"


def r_nb(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def pinhole_to_ground(cam, u, v, *, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, height_m):
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
    d = rays @ (r_nb(roll_rad, pitch_rad, yaw_rad) @ R_BC).T
    ok = d[..., 2] > 1e-9
    t = np.where(ok, height_m / np.where(ok, d[..., 2], 1.0), np.nan)
    return t * d[..., 0], t * d[..., 1], ok
