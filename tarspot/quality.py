"""Flight quality: tracking IAE/σ per axis, control effort J, blur, usable frames, coverage, GPS, sync.

Pure computation on a :class:`~tarspot.flight.Flight` and the analyzer's per-frame table.

Definitions (notes/logs.md §5, notes/simulator.md §6, paper Tables 2–3)
-----------------------------------------------------------------------
* Tracking error ``e(t) = reference(t) − estimate(t)`` per local NED axis. The reference is the logged
  position setpoint (default) or an explicit trajectory (``circle:...`` or a CSV). With setpoints the
  estimate is interpolated to the setpoint times; with an explicit reference it is evaluated at the
  estimate's times.
* ``IAE = ∫|e| dt`` (m·s), trapezoidal over log time in seconds; intervals longer than ``max_gap_s``
  (log gaps, uncontrolled stretches with NaN setpoints) are not integrated across. ``ISE = ∫e² dt``.
* ``σ`` = standard deviation of the error *signal* (m) — the paper's σ_BS/σ_PD columns are this,
  not the spread of IAE over runs (notes/simulator.md §6).
* ``J_control = Σ |u_k|`` over the logged control samples (the paper's definition, unit of the
  log's control outputs, so only comparable between logs at the same rate); ``∫|u| dt`` is given too
  because it does not depend on the logging rate.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tarspot.errors import InputError
from tarspot.flight import Flight

AXES: tuple[str, ...] = ("north", "east", "down")
#: Paper axis names for the local axes used with the circle (x -> north, y -> east, z -> up/down).
PAPER_AXES: dict[str, str] = {"north": "x", "east": "y", "down": "z"}
#: Control channels and the paper's symbols (Table 3).
CHANNELS: dict[str, str] = {"roll": "τ_φ", "pitch": "τ_θ", "thrust": "u_s", "yaw": "τ_ψ"}


# ---------------------------------------------------------------------------------- reference
@dataclass(frozen=True)
class Reference:
    """An explicit reference trajectory in local NED.

    ``kind="circle"``: the paper's circle, ``north = n0 + r (1 − cos ωτ)``,
    ``east = e0 − dir · r sin ωτ``, ``down = −z`` with ``ω = 2π / period`` and ``τ = t − t0`` (the
    paper: x = −5 cos(πt/180) + 5, y = −5 sin(πt/180), z = 2.3 m, with x → north, y → east,
    z → height above the origin). ``t0`` defaults to the first estimate sample; only
    ``laps × period`` seconds from ``t0`` are scored. ``kind="table"``: linear interpolation of a
    CSV with ``t_s, north_m, east_m, down_m``.
    """

    kind: str
    radius_m: float = 5.0
    period_s: float = 360.0
    alt_m: float = 2.3
    t0_s: float | None = None
    north0_m: float = 0.0
    east0_m: float = 0.0
    direction: float = 1.0
    laps: float = 1.0
    table: pd.DataFrame | None = field(default=None, compare=False, repr=False)
    source: str = ""

    def span(self, t_first: float) -> tuple[float, float]:
        """Scored (start, end) log times."""
        if self.kind == "table" and self.table is not None:
            t = self.table["t_s"].to_numpy(float)
            return float(t[0]), float(t[-1])
        t0 = self.t0_s if self.t0_s is not None else t_first
        return t0, t0 + self.laps * self.period_s

    def positions(self, t_s: np.ndarray, *, t_first: float) -> np.ndarray:
        """(N, 3) reference NED at log times ``t_s`` (NaN outside the scored span)."""
        t = np.asarray(t_s, float)
        lo, hi = self.span(t_first)
        inside = (t >= lo) & (t <= hi)
        if self.kind == "table" and self.table is not None:
            tt = self.table["t_s"].to_numpy(float)
            out = np.column_stack(
                [np.interp(t, tt, self.table[f"{a}_m"].to_numpy(float)) for a in AXES]
            )
        else:
            w = 2 * math.pi / self.period_s
            tau = t - lo
            out = np.column_stack(
                [
                    self.north0_m + self.radius_m * (1 - np.cos(w * tau)),
                    self.east0_m - self.direction * self.radius_m * np.sin(w * tau),
                    np.full(t.shape, -self.alt_m),
                ]
            )
        out[~inside] = np.nan
        return out


_CIRCLE_KEYS = {
    "r": "radius_m",
    "radius": "radius_m",
    "period": "period_s",
    "z": "alt_m",
    "alt": "alt_m",
    "t0": "t0_s",
    "n0": "north0_m",
    "e0": "east0_m",
    "dir": "direction",
    "laps": "laps",
}


def parse_reference(spec: str | Path) -> Reference:
    """``"circle:r=5,period=360,z=2.3[,t0=S,n0=M,e0=M,dir=±1,laps=N]"`` or a CSV path.

    The CSV needs a time column ``t_s`` (log clock) and either ``north_m, east_m, down_m`` or
    ``x, y, z`` (x north, y east, z up).
    """
    s = str(spec).strip()
    if s.lower().startswith("circle"):
        kw: dict[str, float] = {}
        body = s[len("circle") :].lstrip(":")
        for part in filter(None, (p.strip() for p in body.split(","))):
            m = re.fullmatch(r"([a-zA-Z0-9_]+)\s*=\s*([-+0-9.eE]+)", part)
            if not m or m.group(1).lower() not in _CIRCLE_KEYS:
                raise InputError(
                    f"bad --reference item {part!r}; expected circle:r=5,period=360,z=2.3"
                    " (keys r, period, z, t0, n0, e0, dir, laps)"
                )
            kw[_CIRCLE_KEYS[m.group(1).lower()]] = float(m.group(2))
        ref = Reference(kind="circle", source=s, **kw)  # type: ignore[arg-type]
        if not (ref.period_s > 0 and ref.radius_m >= 0 and ref.laps > 0):
            raise InputError(f"--reference {s!r}: period and laps must be positive, r >= 0")
        return ref
    path = Path(s)
    if not path.is_file():
        raise InputError(f"--reference {s!r}: not 'circle:...' and no such file")
    try:
        df = pd.read_csv(path)
    except Exception as e:  # pandas raises many types for bad CSV
        raise InputError(f"{path}: cannot read reference CSV ({e})") from e
    cols = {c.strip().lower(): c for c in df.columns}
    if "t_s" not in cols:
        raise InputError(f"{path}: reference CSV needs a t_s column")
    if all(f"{a}_m" in cols for a in AXES):
        tab = pd.DataFrame({"t_s": df[cols["t_s"]], **{f"{a}_m": df[cols[f"{a}_m"]] for a in AXES}})
    elif all(k in cols for k in "xyz"):
        tab = pd.DataFrame(
            {
                "t_s": df[cols["t_s"]],
                "north_m": df[cols["x"]],
                "east_m": df[cols["y"]],
                "down_m": -pd.to_numeric(df[cols["z"]], errors="coerce"),
            }
        )
    else:
        raise InputError(f"{path}: reference CSV needs north_m,east_m,down_m or x,y,z columns")
    tab = tab.apply(pd.to_numeric, errors="coerce").dropna().sort_values("t_s")
    tab = tab[~tab["t_s"].duplicated()].reset_index(drop=True)
    if len(tab) < 2:
        raise InputError(f"{path}: reference CSV has fewer than two valid rows")
    return Reference(kind="table", table=tab, source=str(path))


# ---------------------------------------------------------------------------------- integrals
def integrate_abs(t_s: np.ndarray, y: np.ndarray, *, max_gap_s: float = 1.0, power: int = 1) -> float:
    """∫|y|^power dt, trapezoidal, skipping intervals with a NaN end or longer than ``max_gap_s``."""
    t = np.asarray(t_s, float)
    a = np.abs(np.asarray(y, float)) ** power
    if len(t) < 2:
        return 0.0
    dt = np.diff(t)
    mid = 0.5 * (a[1:] + a[:-1])
    ok = np.isfinite(mid) & (dt > 0) & (dt <= max_gap_s)
    return float(np.sum(mid[ok] * dt[ok]))


def tracking_error(
    flight: Flight, *, reference: Reference | None = None
) -> pd.DataFrame | None:
    """Per-axis tracking error ``t_s, e_north_m, e_east_m, e_down_m`` (reference − estimate).

    None when there is nothing to compare (no position, or no setpoints and no reference).
    """
    pos = flight.position
    if len(pos) < 2:
        return None
    if reference is not None:
        t = pos["t_s"].to_numpy(float)
        ref = reference.positions(t, t_first=float(t[0]))
        est = pos[[f"{a}_m" for a in AXES]].to_numpy(float)
        e = ref - est
        keep = np.isfinite(e).any(axis=1)
        if keep.sum() < 2:
            return None
        return pd.DataFrame({"t_s": t[keep], **{f"e_{a}_m": e[keep, k] for k, a in enumerate(AXES)}})
    sp = flight.setpoints
    if len(sp) < 2:
        return None
    t = sp["t_s"].to_numpy(float)
    at = flight.at("position", t, columns=[f"{a}_m" for a in AXES])
    out = {"t_s": t}
    for a in AXES:
        out[f"e_{a}_m"] = sp[f"{a}_m"].to_numpy(float) - at[f"{a}_m"].to_numpy(float)
    df = pd.DataFrame(out)
    df = df[np.isfinite(df[[f"e_{a}_m" for a in AXES]].to_numpy()).any(axis=1)]
    return df.reset_index(drop=True) if len(df) >= 2 else None


# ---------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class AxisError:
    """Tracking quality on one axis: IAE (m·s), ISE (m²·s), σ, mean and max |e| (m), seconds scored."""

    axis: str
    iae_m_s: float
    ise_m2_s: float
    sigma_m: float
    mean_m: float
    max_abs_m: float
    duration_s: float


@dataclass(frozen=True)
class ControlEffort:
    """J for one control channel: Σ|u| (paper), ∫|u| dt, activity Σ|Δu|, in the log's unit."""

    channel: str
    symbol: str
    j_sum: float
    j_int_s: float
    activity: float
    n_samples: int
    rate_hz: float
    unit: str


@dataclass(frozen=True)
class BlurStats:
    """Sharpness of the sampled frames (variance of Laplacian and ratio to the rolling baseline)."""

    n_frames: int
    varlap_median: float
    varlap_p10: float
    varlap_p90: float
    ratio_median: float
    ratio_p10: float
    frac_blurred: float
    corr_rate_pearson: float
    corr_rate_spearman: float
    corr_speed_pearson: float


@dataclass(frozen=True)
class GpsQuality:
    n_fixes: int
    rate_hz: float
    fix3d_frac: float
    rtk_frac: float
    hdop_median: float
    hdop_max: float
    satellites_median: float
    satellites_min: float
    longest_gap_s: float


@dataclass(frozen=True)
class FlightQuality:
    """Everything ``quality.json`` holds. ``tracking`` is empty when unavailable (``tracking_note``)."""

    tracking: tuple[AxisError, ...]
    tracking_source: str
    tracking_note: str
    controls: tuple[ControlEffort, ...]
    controls_note: str
    blur: BlurStats | None
    frames_sampled: int
    frames_usable: int
    frames_failed: int
    usable_frac: float
    coverage_m2: float
    gps: GpsQuality | None
    sync: dict[str, Any]
    duration_s: float
    distance_m: float
    tracking_window_s: tuple[float, float] | None = None
    """Log-time span the tracking error and control effort were scored over."""
    tracking_window_source: str = ""
    """``"given"`` (``--tracking-window``), ``"auto"`` (cruise phase found in the log),
    ``"reference"`` or ``"all"`` (no cruise phase found: the whole log)."""

    def axis(self, name: str) -> AxisError | None:
        return next((a for a in self.tracking if a.axis == name), None)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dictionary (NaN kept as float; the JSON writer maps it to null)."""
        return asdict(self)

    def headline(self) -> str:
        """One line for the end-of-run summary."""
        parts = []
        if self.tracking:
            parts.append(
                "IAE " + "/".join(f"{a.iae_m_s:.1f}" for a in self.tracking) + " m·s (N/E/D)"
            )
        else:
            parts.append("tracking error unavailable")
        parts.append(f"{self.usable_frac * 100:.0f}% frames usable")
        if self.blur is not None and math.isfinite(self.blur.corr_rate_pearson):
            parts.append(f"blur~rate r={self.blur.corr_rate_pearson:+.2f}")
        if self.gps is not None:
            parts.append(f"GPS hdop {self.gps.hdop_median:.1f}")
        res = self.sync.get("residual_s")
        if isinstance(res, float) and math.isfinite(res):
            parts.append(f"sync {self.sync.get('method', '')} residual {res * 1000:.2g} ms")
        return ", ".join(parts)


# ---------------------------------------------------------------------------------- pieces
def axis_errors(err: pd.DataFrame, *, max_gap_s: float = 1.0) -> tuple[AxisError, ...]:
    """IAE/ISE/σ per axis of a :func:`tracking_error` table."""
    t = err["t_s"].to_numpy(float)
    out = []
    for a in AXES:
        e = err[f"e_{a}_m"].to_numpy(float)
        fin = np.isfinite(e)
        if fin.sum() < 2:
            continue
        dt = np.diff(t)
        ok = np.isfinite(e[1:]) & np.isfinite(e[:-1]) & (dt <= max_gap_s) & (dt > 0)
        out.append(
            AxisError(
                axis=a,
                iae_m_s=integrate_abs(t, e, max_gap_s=max_gap_s),
                ise_m2_s=integrate_abs(t, e, max_gap_s=max_gap_s, power=2),
                sigma_m=float(np.std(e[fin])),
                mean_m=float(np.mean(e[fin])),
                max_abs_m=float(np.max(np.abs(e[fin]))),
                duration_s=float(np.sum(dt[ok])),
            )
        )
    return tuple(out)


def control_effort(
    flight: Flight, *, t_range: tuple[float, float] | None = None, max_gap_s: float = 1.0
) -> tuple[ControlEffort, ...]:
    """J per control channel (roll, pitch, thrust, yaw) within ``t_range`` (log clock)."""
    c = flight.controls
    if len(c) == 0:
        return ()
    if t_range is not None:
        c = c[(c["t_s"] >= t_range[0]) & (c["t_s"] <= t_range[1])]
    t = c["t_s"].to_numpy(float)
    out = []
    for ch, sym in CHANNELS.items():
        u = pd.to_numeric(c[ch], errors="coerce").to_numpy(float)
        fin = np.isfinite(u)
        if fin.sum() < 2:
            continue
        span = float(t[fin][-1] - t[fin][0])
        out.append(
            ControlEffort(
                channel=ch,
                symbol=sym,
                j_sum=float(np.sum(np.abs(u[fin]))),
                j_int_s=integrate_abs(t, u, max_gap_s=max_gap_s),
                activity=float(np.nansum(np.abs(np.diff(u[fin])))),
                n_samples=int(fin.sum()),
                rate_hz=(fin.sum() - 1) / span if span > 0 else float("nan"),
                unit=flight.controls_unit,
            )
        )
    return tuple(out)


def _corr(x: np.ndarray, y: np.ndarray, *, rank: bool = False) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    a, b = x[ok], y[ok]
    if rank:
        a = pd.Series(a).rank().to_numpy()
        b = pd.Series(b).rank().to_numpy()
    if np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def blur_stats(frames: pd.DataFrame, *, max_blur: float) -> BlurStats | None:
    """Blur statistics of a frames table with ``blur_varlap``, ``blur_ratio`` and ``rate_rad_s``.

    ``frac_blurred``: share of frames whose ratio to the rolling baseline is below ``max_blur``.
    Correlations: blur *amount* (1 − ratio) against body-rate magnitude and ground speed; a positive
    value means faster rotation gave blurrier frames.
    """
    if len(frames) == 0 or "blur_ratio" not in frames:
        return None
    v = frames["blur_varlap"].to_numpy(float)
    r = frames["blur_ratio"].to_numpy(float)
    if not np.isfinite(r).any():
        return None
    amount = 1.0 - r
    rate = frames["rate_rad_s"].to_numpy(float) if "rate_rad_s" in frames else np.full(len(r), np.nan)
    speed = frames["speed_m_s"].to_numpy(float) if "speed_m_s" in frames else np.full(len(r), np.nan)
    q = lambda a, p: float(np.nanpercentile(a, p)) if np.isfinite(a).any() else float("nan")  # noqa: E731
    return BlurStats(
        n_frames=len(frames),
        varlap_median=q(v, 50),
        varlap_p10=q(v, 10),
        varlap_p90=q(v, 90),
        ratio_median=q(r, 50),
        ratio_p10=q(r, 10),
        frac_blurred=float(np.mean(r[np.isfinite(r)] < max_blur)),
        corr_rate_pearson=_corr(amount, rate),
        corr_rate_spearman=_corr(amount, rate, rank=True),
        corr_speed_pearson=_corr(amount, speed),
    )


def gps_quality(flight: Flight) -> GpsQuality | None:
    g = flight.gps
    if len(g) == 0:
        return None
    t = g["t_s"].to_numpy(float)
    fix = pd.to_numeric(g["fix_type"], errors="coerce").to_numpy(float)
    hd = pd.to_numeric(g["hdop"], errors="coerce").to_numpy(float)
    sat = pd.to_numeric(g["satellites"], errors="coerce").to_numpy(float)
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    nanq = lambda a, f: float(f(a)) if np.isfinite(a).any() else float("nan")  # noqa: E731
    return GpsQuality(
        n_fixes=len(g),
        rate_hz=(len(t) - 1) / span if span > 0 else float("nan"),
        fix3d_frac=float(np.mean(fix >= 3)),
        rtk_frac=float(np.mean(fix >= 5)),
        hdop_median=nanq(hd, np.nanmedian),
        hdop_max=nanq(hd, np.nanmax),
        satellites_median=nanq(sat, np.nanmedian),
        satellites_min=nanq(sat, np.nanmin),
        longest_gap_s=float(np.max(np.diff(t))) if len(t) > 1 else float("nan"),
    )


def coverage_area_m2(footprints: Sequence[np.ndarray], *, resolution_m: float = 0.5) -> float:
    """Area of the union of ground footprints ((K, 2) north/east polygons), by rasterising.

    The raster step grows if needed so the canvas stays ≤ 4096² cells.
    """
    from skimage.draw import polygon as fill_polygon

    polys = [np.asarray(p, float) for p in footprints if len(p) >= 3]
    if not polys:
        return 0.0
    allp = np.vstack(polys)
    lo = allp.min(axis=0)
    ext = allp.max(axis=0) - lo
    res = max(resolution_m, float(ext.max()) / 4096.0, 1e-3)
    shape = (int(ext[0] / res) + 2, int(ext[1] / res) + 2)
    canvas = np.zeros(shape, bool)
    for poly in polys:
        # pixel (r, c) covers [r, r+1) x [c, c+1) raster units; its centre decides membership
        rr, cc = fill_polygon((poly[:, 0] - lo[0]) / res - 0.5, (poly[:, 1] - lo[1]) / res - 0.5, shape)
        canvas[rr, cc] = True
    return float(canvas.sum()) * res * res


def sync_summary(alignment: Any | None) -> dict[str, Any]:
    """Plain description of a ``sync.Alignment`` (a, b, drift, method, residual, confidence)."""
    if alignment is None:
        return {"method": "none"}
    a = float(getattr(alignment, "a", 1.0))
    return {
        "method": str(getattr(alignment, "method", "")),
        "offset_s": float(getattr(alignment, "b", float("nan"))),
        "drift_ppm": (a - 1.0) * 1e6,
        "residual_s": float(getattr(alignment, "residual_s", float("nan"))),
        "confidence": float(getattr(alignment, "confidence", float("nan"))),
        "notes": [str(n) for n in (getattr(alignment, "notes", ()) or ())],
    }


def mission_window(
    flight: Flight, *, min_height_m: float = 0.5, tol_frac: float = 0.05, tol_min_m: float = 0.3
) -> tuple[float, float] | None:
    """The trajectory-tracking phase of a flight: take-off and landing excluded (log clock, s).

    The paper scores IAE over the "trajectory tracking phase" only; a whole-log IAE is dominated by
    the climb and descent. The phase is where the commanded height (setpoint, else the estimate)
    stays within ``max(tol_min_m, tol_frac x cruise)`` of the cruise height, the median height
    while airborne; the window runs from the first to the last such sample. None when no such
    phase covers at least a fifth of the airborne time.
    """
    src = flight.setpoints if len(flight.setpoints) > 1 else flight.position
    if len(src) < 2:
        return None
    t = src["t_s"].to_numpy(np.float64)
    down = src["down_m"].to_numpy(np.float64)
    ok = np.isfinite(down)
    if ok.sum() < 2:
        return None
    t, down = t[ok], down[ok]
    pos_down = flight.position["down_m"].to_numpy(np.float64) if len(flight.position) else down
    ground = float(np.nanpercentile(pos_down, 99))  # the lowest the vehicle got: the ground
    h = ground - down
    top = float(np.nanmax(h))
    airborne = h > max(min_height_m, 0.2 * top)
    if airborne.sum() < 2:
        return None
    cruise = float(np.median(h[airborne]))
    near = airborne & (np.abs(h - cruise) <= max(tol_min_m, tol_frac * cruise))
    if not near.any():
        return None
    t_air = float(t[airborne][-1] - t[airborne][0])
    t0, t1 = float(t[near][0]), float(t[near][-1])
    if t_air <= 0 or (t1 - t0) < 0.2 * t_air:
        return None
    return t0, t1


def assess(
    flight: Flight,
    *,
    reference: Reference | None = None,
    frames: pd.DataFrame | None = None,
    footprints: Sequence[np.ndarray] = (),
    alignment: Any | None = None,
    frames_failed: int = 0,
    max_blur: float = 0.5,
    max_gap_s: float = 1.0,
    t_range_s: tuple[float, float] | None = None,
) -> FlightQuality:
    """Assess a flight (and, when given, the analyzer's frames table and footprints).

    ``frames`` columns used: ``blur_varlap, blur_ratio, rate_rad_s, speed_m_s, usable`` (bool).
    Tracking is scored over the reference's span (explicit reference) or wherever setpoints exist,
    cut to ``t_range_s`` (log clock, e.g. the paper's "trajectory tracking phase") when given;
    control effort over the same span.
    """
    err = tracking_error(flight, reference=reference)
    window_source = "given" if t_range_s is not None else ""
    if t_range_s is None and reference is None and err is not None:
        t_range_s = mission_window(flight)
        window_source = "auto" if t_range_s is not None else "all"
    elif t_range_s is None and reference is not None:
        window_source = "reference"
    if err is not None and t_range_s is not None:
        err = err[(err["t_s"] >= t_range_s[0]) & (err["t_s"] <= t_range_s[1])].reset_index(drop=True)
        if len(err) < 2:
            err = None
    if err is not None:
        tracking = axis_errors(err, max_gap_s=max_gap_s)
        source = f"reference {reference.source}" if reference is not None else "logged setpoints"
        note = ""
        span = (float(err["t_s"].iloc[0]), float(err["t_s"].iloc[-1]))
        what = {
            "auto": "tracking phase found in the log (take-off/landing excluded)",
            "given": "--tracking-window",
            "all": "whole log: no steady tracking phase found",
            "reference": "span of the reference",
        }.get(window_source, "")
        source += f", log time {span[0]:.1f}-{span[1]:.1f} s" + (f" ({what})" if what else "")
    else:
        tracking, source, span = (), "", None
        note = (
            "tracking error unavailable: the log has no position setpoints and no --reference"
            if reference is None
            else "tracking error unavailable: the reference does not overlap the logged position"
        )
        if len(flight.position) < 2:
            note = "tracking error unavailable: the log has no local position"
    controls = control_effort(flight, t_range=span, max_gap_s=max_gap_s)
    cnote = "" if controls else "control outputs not logged"
    n_s = len(frames) if frames is not None else 0
    usable = int(frames["usable"].sum()) if frames is not None and "usable" in frames else n_s
    pos = flight.position
    dist = 0.0
    if len(pos) > 1:
        dn = np.diff(pos["north_m"].to_numpy(float))
        de = np.diff(pos["east_m"].to_numpy(float))
        dist = float(np.nansum(np.hypot(dn, de)))
    return FlightQuality(
        tracking=tracking,
        tracking_source=source,
        tracking_note=note,
        controls=controls,
        controls_note=cnote,
        blur=blur_stats(frames, max_blur=max_blur) if frames is not None else None,
        frames_sampled=n_s,
        frames_usable=usable,
        frames_failed=int(frames_failed),
        usable_frac=usable / n_s if n_s else 0.0,
        coverage_m2=coverage_area_m2(footprints),
        gps=gps_quality(flight),
        sync=sync_summary(alignment),
        duration_s=flight.duration_s,
        distance_m=dist,
        tracking_window_s=span,
        tracking_window_source=window_source if span is not None else "",
    )


# ---------------------------------------------------------------------------------- tables
def _num(x: float, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}" if abs(x) < 1e5 else f"{x:,.0f}"


def quality_tables(
    qualities: Sequence[FlightQuality] | FlightQuality,
    labels: Sequence[str] | None = None,
) -> dict[str, list[list[str]]]:
    """Rows for the paper's Table 2 (IAE and σ per axis) and Table 3 (J per channel).

    With several flights (e.g. BS and PD) the columns are, as in the paper,
    ``Performance Index | IAE per flight | σ per flight``. Row 0 is the header.
    """
    qs = [qualities] if isinstance(qualities, FlightQuality) else list(qualities)
    labels = list(labels) if labels else (["flight"] if len(qs) == 1 else [f"#{i + 1}" for i in range(len(qs))])
    t2 = [["Performance Index", *labels, *[f"σ_{lab}" for lab in labels]]]
    for a in AXES:
        row = [f"IAE{PAPER_AXES[a]} ({a}) [m·s]"]
        sig = []
        for q in qs:
            ax = q.axis(a)
            row.append(_num(ax.iae_m_s) if ax else "-")
            sig.append(_num(ax.sigma_m) if ax else "-")
        t2.append(row + sig)
    t3 = [["Performance Index", *labels]]
    for ch, sym in CHANNELS.items():
        row = [f"J_{sym} ({ch})"]
        for q in qs:
            c = next((c for c in q.controls if c.channel == ch), None)
            row.append(_num(c.j_sum) if c else "-")
        t3.append(row)
    return {"table2": t2, "table3": t3}


def format_tables(tables: Mapping[str, list[list[str]]]) -> str:
    """Plain-text rendering of :func:`quality_tables`."""
    blocks = []
    titles = {
        "table2": "Table 2 layout: IAE for the trajectory-tracking phase",
        "table3": "Table 3 layout: absolute control values J = Σ|u|",
    }
    for key, rows in tables.items():
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = [titles.get(key, key)]
        for k, r in enumerate(rows):
            lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
            if k == 0:
                lines.append("  ".join("-" * w for w in widths))
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)
