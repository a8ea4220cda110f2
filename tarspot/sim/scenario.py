"""Scenarios: everything that defines a simulated flight, loadable from TOML presets or files.

A scenario TOML has top-level ``name``, ``description``, ``seed``, ``duration_s`` (optional;
default = the whole mission) and ``base`` (a preset or file it extends), plus the tables
``[vehicle]``, ``[timing]``, ``[controller]``, ``[trajectory]``, ``[disturbance.matched]``,
``[disturbance.bias]``, ``[disturbance.wind]``, ``[disturbance.uncertainty]``, ``[sensors]``,
``[estimator]``, ``[camera]``, ``[origin]``, ``[divergence]``, ``[log]``. Unknown keys and
wrong types are errors naming the key. Presets (cumulative, as in the simulator notes):
``nominal`` (true state to the controller, no disturbance), ``matched`` (+ matched vanishing
perturbations, Remark-1 inflow), ``wind`` (+ mean wind, Dryden light, drag), ``gps``
(+ GPS/baro/IMU errors, Kalman estimate in the loop), ``full`` (+ 30 ms motor lag,
one-sample computation delay, gusts, mass/inertia error).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from typing import Any

from tarspot.errors import InputError
from tarspot.sim.control import ControllerConfig
from tarspot.sim.disturbance import BiasConfig, MatchedConfig, UncertaintyConfig, WindConfig
from tarspot.sim.estimator import EstimatorConfig
from tarspot.sim.model import Vehicle
from tarspot.sim.sensors import SensorConfig
from tarspot.sim.trajectory import TrajectoryConfig

SCENARIO_PRESETS = ("nominal", "matched", "wind", "gps", "full")


@dataclass(frozen=True)
class TimingConfig:
    """Controller period (ZOH), RK4 substeps per period, computation delay in samples."""

    period_s: float = 0.01
    substeps: int = 1
    delay_steps: int = 1

    def __post_init__(self) -> None:
        if not 1e-4 <= self.period_s <= 0.1:
            raise InputError("timing.period_s must be within 0.0001..0.1")
        if not 1 <= self.substeps <= 100:
            raise InputError("timing.substeps must be within 1..100")
        if self.delay_steps not in (0, 1):
            raise InputError("timing.delay_steps must be 0 or 1")


@dataclass(frozen=True)
class CameraTriggerConfig:
    """Camera trigger events: every ``interval_s`` or every ``distance_m`` (if > 0).

    Triggers fire during the mission phase (``rows_only``: only on survey rows).
    """

    interval_s: float = 2.0
    distance_m: float = 0.0
    rows_only: bool = False

    def __post_init__(self) -> None:
        if self.interval_s <= 0 and self.distance_m <= 0:
            raise InputError("camera: interval_s or distance_m must be > 0")
        if self.interval_s < 0 or self.distance_m < 0:
            raise InputError("camera.interval_s and camera.distance_m must be >= 0")


@dataclass(frozen=True)
class OriginConfig:
    """Home / EKF origin (WGS 84, AMSL) and the UTC time at simulation t = 0.

    Default: a maize field near Ames, Iowa (US Corn Belt), a July morning.
    """

    lat_deg: float = 42.0110
    lon_deg: float = -93.7420
    alt_m: float = 300.0
    utc_start: str = "2024-07-15T15:00:00Z"

    def __post_init__(self) -> None:
        if not -85 <= self.lat_deg <= 85 or not -180 <= self.lon_deg <= 180:
            raise InputError("origin: lat_deg must be within -85..85 and lon_deg -180..180")
        _ = self.utc_start_s  # validates the time string

    @property
    def utc_start_s(self) -> float:
        try:
            dt = datetime.fromisoformat(self.utc_start.replace("Z", "+00:00"))
        except ValueError:
            raise InputError(
                f"origin.utc_start: not an ISO 8601 time: {self.utc_start!r}"
            ) from None
        if dt.tzinfo is None:
            dt = dt.replace(tzinfo=UTC)
        return dt.timestamp()


@dataclass(frozen=True)
class InitialConfig:
    """Initial offsets from home (drawn per seed): horizontal position, heading."""

    sigma_xy_m: float = 0.1
    sigma_yaw_deg: float = 0.5


@dataclass(frozen=True)
class DivergenceConfig:
    """A run diverges on a non-finite state or when any limit is exceeded."""

    tilt_deg: float = 80.0
    rate_rad_s: float = 30.0
    position_m: float = 25.0


@dataclass(frozen=True)
class LogConfig:
    """Rates of the autopilot-style streams written by :meth:`SimResult.to_flight`."""

    rate_hz: float = 50.0
    imu_rate_hz: float = 100.0

    def __post_init__(self) -> None:
        if not 1 <= self.rate_hz <= 1000 or not 1 <= self.imu_rate_hz <= 1000:
            raise InputError("log.rate_hz and log.imu_rate_hz must be within 1..1000")


@dataclass(frozen=True)
class DisturbanceConfig:
    matched: MatchedConfig = field(default_factory=MatchedConfig)
    bias: BiasConfig = field(default_factory=BiasConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)


@dataclass(frozen=True)
class Scenario:
    """A complete, reproducible description of one simulated flight."""

    name: str = "custom"
    description: str = ""
    seed: int = 0
    duration_s: float | None = None
    vehicle: Vehicle = field(default_factory=Vehicle)
    timing: TimingConfig = field(default_factory=TimingConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    camera: CameraTriggerConfig = field(default_factory=CameraTriggerConfig)
    origin: OriginConfig = field(default_factory=OriginConfig)
    initial: InitialConfig = field(default_factory=InitialConfig)
    divergence: DivergenceConfig = field(default_factory=DivergenceConfig)
    log: LogConfig = field(default_factory=LogConfig)

    def __post_init__(self) -> None:
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise InputError("duration_s must be > 0")
        if self.seed < 0:
            raise InputError("seed must be >= 0")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "scenario") -> Scenario:
        """Build from plain data (as parsed from TOML); unknown keys raise naming the key."""
        data = {k: v for k, v in data.items() if k != "base"}
        return _build(cls, data, source, "")

    @classmethod
    def load(cls, spec: str | Path | None = None) -> Scenario:
        """A preset name, a TOML file, or None (the ``full`` preset)."""
        return cls.from_dict(_resolve(spec or "full", depth=0), source=str(spec or "full"))

    def to_dict(self) -> dict[str, Any]:
        """Plain data that :meth:`from_dict` turns back into an equal scenario."""
        d = dataclasses.asdict(self)
        return _drop_none(d)

    def with_overrides(self, overrides: dict[str, Any]) -> Scenario:
        """A copy with nested keys replaced, e.g. ``{"controller": {"kind": "pd"}}``."""
        merged = _deep_merge(self.to_dict(), overrides)
        return Scenario.from_dict(merged, source="overrides")

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps(self.to_dict())


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


def _deep_merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: malformed TOML: {e}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 TOML file") from None


def _resolve(spec: str | Path, *, depth: int) -> dict[str, Any]:
    if depth > 8:
        raise InputError("scenario: 'base' chain too deep (a cycle?)")
    s = str(spec)
    if s in SCENARIO_PRESETS:
        text = resources.files("tarspot.sim").joinpath(f"presets/{s}.toml").read_text()
        data = tomllib.loads(text)
        here: Path | None = None
    else:
        p = Path(s)
        if not p.is_file():
            raise InputError(
                f"unknown scenario {s!r}: not a preset ({', '.join(SCENARIO_PRESETS)}) "
                "nor a TOML file"
            )
        data = _read_toml(p)
        here = p.parent
        traj = data.get("trajectory")
        if isinstance(traj, dict) and isinstance(traj.get("file"), str) and traj["file"]:
            f = Path(traj["file"])
            if not f.is_absolute():  # waypoint files are relative to the scenario file
                data = _deep_merge(data, {"trajectory": {"file": str(here / f)}})
    base = data.get("base")
    if base is not None:
        if not isinstance(base, str):
            raise InputError(f"{s}: 'base' must be a preset name or a file path")
        if base not in SCENARIO_PRESETS and here is not None and not Path(base).is_absolute():
            base = str(here / base)
        data = _deep_merge(_resolve(base, depth=depth + 1), data)
    return data


def _build(cls: type, data: Any, source: str, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise InputError(f"{source}: {prefix.rstrip('.') or 'scenario'} must be a table")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    for k in data:
        if k not in known:
            raise InputError(
                f"{source}: unknown key '{prefix}{k}' (known: {', '.join(sorted(known))})"
            )
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        kwargs[k] = _coerce(hints[k], v, source, f"{prefix}{k}")
    try:
        return cls(**kwargs)
    except InputError as e:
        raise InputError(f"{source}: {e}") from None
    except (TypeError, ValueError) as e:
        raise InputError(f"{source}: {prefix.rstrip('.') or 'scenario'}: {e}") from None


def _coerce(tp: Any, v: Any, source: str, key: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None:
            return None
        return _coerce(args[0], v, source, key)
    if dataclasses.is_dataclass(tp):
        return _build(typing.cast(type, tp), v, source, key + ".")
    if tp is bool:
        if not isinstance(v, bool):
            raise InputError(f"{source}: {key} must be true or false, not {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(f"{source}: {key} must be an integer, not {v!r}")
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"{source}: {key} must be a number, not {v!r}")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise InputError(f"{source}: {key} must be a string, not {v!r}")
        return v
    return v
