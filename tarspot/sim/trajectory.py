"""Missions: the paper's circle, a lawnmower crop survey, and waypoint CSV files.

A mission is a sequence of legs (vertical take-off, holds, straight lines with smooth
acceleration, the circle, landing) sampled into a :class:`Reference` at the controller rate.
Positions are in the paper frame (x north, y east, z up, metres about home = the EKF origin).

Straight legs use a cosine velocity ramp ``v(t) = V/2 (1 - cos(pi t / t_a))`` (peak
acceleration ``a_max``) and stop at every corner, as a multicopter flying a waypoint mission
with stops does; the reference acceleration is continuous.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from tarspot.errors import InputError

FloatArray = NDArray[np.float64]

PHASE_GROUND, PHASE_TAKEOFF, PHASE_MISSION, PHASE_LANDING, PHASE_DISARMED = 0, 1, 2, 3, 4
LAND_OVERSHOOT_M = 2.0
PHASE_NAMES = {0: "ground", 1: "takeoff", 2: "mission", 3: "landing", 4: "disarmed"}


@dataclass(frozen=True)
class Reference:
    """A sampled reference trajectory.

    Attributes
    ----------
    t_s : (N,) float64
        Sample times, s (controller rate).
    pos, vel, acc : (N, 3) float64
        Reference position (m), velocity (m/s), acceleration (m/s^2), paper frame (x north,
        y east, z up).
    yaw_rad, yaw_rate_rad_s : (N,) float64
        Heading reference (clockwise from north) and its rate.
    phase : (N,) int8
        :data:`PHASE_NAMES` code per sample; metrics use ``PHASE_MISSION``.
    leg : (N,) int32
        Index of the leg each sample belongs to.
    on_row : (N,) bool
        True on survey rows (image-capture legs).
    """

    t_s: FloatArray
    pos: FloatArray
    vel: FloatArray
    acc: FloatArray
    yaw_rad: FloatArray
    yaw_rate_rad_s: FloatArray
    phase: NDArray[np.int8]
    leg: NDArray[np.int32]
    on_row: NDArray[np.bool_]
    info: dict[str, object] = field(default_factory=dict)

    def stacked(self) -> FloatArray:
        """(N, 11) controller reference ``x, y, z, vx, vy, vz, ax, ay, az, psi, dpsi``."""
        return np.ascontiguousarray(
            np.column_stack(
                [self.pos, self.vel, self.acc, self.yaw_rad, self.yaw_rate_rad_s]
            ).astype(np.float64)
        )


class Leg(Protocol):
    """A piece of mission: position/velocity/acceleration at local times ``tau`` (s)."""

    @property
    def duration_s(self) -> float: ...

    @property
    def phase(self) -> int: ...

    @property
    def on_row(self) -> bool: ...

    def eval(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]: ...


@dataclass(frozen=True)
class Hold:
    """Hover (or sit) at a point."""

    point: tuple[float, float, float]
    duration_s: float
    phase: int = PHASE_MISSION
    on_row: bool = False
    yaw_rad: float | None = None

    def eval(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        n = len(tau)
        p = np.tile(np.asarray(self.point, float), (n, 1))
        z = np.zeros((n, 3))
        return p, z, z.copy()


def _ramp_profile(length: float, v_max: float, a_max: float) -> tuple[float, float, float]:
    """(cruise speed, ramp time, total time) of a stop-to-stop move of ``length``."""
    v = v_max
    ta = math.pi * v / (2.0 * a_max)
    if v * ta > length:  # never reaches cruise: shrink V so the two ramps cover the length
        v = math.sqrt(2.0 * a_max * length / math.pi)
        ta = math.pi * v / (2.0 * a_max)
    cruise = (length - v * ta) / v if v > 0 else 0.0
    return v, ta, 2.0 * ta + max(cruise, 0.0)


@dataclass(frozen=True)
class Line:
    """Straight move from ``a`` to ``b`` (stop at both ends), cosine velocity ramps."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    v_max: float
    a_max: float
    phase: int = PHASE_MISSION
    on_row: bool = False
    yaw_rad: float | None = None

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.subtract(self.b, self.a)))

    @property
    def duration_s(self) -> float:
        if self.length_m < 1e-9:
            return 0.0
        return _ramp_profile(self.length_m, self.v_max, self.a_max)[2]

    def eval(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        a = np.asarray(self.a, float)
        b = np.asarray(self.b, float)
        length = self.length_m
        n = len(tau)
        if length < 1e-9:
            return np.tile(a, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))
        u = (b - a) / length
        v, ta, total = _ramp_profile(length, self.v_max, self.a_max)
        t = np.clip(np.asarray(tau, float), 0.0, total)
        s = np.empty(n)
        sd = np.empty(n)
        sdd = np.empty(n)
        w = math.pi / ta
        up = t < ta
        down = t > total - ta
        mid = ~(up | down)
        tu = t[up]
        s[up] = v / 2.0 * (tu - np.sin(w * tu) / w)
        sd[up] = v / 2.0 * (1.0 - np.cos(w * tu))
        sdd[up] = v / 2.0 * w * np.sin(w * tu)
        s[mid] = v * ta / 2.0 + v * (t[mid] - ta)
        sd[mid] = v
        sdd[mid] = 0.0
        td = total - t[down]  # time to go: mirror of the up ramp
        s[down] = length - v / 2.0 * (td - np.sin(w * td) / w)
        sd[down] = v / 2.0 * (1.0 - np.cos(w * td))
        sdd[down] = -v / 2.0 * w * np.sin(w * td)
        return a + s[:, None] * u, sd[:, None] * u, sdd[:, None] * u


@dataclass(frozen=True)
class YawTurn:
    """Hover at ``point`` while the heading turns the short way from ``yaw0`` to ``yaw1``
    (cosine profile, peak rate ``rate_max``)."""

    point: tuple[float, float, float]
    yaw0: float
    yaw1: float
    rate_max: float
    phase: int = PHASE_MISSION
    on_row: bool = False

    @property
    def delta(self) -> float:
        return (self.yaw1 - self.yaw0 + math.pi) % (2.0 * math.pi) - math.pi

    @property
    def duration_s(self) -> float:
        return max(math.pi * abs(self.delta) / (2.0 * self.rate_max), 0.5)

    def eval(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return Hold(self.point, self.duration_s).eval(tau)

    def eval_yaw(self, tau: FloatArray) -> tuple[FloatArray, FloatArray]:
        d = self.duration_s
        t = np.clip(np.asarray(tau, float), 0.0, d)
        w = math.pi / d
        yaw = self.yaw0 + self.delta / 2.0 * (1.0 - np.cos(w * t))
        rate = self.delta / 2.0 * w * np.sin(w * t)
        return yaw, rate


@dataclass(frozen=True)
class Circle:
    """The paper's circle: ``x = -r cos(w t) + r + x0``, ``y = -r sin(w t) + y0``, fixed z."""

    radius_m: float
    period_s: float
    altitude_m: float
    laps: float = 1.0
    center_offset: tuple[float, float] = (0.0, 0.0)
    phase: int = PHASE_MISSION
    on_row: bool = False

    @property
    def duration_s(self) -> float:
        return self.period_s * self.laps

    def eval(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = np.asarray(tau, float)
        w = 2.0 * math.pi / self.period_s
        r = self.radius_m
        x0, y0 = self.center_offset
        c, s = np.cos(w * t), np.sin(w * t)
        pos = np.column_stack([-r * c + r + x0, -r * s + y0, np.full_like(t, self.altitude_m)])
        vel = np.column_stack([r * w * s, -r * w * c, np.zeros_like(t)])
        acc = np.column_stack([r * w * w * c, r * w * w * s, np.zeros_like(t)])
        return pos, vel, acc


def sample(
    legs: list[Leg], period_s: float, *, duration_s: float | None = None, yaw_rad: float = 0.0,
    info: dict[str, object] | None = None,
) -> Reference:
    """Sample ``legs`` back to back at ``period_s``; truncate at (or hold to) ``duration_s``."""
    starts = np.cumsum([0.0] + [leg.duration_s for leg in legs])
    total = float(starts[-1])
    end = total if duration_s is None else float(duration_s)
    n = int(math.floor(end / period_s + 1e-9)) + 1
    t = (np.arange(n) * period_s).astype(np.float64)
    pos = np.zeros((n, 3))
    vel = np.zeros((n, 3))
    acc = np.zeros((n, 3))
    phase = np.full(n, PHASE_DISARMED, dtype=np.int8)
    leg_idx = np.full(n, len(legs), dtype=np.int32)
    on_row = np.zeros(n, dtype=bool)
    idx = np.searchsorted(starts, t, side="right") - 1
    for i, leg in enumerate(legs):
        sel = idx == i
        if not sel.any():
            continue
        p, v, a = leg.eval(t[sel] - starts[i])
        pos[sel], vel[sel], acc[sel] = p, v, a
        phase[sel] = leg.phase
        leg_idx[sel] = i
        on_row[sel] = leg.on_row
    after = idx >= len(legs)
    if after.any():  # past the end of the mission: sit where the last leg ended, disarmed
        last = legs[-1]
        p, _, _ = last.eval(np.array([last.duration_s]))
        pos[after] = p[0]
    yaw = np.full(n, yaw_rad)
    yaw_rate = np.zeros(n)
    current = yaw_rad
    for i, leg in enumerate(legs):
        sel = idx == i
        if isinstance(leg, YawTurn):
            if sel.any():
                yaw[sel], yaw_rate[sel] = leg.eval_yaw(t[sel] - starts[i])
            current = leg.yaw0 + leg.delta
            continue
        fixed = getattr(leg, "yaw_rad", None)
        if fixed is not None:
            current = fixed
        yaw[sel] = current
    yaw[after] = current
    yaw = (yaw + math.pi) % (2.0 * math.pi) - math.pi
    return Reference(
        t_s=t, pos=pos, vel=vel, acc=acc, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate,
        phase=phase, leg=leg_idx, on_row=on_row, info=dict(info or {}, mission_s=total),
    )  # fmt: skip


@dataclass(frozen=True)
class TrajectoryConfig:
    """The ``[trajectory]`` table of a scenario.

    ``kind`` is ``circle`` (the paper's), ``survey`` (lawnmower over a field rectangle) or
    ``waypoints`` (``file`` = CSV path). Common: take-off/landing speeds and the hover at the
    start and end of the mission.
    """

    kind: str = "circle"
    # circle
    radius_m: float = 5.0
    period_s: float = 360.0
    laps: float = 1.0
    circle_altitude_m: float = 2.3
    # survey
    field_length_m: float = 60.0
    field_width_m: float = 40.0
    field_north_m: float = 5.0
    field_east_m: float = 5.0
    row_heading_deg: float = 0.0
    altitude_m: float = 10.0
    speed_m_s: float = 3.0
    side_overlap: float = 0.7
    hfov_deg: float = 92.6
    lead_in_m: float = 0.0
    # waypoints
    file: str = ""
    return_home: bool = True
    # common
    accel_m_s2: float = 1.0
    climb_m_s: float = 0.5
    descent_m_s: float = 0.3
    hover_s: float = 3.0
    transit_speed_m_s: float = 3.0
    yaw_deg: float | None = None
    yaw_mode: str = "fixed"
    yaw_rate_deg_s: float = 45.0

    def __post_init__(self) -> None:
        if self.kind not in ("circle", "survey", "waypoints"):
            raise InputError(
                f"trajectory.kind: unknown value {self.kind!r} (expected circle, survey, waypoints)"
            )
        for k in ("radius_m", "period_s", "laps", "speed_m_s", "accel_m_s2", "climb_m_s",
                  "descent_m_s", "transit_speed_m_s", "field_length_m", "field_width_m",
                  "altitude_m", "circle_altitude_m"):  # fmt: skip
            if not getattr(self, k) > 0:
                raise InputError(f"trajectory.{k} must be > 0")
        if not 0.0 <= self.side_overlap < 0.95:
            raise InputError("trajectory.side_overlap must be within 0..0.95")
        if not 1.0 < self.hfov_deg < 179.0:
            raise InputError("trajectory.hfov_deg must be within 1..179")
        if self.yaw_mode not in ("fixed", "along-track"):
            raise InputError(
                f"trajectory.yaw_mode: unknown value {self.yaw_mode!r} (expected fixed, along-track)"
            )
        if not self.yaw_rate_deg_s > 0:
            raise InputError("trajectory.yaw_rate_deg_s must be > 0")
        if self.kind == "waypoints" and not self.file:
            raise InputError("trajectory.file: a waypoint CSV is required for kind = 'waypoints'")

    def row_spacing_m(self) -> float:
        """Cross-track spacing of survey rows: footprint width ``2 h tan(HFOV/2)`` x (1 - overlap)."""
        footprint = 2.0 * self.altitude_m * math.tan(math.radians(self.hfov_deg) / 2.0)
        return footprint * (1.0 - self.side_overlap)


def _takeoff_land(
    mission: list[Leg], first: tuple[float, float, float], last: tuple[float, float, float],
    cfg: TrajectoryConfig, home: tuple[float, float] = (0.0, 0.0),
) -> list[Leg]:  # fmt: skip
    """Vertical take-off at ``home`` (where the vehicle was armed, as its estimate has it),
    climb to the mission altitude, transit to the mission start; land where it ends."""
    ground = (home[0], home[1], 0.0)
    top = (home[0], home[1], first[2])
    legs: list[Leg] = [
        Line(ground, top, cfg.climb_m_s, cfg.accel_m_s2 / 2.0, phase=PHASE_TAKEOFF),
        Hold(top, cfg.hover_s, phase=PHASE_TAKEOFF),
    ]
    transit = Line(top, first, cfg.transit_speed_m_s, cfg.accel_m_s2, phase=PHASE_TAKEOFF)
    if transit.duration_s > 0:
        legs += [transit, Hold(first, 1.0, phase=PHASE_TAKEOFF)]
    legs += [
        *mission,
        Hold(last, cfg.hover_s, phase=PHASE_LANDING),
        # like an autopilot's land mode the target keeps descending below the ground, so the
        # vehicle touches down wherever the estimate thinks the ground is; the loop's land
        # detector disarms 0.5 s after touchdown
        Line(last, (last[0], last[1], -LAND_OVERSHOOT_M), cfg.descent_m_s, cfg.accel_m_s2 / 2.0,
             phase=PHASE_LANDING),  # fmt: skip
        Hold((last[0], last[1], -LAND_OVERSHOOT_M), 1.0, phase=PHASE_DISARMED),
    ]
    return legs


def circle_legs(cfg: TrajectoryConfig, home: tuple[float, float] = (0.0, 0.0)) -> list[Leg]:
    c = Circle(cfg.radius_m, cfg.period_s, cfg.circle_altitude_m, cfg.laps)
    p0, _, _ = c.eval(np.array([0.0]))
    p1, _, _ = c.eval(np.array([c.duration_s]))
    return _takeoff_land([c], tuple(p0[0]), tuple(p1[0]), cfg, home)  # type: ignore[arg-type]


def survey_rows(cfg: TrajectoryConfig) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Row (start, end) points in local (north, east), boustrophedon order."""
    spacing = cfg.row_spacing_m()
    n_rows = max(1, math.ceil(cfg.field_width_m / spacing))
    # centre the rows across the field
    span = (n_rows - 1) * spacing
    first = (cfg.field_width_m - span) / 2.0
    h = math.radians(cfg.row_heading_deg)
    along = np.array([math.cos(h), math.sin(h)])
    across = np.array([-math.sin(h), math.cos(h)])
    corner = np.array([cfg.field_north_m, cfg.field_east_m])
    rows = []
    for i in range(n_rows):
        off = corner + across * (first + i * spacing)
        a = off - along * cfg.lead_in_m
        b = off + along * (cfg.field_length_m + cfg.lead_in_m)
        if i % 2:
            a, b = b, a
        rows.append(((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    return rows


def _row_yaw(row: tuple[tuple[float, float], tuple[float, float]]) -> float:
    (n0, e0), (n1, e1) = row
    return math.atan2(e1 - e0, n1 - n0)


def survey_legs(cfg: TrajectoryConfig, home: tuple[float, float] = (0.0, 0.0)) -> list[Leg]:
    h = cfg.altitude_m
    rows = survey_rows(cfg)
    climb_pt = (home[0], home[1], h)
    mission: list[Leg] = []
    cur = climb_pt
    along = cfg.yaw_mode == "along-track"
    rate = math.radians(cfg.yaw_rate_deg_s)
    heading = _row_yaw(rows[0]) if along else None
    for a, b in rows:
        pa = (a[0], a[1], h)
        pb = (b[0], b[1], h)
        mission.append(Line(cur, pa, cfg.transit_speed_m_s, cfg.accel_m_s2))
        if along and heading is not None:
            new = _row_yaw((a, b))
            if abs((new - heading + math.pi) % (2 * math.pi) - math.pi) > 1e-6:
                mission.append(YawTurn(pa, heading, new, rate))
            heading = new
        mission.append(Line(pa, pb, cfg.speed_m_s, cfg.accel_m_s2, on_row=True, yaw_rad=heading))
        cur = pb
    mission.append(Line(cur, climb_pt, cfg.transit_speed_m_s, cfg.accel_m_s2))
    return _takeoff_land(
        [leg for leg in mission if leg.duration_s > 0], climb_pt, climb_pt, cfg, home
    )


def read_waypoints(path: str | Path, *, origin: object | None = None) -> list[tuple[float, ...]]:
    """Waypoints ``(north_m, east_m, alt_m, speed_m_s, hold_s)`` from a CSV file.

    Columns: ``north_m, east_m, alt_m`` (alt above home), or ``lat_deg, lon_deg, alt_m``
    (converted about ``origin``); optional ``speed_m_s`` and ``hold_s``. ``#`` starts a comment.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such waypoint file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text CSV file") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise InputError(f"{p}: needs a header and at least one waypoint")
    reader = csv.DictReader(lines)
    cols = {c.strip() for c in (reader.fieldnames or [])}
    local = {"north_m", "east_m", "alt_m"} <= cols
    geo = {"lat_deg", "lon_deg", "alt_m"} <= cols
    if not (local or geo):
        raise InputError(
            f"{p}: waypoint CSV needs columns north_m,east_m,alt_m or lat_deg,lon_deg,alt_m "
            f"(has {', '.join(sorted(cols))})"
        )
    out: list[tuple[float, ...]] = []
    for i, row in enumerate(reader, start=2):
        row = {k.strip(): (v or "").strip() for k, v in row.items() if k}
        try:
            if local:
                n, e = float(row["north_m"]), float(row["east_m"])
            else:
                from tarspot.geo.earth import Origin, geodetic_to_ned

                if not isinstance(origin, Origin):
                    raise InputError(f"{p}: lat/lon waypoints need an origin")
                nn, ee, _ = geodetic_to_ned(
                    float(row["lat_deg"]), float(row["lon_deg"]), origin.alt_m, origin
                )
                n, e = float(nn), float(ee)
            alt = float(row["alt_m"])
            speed = float(row["speed_m_s"]) if row.get("speed_m_s") else math.nan
            hold = float(row["hold_s"]) if row.get("hold_s") else 0.0
        except ValueError as ex:
            raise InputError(f"{p}: line {i}: {ex}") from None
        if not all(math.isfinite(v) for v in (n, e, alt)) or alt <= 0:
            raise InputError(f"{p}: line {i}: waypoint must be finite with alt_m > 0")
        out.append((n, e, alt, speed, hold))
    return out


def waypoint_legs(
    cfg: TrajectoryConfig, *, origin: object | None = None, home: tuple[float, float] = (0.0, 0.0)
) -> list[Leg]:
    wps = read_waypoints(cfg.file, origin=origin)
    first = (home[0], home[1], wps[0][2])
    mission: list[Leg] = []
    cur = first
    for n, e, alt, speed, hold in wps:
        pt = (n, e, alt)
        v = cfg.speed_m_s if not math.isfinite(speed) or speed <= 0 else speed
        mission.append(Line(cur, pt, v, cfg.accel_m_s2))
        if hold > 0:
            mission.append(Hold(pt, hold))
        cur = pt
    last = cur
    if cfg.return_home:
        home_alt = (home[0], home[1], cur[2])
        mission.append(Line(cur, home_alt, cfg.transit_speed_m_s, cfg.accel_m_s2))
        last = home_alt
    return _takeoff_land([leg for leg in mission if leg.duration_s > 0], first, last, cfg, home)


def build_reference(
    cfg: TrajectoryConfig, period_s: float, *, duration_s: float | None = None,
    origin: object | None = None, home: tuple[float, float] = (0.0, 0.0),
) -> Reference:  # fmt: skip
    """Sample the mission described by ``cfg`` at the controller period.

    ``home`` is the take-off point (north, east) in the navigation frame: where the autopilot
    believes the vehicle is when armed.
    """
    info: dict[str, object] = {"kind": cfg.kind}
    if cfg.kind == "circle":
        legs = circle_legs(cfg, home)
        yaw = 0.0
    elif cfg.kind == "survey":
        legs = survey_legs(cfg, home)
        if cfg.yaw_mode == "along-track":  # nose along each row (turns at row starts)
            yaw = _row_yaw(survey_rows(cfg)[0])
        else:  # rows flown both ways, nose fixed along the row axis
            yaw = math.radians(cfg.row_heading_deg)
            yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2
        info.update(row_spacing_m=cfg.row_spacing_m(), rows=len(survey_rows(cfg)))
    else:
        legs = waypoint_legs(cfg, origin=origin, home=home)
        yaw = 0.0
    if cfg.yaw_deg is not None:
        yaw = math.radians(cfg.yaw_deg)
    return sample(legs, period_s, duration_s=duration_s, yaw_rad=yaw, info=info)
