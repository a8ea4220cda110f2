"""Controllers of the simulator: robust backstepping (printed / consistent) and the PD baseline.

Use :class:`ControllerConfig` (what a scenario's ``[controller]`` table holds) and
:func:`build_controller`. Anything implementing :class:`Controller` can be passed to
:func:`tarspot.sim.run.simulate` instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from tarspot.errors import InputError
from tarspot.sim.control.backstepping import GAIN_PRESETS, BacksteppingGains, bs_law
from tarspot.sim.control.backstepping import fill_params as _fill_bs
from tarspot.sim.control.base import (
    C_AMAX,
    C_EPS,
    C_FF,
    C_G,
    C_IX,
    C_IY,
    C_IZ,
    C_KIND,
    C_M,
    C_PMIN,
    C_PSRC,
    C_PTAU,
    C_SIGN,
    NAUX,
    NCP,
    NCS,
    S_PF,
    Controller,
    FloatArray,
)
from tarspot.sim.control.pd import PDGains, pd_law
from tarspot.sim.control.pd import fill_params as _fill_pd
from tarspot.sim.model import G, Vehicle

SIGN_MODES = {"sgn": 0, "sat": 1, "tanh": 2}
P_SOURCES = {"nominal": 0, "commanded": 1, "lowpass": 2}
FEEDFORWARD = {"none": 0, "velocity": 1, "acceleration": 2}
VARIANTS = {"printed": 0, "consistent": 1}


@numba.njit(cache=True)
def control_law(cp, cs, est, ref, period, out, aux):  # type: ignore[no-untyped-def]
    """Dispatch to the compiled law selected by ``cp[C_KIND]``."""
    if int(cp[C_KIND]) == 2:
        pd_law(cp, cs, est, ref, period, out, aux)
    else:
        bs_law(cp, cs, est, ref, period, out, aux)


@dataclass(frozen=True)
class ControllerConfig:
    """The ``[controller]`` table of a scenario.

    Attributes
    ----------
    kind : {"backstepping", "pd"}
    variant : {"printed", "consistent"}
        Backstepping law (see :mod:`tarspot.sim.control.backstepping`).
    gains : str
        Backstepping gain preset (``table1``, ``table1-beta3fix``, ``retuned``) or TOML path.
    sign : {"sgn", "sat", "tanh"}
        Robust term ``Delta * sign(z)``; ``sat``/``tanh`` use ``z / sign_eps``.
    p_source : {"nominal", "commanded", "lowpass"}
        The ``p`` of the x/y laws: ``g``, ``g + u_z`` (clamped at ``p_min``), or that low-passed
        with ``p_tau_s``. Nominal by default: ``g + u_z`` chatters with ``sgn`` (notes E19).
    angle_max_deg : float
        Clamp of the angles used inside the laws (Assumption 6 is 45 deg).
    feedforward : {"none", "velocity", "acceleration"}
        Reference feed-forward. The paper's laws are regulators; ``velocity`` (error
        coordinates on velocity) is needed to track, ``acceleration`` adds the reference
        acceleration (for survey turns).
    delta_mapping : {"text", "table"}
        Which of Table 1's Delta1/Delta2 bounds altitude (erratum E10); text by default.
    overshoot, settling_s, attitude_speedup, ki, tilt_max_deg : float
        PD tuning (see :mod:`tarspot.sim.control.pd`).
    """

    kind: str = "backstepping"
    variant: str = "consistent"
    gains: str = "retuned"
    sign: str = "sgn"
    sign_eps: float = 0.05
    p_source: str = "nominal"
    p_tau_s: float = 0.5
    p_min_m_s2: float = 4.9
    angle_max_deg: float = 60.0
    feedforward: str = "velocity"
    delta_mapping: str = "text"
    overshoot: float = 0.10
    settling_s: float = 4.0
    attitude_speedup: float = 8.0
    ki: float = 0.0
    tilt_max_deg: float = 30.0

    def __post_init__(self) -> None:
        checks = {
            "kind": ("backstepping", "pd"),
            "variant": tuple(VARIANTS),
            "sign": tuple(SIGN_MODES),
            "p_source": tuple(P_SOURCES),
            "feedforward": tuple(FEEDFORWARD),
            "delta_mapping": ("text", "table"),
        }
        for key, allowed in checks.items():
            v = getattr(self, key)
            if v not in allowed:
                raise InputError(
                    f"controller.{key}: unknown value {v!r} (expected one of: {', '.join(allowed)})"
                )
        for key in ("sign_eps", "p_tau_s", "p_min_m_s2", "settling_s"):
            if not getattr(self, key) > 0:
                raise InputError(f"controller.{key} must be > 0")
        if not 5.0 <= self.angle_max_deg <= 85.0:
            raise InputError("controller.angle_max_deg must be within 5..85")

    @property
    def label(self) -> str:
        if self.kind == "pd":
            return f"PD ({self.overshoot * 100:g} % / {self.settling_s:g} s)"
        return f"BS-{self.variant} ({self.gains_name})"

    @property
    def gains_name(self) -> str:
        return self.gains if self.gains in GAIN_PRESETS else str(self.gains)


class BuiltinController:
    """A built-in controller (backstepping or PD) running the compiled law."""

    def __init__(self, config: ControllerConfig, vehicle: Vehicle) -> None:
        self.config = config
        self.name = config.label
        self.vehicle = vehicle
        cp = np.zeros(NCP)
        cp[C_SIGN] = SIGN_MODES[config.sign]
        cp[C_EPS] = config.sign_eps
        cp[C_PSRC] = P_SOURCES[config.p_source]
        cp[C_PTAU] = config.p_tau_s
        cp[C_PMIN] = config.p_min_m_s2
        cp[C_AMAX] = math.radians(config.angle_max_deg)
        cp[C_FF] = FEEDFORWARD[config.feedforward]
        cp[C_M] = vehicle.mass_kg
        cp[C_IX] = vehicle.ixx_kg_m2
        cp[C_IY] = vehicle.iyy_kg_m2
        cp[C_IZ] = vehicle.izz_kg_m2
        cp[C_G] = G
        self.gains: BacksteppingGains | PDGains
        if config.kind == "pd":
            cp[C_KIND] = 2
            self.gains = PDGains.from_specs(
                overshoot=config.overshoot,
                settling_s=config.settling_s,
                attitude_speedup=config.attitude_speedup,
                ki=config.ki,
                tilt_max_deg=config.tilt_max_deg,
            )
            _fill_pd(cp, self.gains)
        else:
            cp[C_KIND] = VARIANTS[config.variant]
            self.gains = BacksteppingGains.load(config.gains)
            _fill_bs(cp, self.gains, delta_mapping=config.delta_mapping)
        self._cp = cp
        self._cs = np.zeros(NCS)
        self.reset()

    def kernel_params(self) -> tuple[FloatArray, FloatArray]:
        """(cp, cs) for the compiled loop (fresh copies)."""
        cs = np.zeros(NCS)
        cs[S_PF] = G
        return self._cp.copy(), cs

    def reset(self) -> None:
        self._cs = np.zeros(NCS)
        self._cs[S_PF] = G

    def compute(self, t_s: float, est: FloatArray, ref: FloatArray, period_s: float) -> FloatArray:
        out = np.zeros(4)
        aux = np.zeros(NAUX)
        control_law(
            self._cp,
            self._cs,
            np.ascontiguousarray(est, dtype=np.float64),
            np.ascontiguousarray(ref, dtype=np.float64),
            float(period_s),
            out,
            aux,
        )
        return out

    def describe(self) -> dict[str, Any]:
        from dataclasses import asdict

        d: dict[str, Any] = {"name": self.name, **asdict(self.config)}
        d["resolved_gains"] = asdict(self.gains)
        return d


def build_controller(config: ControllerConfig, vehicle: Vehicle) -> BuiltinController:
    """The built-in controller described by ``config`` for the nominal ``vehicle``."""
    return BuiltinController(config, vehicle)


__all__ = [
    "BacksteppingGains",
    "BuiltinController",
    "Controller",
    "ControllerConfig",
    "GAIN_PRESETS",
    "PDGains",
    "build_controller",
    "control_law",
]
