"""Tracking and control-effort metrics of a simulated flight, each with its definition and unit.

Computed over the mission phase (the paper's "trajectory tracking phase"), per axis
``x`` (north), ``y`` (east), ``z`` (up):

* ``iae_<src>_<axis>_m_s`` = integral of ``|e|`` dt (m s), rectangle rule at the controller
  period (``src``: ``true`` position, ``est`` = the estimate an autopilot logs, ``gps`` = raw
  fixes, each fix weighted by the GPS period). This is the definition that makes the paper's
  Table 2 plausible (notes section 6).
* ``sum_abs_<src>_<axis>_m`` = sum of ``|e_k|`` at the controller rate (stated in ``rates``).
* ``rms_/max_/std_<src>_<axis>_m``: RMS, max and standard deviation of the error signal
  (the paper's sigma columns are most plausibly the error-signal std, in metres).
* ``j_tau_phi_nm``, ``j_tau_theta_nm``, ``j_tau_psi_nm``, ``j_u_s_n`` = sum of ``|u_k|`` over
  controller samples of the *commanded* inputs in SI units (the paper's J_control);
  ``mean_abs_*`` the same divided by the sample count.
* ``motor_saturation_frac``: fraction of samples where the mixer limited a command.
* ``rms_body_rate_rad_s``, ``rms_tilt_rad``, ``max_tilt_rad``: what blurs images.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

AXES = ("x", "y", "z")


def _err(truth: pd.DataFrame, prefix: str) -> np.ndarray:
    """(N, 3) error (x north, y east, z up) of ``prefix`` position against the reference."""
    p = np.column_stack(
        [truth[f"{prefix}north_m"], truth[f"{prefix}east_m"], -truth[f"{prefix}down_m"]]
    )
    r = np.column_stack([truth["ref_north_m"], truth["ref_east_m"], -truth["ref_down_m"]])
    return p - r


def tracking_metrics(truth: pd.DataFrame, period_s: float, gps_period_s: float) -> dict[str, Any]:
    """The metrics dictionary over the mission phase of ``truth`` (see module doc)."""
    mask = truth["phase"].to_numpy() == 2
    out: dict[str, Any] = {
        "samples": int(mask.sum()),
        "tracking_s": float(mask.sum() * period_s),
        "rates": {"controller_hz": 1.0 / period_s, "gps_hz": 1.0 / gps_period_s},
    }
    if not mask.any():
        return out
    for src, prefix in (("true", ""), ("est", "est_"), ("gps", "gps_")):
        e = _err(truth, prefix)[mask]
        if src == "gps":
            e = e[np.isfinite(e).all(axis=1)]
            w = gps_period_s
        else:
            w = period_s
        for i, ax in enumerate(AXES):
            a = np.abs(e[:, i]) if len(e) else np.array([np.nan])
            out[f"iae_{src}_{ax}_m_s"] = float(a.sum() * w)
            out[f"sum_abs_{src}_{ax}_m"] = float(a.sum())
            out[f"rms_{src}_{ax}_m"] = float(np.sqrt(np.mean(a**2)))
            out[f"max_{src}_{ax}_m"] = float(a.max())
            out[f"std_{src}_{ax}_m"] = float(np.std(e[:, i])) if len(e) else float("nan")
    t = truth[mask]
    for name, col in (
        ("tau_phi_nm", "tau_phi_nm"),
        ("tau_theta_nm", "tau_theta_nm"),
        ("tau_psi_nm", "tau_psi_nm"),
        ("u_s_n", "u_s_n"),
        ("u_z_m_s2", "u_z_m_s2"),
    ):
        a = np.abs(t[col].to_numpy())
        out[f"j_{name}"] = float(a.sum())
        out[f"mean_abs_{name}"] = float(a.mean())
    out["motor_saturation_frac"] = float(t["saturated"].mean())
    rates = t[["p_rad_s", "q_rad_s", "r_rad_s"]].to_numpy()
    out["rms_body_rate_rad_s"] = float(np.sqrt(np.mean(np.sum(rates**2, axis=1))))
    tilt = np.arccos(np.clip(np.cos(t["roll_rad"]) * np.cos(t["pitch_rad"]), -1, 1))
    out["rms_tilt_rad"] = float(np.sqrt(np.mean(tilt**2)))
    out["max_tilt_rad"] = float(tilt.max())
    return out
