"""Video <-> flight-log time alignment, poses per frame and frame selection.

An :class:`Alignment` maps the video clock to the log clock: ``t_log_s = a * t_video_s + b``
(``a`` = 1 + relative drift, ``b`` = offset). Methods (see ``docs/sync.md``):

``gps``      camera UTC from GPSU (median over locked payloads, skipping the stale first one)
             against the log's GPS UTC (``Flight.utc_offset_s``; the log's own drift against UTC
             is fitted from its fixes).
``gyro``     camera gyro (GPMF GYRO) against the log's IMU gyro (or body rates): a coarse,
             rotation-invariant search on |omega|, the camera->body rotation by Kabsch on the
             coarsely aligned samples, then a fine per-window search (~1 ms) and a robust line
             through the window offsets for the drift.
``flow``     image-motion rates from optical flow (OpenCV) against the log's body rates, for
             videos without telemetry (same coarse/fine scheme; a least-squares linear map
             replaces the rotation because the image scale is only approximately known).
``trigger``  the log's camera trigger events matched to frames.
``manual``   ``time_offset_s`` given by the user (``a = 1``).
``auto``     gps to seed, gyro (or flow without telemetry) to refine; the notes say which ran.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from tarspot.errors import InputError, MissingDataError, NoOverlapError, SyncError
from tarspot.flight import Flight
from tarspot.progress import ProgressFn

if TYPE_CHECKING:
    from tarspot.geo.camera import Camera
    from tarspot.video.gpmf import Telemetry
    from tarspot.video.reader import Video

log = logging.getLogger(__name__)

__all__ = [
    "METHODS",
    "Alignment",
    "Diagnostics",
    "align",
    "align_flow",
    "align_gps",
    "align_gyro",
    "align_manual",
    "align_trigger",
    "body_rates_from_attitude",
    "check_overlap",
    "frame_poses",
    "image_motion_rates",
    "select_frames",
]

METHODS = ("auto", "gps", "gyro", "flow", "trigger", "manual")
FloatArray = NDArray[np.float64]

#: Default horizontal field of view (deg) for the pinhole footprint fallback: HERO8 Linear 16:9.
DEFAULT_HFOV_DEG = 92.6


@dataclass(frozen=True)
class Diagnostics:
    """Arrays for plotting a sync (not part of the JSON output).

    ``lags_s``/``score``: the coarse search curve (score = correlation coefficient, or for
    ``gps``/``trigger`` a histogram of per-sample offsets); ``t_log_s``, ``log_signal``,
    ``video_signal``: the two signals on the log clock after alignment (same units), one column
    per axis; ``labels``: axis names.
    """

    lags_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    score: FloatArray = field(default_factory=lambda: np.zeros(0))
    peak_lag_s: float = math.nan
    t_log_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    log_signal: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    video_signal: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    labels: tuple[str, ...] = ()
    score_label: str = "correlation"
    signal_label: str = ""


@dataclass(frozen=True)
class Alignment:
    """``t_log_s = a * t_video_s + b``.

    Attributes
    ----------
    a : float
        Clock rate ratio (1 + drift); ``(a - 1) * 1e6`` is the drift in ppm.
    b : float
        Offset (s): log time of video time 0.
    method : str
        What produced it (``"gps"``, ``"gyro"``, ``"gps+gyro"``, ``"flow"``, ``"trigger"``,
        ``"manual"`` ...).
    residual_s : float
        RMS disagreement of the evidence with the fitted line (s); NaN when unknown (manual).
    confidence : float
        0..1: how much to trust it (correlation of the aligned signals, number of independent
        windows, ambiguity of the peak). Below ~0.5 check the ``--plot``.
    notes : tuple of str
        Human-readable statements (which methods ran, what was skipped and why).
    details : dict
        JSON-able method details (per-window offsets, rotation, counts...).
    """

    a: float = 1.0
    b: float = 0.0
    method: str = "manual"
    residual_s: float = math.nan
    confidence: float = 0.0
    notes: tuple[str, ...] = ()
    details: dict[str, Any] = field(default_factory=dict)
    diagnostics: Diagnostics | None = field(default=None, compare=False, repr=False)

    @property
    def offset_s(self) -> float:
        return self.b

    @property
    def drift_ppm(self) -> float:
        return (self.a - 1.0) * 1e6

    def to_log(self, t_video_s: ArrayLike) -> FloatArray:
        """Log time (s) of video time(s)."""
        return self.a * np.asarray(t_video_s, dtype=np.float64) + self.b

    def to_video(self, t_log_s: ArrayLike) -> FloatArray:
        """Video time (s) of log time(s)."""
        return (np.asarray(t_log_s, dtype=np.float64) - self.b) / self.a

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able summary."""
        return {
            "method": self.method,
            "offset_s": self.b,
            "a": self.a,
            "drift_ppm": self.drift_ppm,
            "residual_s": self.residual_s,
            "confidence": self.confidence,
            "notes": list(self.notes),
            "details": self.details,
        }

    def with_notes(self, *notes: str, method: str | None = None) -> Alignment:
        return replace(self, notes=(*self.notes, *notes), method=method or self.method)


# ============================================================================ helpers
def _span(df: pd.DataFrame) -> tuple[float, float]:
    t = df["t_s"].to_numpy(np.float64)
    return (float(t[0]), float(t[-1])) if len(t) else (math.nan, math.nan)


def _iso(unix_s: float) -> str:
    return pd.Timestamp(unix_s, unit="s", tz="UTC").isoformat().replace("+00:00", "Z")


def _lowpass(x: FloatArray, fs: float, fc: float) -> FloatArray:
    """Zero-phase low-pass along axis 0: the magnitude of a 2nd-order Butterworth applied forward
    and backward (what ``filtfilt`` does), in the frequency domain with reflected padding.

    Done with numpy's FFT rather than ``scipy.signal``, whose import alone costs seconds.
    """
    n = len(x)
    if n < 16 or fc >= 0.45 * fs:
        return x
    pad = min(n - 1, int(3.0 * fs / fc))
    xp = np.pad(x, [(pad, pad)] + [(0, 0)] * (x.ndim - 1), mode="reflect")
    f = np.fft.rfftfreq(len(xp), 1.0 / fs)
    h = 1.0 / (1.0 + (f / fc) ** 4)  # |H|^2 of a 2nd-order Butterworth
    spec = np.fft.rfft(xp, axis=0)
    spec *= h.reshape((-1,) + (1,) * (x.ndim - 1))
    y: FloatArray = np.fft.irfft(spec, n=len(xp), axis=0)[pad : pad + n]
    return y


def _uniform(
    t: FloatArray, v: FloatArray, fs: float, t0: float | None = None, t1: float | None = None
) -> tuple[FloatArray, FloatArray]:
    lo = t[0] if t0 is None else max(t0, t[0])
    hi = t[-1] if t1 is None else min(t1, t[-1])
    if hi <= lo:
        return np.zeros(0), np.zeros((0, v.shape[1]))
    grid = lo + np.arange(int(math.floor((hi - lo) * fs)) + 1) / fs
    out = np.column_stack([np.interp(grid, t, v[:, i]) for i in range(v.shape[1])])
    return grid, out


def _robust_line(
    x: FloatArray, y: FloatArray, w: FloatArray | None = None
) -> tuple[float, float, NDArray[np.bool_]]:
    """Weighted LS line y = s*x + c with 3-MAD outlier rejection; returns (s, c, inlier mask)."""
    w = np.ones_like(x) if w is None else w
    keep = np.isfinite(x) & np.isfinite(y) & (w > 0)
    s, c = 0.0, float(np.median(y[keep])) if keep.any() else math.nan
    for _ in range(4):
        if keep.sum() >= 3 and np.ptp(x[keep]) > 0:
            s, c = (float(v) for v in np.polyfit(x[keep], y[keep], 1, w=np.sqrt(w[keep])))
        elif keep.any():
            s, c = 0.0, float(np.average(y[keep], weights=w[keep]))
        r = y - (s * x + c)
        mad = float(np.median(np.abs(r[keep]))) * 1.4826 if keep.any() else 0.0
        new = keep & (np.abs(r) <= max(3.0 * mad, 1e-6))
        if new.sum() < max(2, int(0.5 * keep.sum())) or (new == keep).all():
            break
        keep = new
    return s, c, keep


def _ncc_lags(
    x: FloatArray, y: FloatArray, lag_lo: int, lag_hi: int, min_overlap: int
) -> tuple[NDArray[np.int64], FloatArray]:
    """Pearson correlation of x[i] with y[i+L] over their overlap, for integer lags L."""
    n, m = len(x), len(y)
    lags = np.arange(max(lag_lo, -(n - 1)), min(lag_hi, m - 1) + 1)
    if len(lags) == 0:
        return lags, np.zeros(0)
    nfft = 1 << int(math.ceil(math.log2(n + m)))
    full = np.fft.irfft(np.fft.rfft(y, nfft) * np.conj(np.fft.rfft(x, nfft)), nfft)
    sxy = full[lags % nfft]  # sum_i x[i] y[i + L]
    cx = np.concatenate([[0.0], np.cumsum(x)])
    cxx = np.concatenate([[0.0], np.cumsum(x * x)])
    cy = np.concatenate([[0.0], np.cumsum(y)])
    cyy = np.concatenate([[0.0], np.cumsum(y * y)])
    i0 = np.maximum(0, -lags)
    i1 = np.minimum(n, m - lags)
    cnt = (i1 - i0).astype(np.float64)
    sx = cx[i1] - cx[i0]
    sxx = cxx[i1] - cxx[i0]
    sy = cy[i1 + lags] - cy[i0 + lags]
    syy = cyy[i1 + lags] - cyy[i0 + lags]
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sxy - sx * sy / cnt
        vx = sxx - sx * sx / cnt
        vy = syy - sy * sy / cnt
        r = cov / np.sqrt(np.maximum(vx, 0.0) * np.maximum(vy, 0.0))
    r = np.where((cnt >= min_overlap) & np.isfinite(r), r, -np.inf)
    return lags, r


def _parabola(y0: float, y1: float, y2: float) -> float:
    """Vertex offset (in steps, -0.5..0.5 typically) of a parabola through 3 equally spaced points."""
    d = y0 - 2.0 * y1 + y2
    if not np.isfinite(d) or d == 0:
        return 0.0
    return float(np.clip(0.5 * (y0 - y2) / d, -1.0, 1.0))


def _kabsch(src: FloatArray, dst: FloatArray) -> FloatArray:
    """Rotation R minimising sum ||R src_i - dst_i||^2 (rows are samples)."""
    h = src.T @ dst
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r: FloatArray = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r


def _log_rates(flight: Flight) -> tuple[FloatArray, FloatArray, str]:
    """(t, omega (N,3) body FRD rad/s, source) from the log's IMU gyro, else its body rates."""
    imu = flight.imu
    if len(imu):
        v = imu[["gx_rad_s", "gy_rad_s", "gz_rad_s"]].to_numpy(np.float64)
        ok = np.isfinite(v).all(axis=1)
        if ok.sum() >= 10:
            return imu["t_s"].to_numpy(np.float64)[ok], v[ok], "imu gyro"
    rates = flight.rates
    if len(rates):
        v = rates[["p_rad_s", "q_rad_s", "r_rad_s"]].to_numpy(np.float64)
        ok = np.isfinite(v).all(axis=1)
        if ok.sum() >= 10:
            return rates["t_s"].to_numpy(np.float64)[ok], v[ok], "body rates"
    att = flight.attitude
    if len(att) >= 20:
        a = att[["roll_rad", "pitch_rad", "yaw_rad"]].to_numpy(np.float64)
        ok = np.isfinite(a).all(axis=1)
        t = att["t_s"].to_numpy(np.float64)[ok]
        if ok.sum() >= 20 and np.median(np.diff(t)) <= 0.1:
            return t, body_rates_from_attitude(t, a[ok]), "body rates derived from attitude"
    raise MissingDataError(
        "log has no IMU gyro, body rates or attitude (>= 10 Hz): this sync method needs one"
    )


def body_rates_from_attitude(t_s: FloatArray, rpy_rad: FloatArray) -> FloatArray:
    """Body FRD rates (N, 3) from ZYX Euler angles (N, 3) by differentiation (yaw unwrapped).

    ``p = phi' - psi' sin(theta)``, ``q = theta' cos(phi) + psi' sin(phi) cos(theta)``,
    ``r = -theta' sin(phi) + psi' cos(phi) cos(theta)``.
    """
    phi, theta, psi = rpy_rad[:, 0], rpy_rad[:, 1], np.unwrap(rpy_rad[:, 2])
    dphi, dtheta, dpsi = (np.gradient(x, t_s) for x in (np.unwrap(phi), theta, psi))
    p = dphi - dpsi * np.sin(theta)
    q = dtheta * np.cos(phi) + dpsi * np.sin(phi) * np.cos(theta)
    r = -dtheta * np.sin(phi) + dpsi * np.cos(phi) * np.cos(theta)
    return np.column_stack([p, q, r])


def _log_span(flight: Flight) -> tuple[float, float]:
    lo, hi = flight.time_span_s
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise MissingDataError("log has no timed samples")
    return lo, hi


def check_overlap(alignment: Alignment, video_span_s: tuple[float, float], flight: Flight) -> None:
    """Raise :class:`NoOverlapError` when the aligned video does not overlap the log in time."""
    v0, v1 = (float(x) for x in alignment.to_log(np.asarray(video_span_s)))
    l0, l1 = _log_span(flight)
    if v1 < l0 or v0 > l1:
        msg = (
            f"video and log do not overlap in time: the video covers log time {v0:.3f} to "
            f"{v1:.3f} s, the log covers {l0:.3f} to {l1:.3f} s"
        )
        if flight.utc_offset_s is not None:
            u = flight.utc_offset_s
            msg += (
                f" (video {_iso(v0 + u)} to {_iso(v1 + u)} UTC, "
                f"log {_iso(l0 + u)} to {_iso(l1 + u)} UTC)"
            )
        raise NoOverlapError(msg)


# ============================================================================ manual
def align_manual(time_offset_s: float, *, drift_ppm: float = 0.0) -> Alignment:
    """``t_log = t_video + time_offset_s`` (optionally with a known drift)."""
    if not math.isfinite(time_offset_s):
        raise InputError(f"time offset must be a finite number of seconds (got {time_offset_s})")
    return Alignment(
        a=1.0 + drift_ppm * 1e-6,
        b=float(time_offset_s),
        method="manual",
        residual_s=math.nan,
        confidence=1.0,
        notes=(f"manual offset {time_offset_s:+.3f} s given by the user",),
    )


# ============================================================================ gps
def _camera_utc(tel: Telemetry) -> tuple[FloatArray, FloatArray, list[str]]:
    g = tel.gpsu
    notes: list[str] = []
    if len(g) == 0:
        raise SyncError("video telemetry has no GPS time (GPSU): gps sync unavailable")
    locked = g[g["fix"] >= 2]
    if len(locked) == 0:
        raise SyncError(
            f"camera GPS never locked (GPSF < 2 in all {len(g)} payloads): gps sync unavailable"
        )
    t = locked["t_s"].to_numpy(np.float64)
    u = locked["utc_s"].to_numpy(np.float64)
    if len(g) >= 3 and float(g["t_s"].iloc[0]) == t[0]:
        # The first payload's GPSU is stale by ~1.3-1.5 s on real cameras.
        t, u = t[1:], u[1:]
        notes.append("first GPSU payload skipped (stale on real GoPros)")
    return t, u, notes


def align_gps(tel: Telemetry | None, flight: Flight) -> Alignment:
    """Align by GPS UTC: camera GPSU vs the log's GPS time.

    Raises
    ------
    SyncError
        No telemetry, no GPSU or the camera never locked.
    MissingDataError
        The log has no GPS UTC.
    NoOverlapError
        Camera and log UTC spans do not overlap.
    """
    if tel is None:
        raise SyncError("video has no GPMF telemetry: gps sync unavailable")
    if flight.utc_offset_s is None:
        raise MissingDataError("log has no GPS time (UTC): gps sync unavailable")
    t, u, notes = _camera_utc(tel)
    d = u - t  # UTC - video time
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    a_c, b_c = 1.0, float(np.median(d))
    keep = np.abs(d - b_c) <= max(5.0 * 1.4826 * float(np.median(np.abs(d - b_c))), 0.2)
    if span >= 120.0 and keep.sum() >= 20:
        s, c, k2 = _robust_line(t[keep], d[keep])
        resid = d[keep][k2] - (s * t[keep][k2] + c)
        sigma_s = float(np.std(resid)) / (np.std(t[keep][k2]) * math.sqrt(k2.sum()) + 1e-12)
        if abs(s) > 3.0 * sigma_s and abs(s) < 1e-3:
            a_c, b_c = 1.0 + s, c
    resid = d[keep] - ((a_c - 1.0) * t[keep] + b_c)
    # The log's clock against UTC (a = 1 unless its fixes show drift).
    a_l, b_l = 1.0, float(flight.utc_offset_s)
    gps = flight.gps
    if len(gps) >= 20 and "utc_s" in gps:
        gt = gps["t_s"].to_numpy(np.float64)
        gu = pd.to_numeric(gps["utc_s"], errors="coerce").to_numpy(np.float64)
        fix = pd.to_numeric(gps["fix_type"], errors="coerce").to_numpy(np.float64)
        ok = np.isfinite(gu) & (gu > 946_684_800.0) & (fix >= 3)
        if ok.sum() >= 20 and np.ptp(gt[ok]) >= 120.0:
            s, c, kk = _robust_line(gt[ok], gu[ok] - gt[ok])
            r = (gu[ok] - gt[ok])[kk] - (s * gt[ok][kk] + c)
            sig = float(np.std(r)) / (np.std(gt[ok][kk]) * math.sqrt(kk.sum()) + 1e-12)
            if abs(s) > 3.0 * sig and abs(s) < 1e-3:
                a_l, b_l = 1.0 + s, c
    # utc = a_c t_v + b_c = a_l t_log + b_l
    a = a_c / a_l
    b = (b_c - b_l) / a_l
    # Non-overlap in UTC.
    cam_utc = (float(a_c * t[0] + b_c), float(a_c * t[-1] + b_c))
    lo, hi = _log_span(flight)
    log_utc = (a_l * lo + b_l, a_l * hi + b_l)
    if cam_utc[1] < log_utc[0] or cam_utc[0] > log_utc[1]:
        raise NoOverlapError(
            f"video and log do not overlap in time: camera GPS {_iso(cam_utc[0])} to "
            f"{_iso(cam_utc[1])} UTC, log {_iso(log_utc[0])} to {_iso(log_utc[1])} UTC"
        )
    rms = float(np.sqrt(np.mean(resid**2))) if len(resid) else math.nan
    n = int(keep.sum())
    # GPSU is a 1 Hz stamp quantised to GPS epochs: trust grows with payload count, falls with jitter.
    conf = float(np.clip(min(1.0, n / 10.0) * math.exp(-rms / 0.25), 0.0, 1.0))
    notes.append(
        f"gps: camera UTC from {n} locked GPSU stamps (spread {rms * 1e3:.0f} ms RMS) vs log UTC"
    )
    hist_lags = np.linspace(b - 1.0, b + 1.0, 201)
    counts = np.histogram(
        (d - b_l) / a_l, bins=np.append(hist_lags - 0.005, hist_lags[-1] + 0.005)
    )[0]
    diag = Diagnostics(
        lags_s=hist_lags,
        score=counts.astype(np.float64),
        peak_lag_s=b,
        score_label="GPSU stamps",
        t_log_s=(a * t + b),
        log_signal=(u - b_l)[:, None] / a_l,
        video_signal=(a * t + b)[:, None],
        labels=("log time of camera UTC",),
        signal_label="s",
    )
    return Alignment(
        a=a,
        b=b,
        method="gps",
        residual_s=rms,
        confidence=conf,
        notes=tuple(notes),
        details={
            "gpsu_used": n,
            "gpsu_total": int(len(tel.gpsu)),
            "camera_utc_minus_video_s": b_c,
            "camera_drift_ppm": (a_c - 1.0) * 1e6,
            "log_utc_offset_s": b_l,
            "camera_utc_span": [_iso(cam_utc[0]), _iso(cam_utc[1])],
        },
        diagnostics=diag,
    )


# ============================================================================ gyro / flow core
@dataclass(frozen=True)
class _Signals:
    """Camera-side and log-side angular-rate-like signals, (N,3) each, with their clocks."""

    t_cam: FloatArray
    w_cam: FloatArray
    t_log: FloatArray
    w_log: FloatArray
    kind: str  # "gyro" or "flow"


def _rate_align(
    sig: _Signals,
    *,
    seed: Alignment | None,
    search_s: float | None,
    linear_map: bool,
    window_s: float | None = None,
    progress: ProgressFn | None = None,
) -> Alignment:
    """Coarse |omega| correlation, rotation/linear map, fine per-window refinement, drift fit."""
    if len(sig.t_cam) < 20:
        raise SyncError(f"too few camera {sig.kind} samples ({len(sig.t_cam)}) to correlate")
    fs_c = 50.0
    cam_span = float(sig.t_cam[-1] - sig.t_cam[0])
    if cam_span < 2.0:
        raise SyncError(f"camera {sig.kind} covers only {cam_span:.2f} s: too short to correlate")
    # --- coarse: rotation-invariant magnitude, 50 Hz.
    tc, wc = _uniform(sig.t_cam, sig.w_cam, fs_c)
    tl, wl = _uniform(sig.t_log, sig.w_log, fs_c)
    if len(tl) < 20:
        raise SyncError("log rates too short to correlate")
    fc = 8.0 if sig.kind == "gyro" else 4.0
    wc_f = _lowpass(wc, fs_c, fc)
    wl_f = _lowpass(wl, fs_c, fc)
    if sig.kind == "flow":
        wc_f = wc_f - _lowpass(wc_f, fs_c, 0.3)
        wl_f = wl_f - _lowpass(wl_f, fs_c, 0.3)
    mc = np.linalg.norm(wc_f, axis=1)
    ml = np.linalg.norm(wl_f, axis=1)
    if float(np.std(mc)) < 1e-3 or float(np.std(ml)) < 1e-3:
        raise SyncError(
            f"not enough rotation to correlate (camera |omega| std {np.std(mc):.4f}, "
            f"log {np.std(ml):.4f} rad/s)"
        )
    base = float(tl[0] - tc[0])  # lag of integer index 0
    if seed is not None:
        centre = float(seed.to_log(tc[len(tc) // 2]) - tc[len(tc) // 2])
        half = search_s if search_s is not None else 3.0
        lo_i = int(math.floor((centre - half - base) * fs_c))
        hi_i = int(math.ceil((centre + half - base) * fs_c))
    else:
        lo_i, hi_i = -(len(mc) - 1), len(ml) - 1
        if search_s is not None:
            lo_i, hi_i = int(-search_s * fs_c), int(search_s * fs_c)
    min_ov = int(min(0.5 * len(mc), 0.5 * len(ml), 60.0 * fs_c))
    min_ov = max(min_ov, int(2.0 * fs_c))
    lags, r = _ncc_lags(mc, ml, lo_i, hi_i, min_ov)
    if len(lags) == 0 or not np.isfinite(r).any():
        raise SyncError(f"no lag with enough overlap in the {sig.kind} search window")
    j = int(np.argmax(r))
    frac = _parabola(r[j - 1], r[j], r[j + 1]) if 0 < j < len(r) - 1 else 0.0
    lag0 = base + (lags[j] + frac) / fs_c
    r_peak = float(r[j])
    far = np.abs(lags - lags[j]) > int(1.0 * fs_c)
    r_second = float(np.max(r[far])) if far.any() and np.isfinite(r[far]).any() else -1.0
    if progress:
        progress(1, 4, "steps")
    coarse_lags_s = base + lags / fs_c
    if r_peak < 0.2:
        raise SyncError(
            f"{sig.kind} signals do not correlate (best |omega| correlation {r_peak:.2f})"
        )

    # --- camera -> body map on the coarsely aligned samples.
    fs_f = 200.0
    tcf, wcf = _uniform(sig.t_cam, sig.w_cam, fs_f)
    tlf, wlf = _uniform(sig.t_log, sig.w_log, fs_f)
    fcf = 15.0 if sig.kind == "gyro" else 5.0
    wcf = _lowpass(wcf, fs_f, fcf)
    wlf = _lowpass(wlf, fs_f, fcf)
    if sig.kind == "flow":
        wcf = wcf - _lowpass(wcf, fs_f, 0.3)
        wlf = wlf - _lowpass(wlf, fs_f, 0.3)

    def log_at(t: FloatArray) -> FloatArray:
        return np.column_stack(
            [np.interp(t, tlf, wlf[:, i], left=np.nan, right=np.nan) for i in range(3)]
        )

    a0 = seed.a if seed is not None else 1.0
    b0 = lag0 - (a0 - 1.0) * float(tc[len(tc) // 2])
    la = log_at(a0 * tcf + b0)
    ok = np.isfinite(la).all(axis=1)
    if ok.sum() < 100:
        raise SyncError(f"camera and log {sig.kind} overlap too little after coarse alignment")
    if linear_map:
        m, *_ = np.linalg.lstsq(wcf[ok], la[ok], rcond=None)
        rot = m.T  # la ≈ rot @ w
    else:
        rot = _kabsch(wcf[ok], la[ok])
    if progress:
        progress(2, 4, "steps")

    # --- fine: per window, 1 ms grid + parabola, then a robust line through the window offsets.
    t_lo = max(float(tcf[0]), float((tlf[0] - b0) / a0))
    t_hi = min(float(tcf[-1]), float((tlf[-1] - b0) / a0))
    ov = t_hi - t_lo
    if ov < 2.0:
        raise SyncError(f"camera and log {sig.kind} overlap only {ov:.2f} s")
    win = window_s or float(np.clip(ov / 6.0, 5.0, 60.0))
    n_win = max(1, int(ov // win))
    win = ov / n_win
    step = 0.001
    half = max(0.04, 3.0 / fs_c)
    deltas = np.arange(-half, half + step / 2, step)
    wrot = wcf @ rot.T
    results: list[tuple[float, float, float, float]] = []  # (t_mid, lag, weight, curvature sigma)
    a_cur, b_cur = a0, b0
    for _pass in range(2):
        results = []
        for k in range(n_win):
            s0, s1 = t_lo + k * win, t_lo + (k + 1) * win
            sel = (tcf >= s0) & (tcf < s1)
            if sel.sum() < 50:
                continue
            # <= 3000 samples per window: the signals are low-passed well below the stride's Nyquist.
            stride = max(1, int(sel.sum()) // 3000)
            tt = tcf[sel][::stride]
            ww = wrot[sel][::stride]
            energy = float(np.mean(np.sum((ww - ww.mean(axis=0)) ** 2, axis=1)))
            if energy < 1e-4:
                continue
            base_t = a_cur * tt + b_cur

            def cost(dlt: float, base_t: FloatArray = base_t, ww: FloatArray = ww) -> float:
                la = log_at(base_t + dlt)
                good = np.isfinite(la).all(axis=1)
                if good.sum() <= 20:
                    return math.inf
                return float(np.mean(np.sum((ww[good] - la[good]) ** 2, axis=1)))

            # Coarse-to-fine: 4 ms steps over the window (pass 1 only), then 1 ms around the best.
            if _pass == 0:
                c4 = np.array([cost(d) for d in deltas[::4]])
                centre = float(deltas[::4][int(np.argmin(c4))])
            else:
                centre = 0.0
            local = np.round(np.arange(centre - 0.006, centre + 0.0065, step), 6)
            costs = np.array([cost(d) for d in local])
            i = int(np.argmin(costs))
            if not np.isfinite(costs[i]) or i == 0 or i == len(costs) - 1:
                continue
            if abs(local[i]) >= half - step:
                continue  # the minimum is at the search edge: not a real optimum
            off = _parabola(costs[i - 1], costs[i], costs[i + 1])
            curv = (costs[i - 1] - 2 * costs[i] + costs[i + 1]) / step**2
            tm = 0.5 * (s0 + s1)
            lag_abs = (a_cur - 1.0) * tm + b_cur + local[i] + off * step  # t_log - t_video at tm
            sigma = math.sqrt(
                max(costs[i], 1e-12) / max(curv, 1e-12) / max(sel.sum() / fs_f * fcf, 1.0)
            )
            results.append((tm, lag_abs, energy, sigma))
        if not results:
            raise SyncError(f"no {sig.kind} window had enough rotation to refine the offset")
        tm_a = np.array([x[0] for x in results])
        lag_a = np.array([x[1] for x in results])
        w_a = np.array([x[2] for x in results])
        if len(results) >= 3 and np.ptp(tm_a) >= 10.0:
            s, c, inl = _robust_line(tm_a, lag_a, w_a)
            if abs(s) > 2e-3:  # > 2000 ppm is not a clock; fall back to a pure offset
                s, c, inl = 0.0, float(np.median(lag_a)), np.ones(len(lag_a), bool)
        else:
            s, c, inl = 0.0, float(np.average(lag_a, weights=w_a)), np.ones(len(lag_a), bool)
        a_cur, b_cur = 1.0 + s, c
        if progress:
            progress(3 + _pass, 4, "steps")

    res = lag_a[inl] - ((a_cur - 1.0) * tm_a[inl] + b_cur)
    sig_w = np.array([x[3] for x in results])[inl]
    residual = float(math.sqrt(np.mean(res**2) + (np.mean(sig_w**2) / max(inl.sum(), 1))))
    # Correlation of the aligned signals (all windows), weighted by axis variance.
    la = log_at(a_cur * tcf + b_cur)
    ok = np.isfinite(la).all(axis=1)
    vv = wrot[ok]
    ll = la[ok]
    num = np.sum((vv - vv.mean(0)) * (ll - ll.mean(0)))
    den = math.sqrt(float(np.sum((vv - vv.mean(0)) ** 2) * np.sum((ll - ll.mean(0)) ** 2))) or 1.0
    r_aligned = float(num / den)
    margin = r_peak - max(r_second, 0.0)
    conf = float(
        np.clip(r_aligned, 0.0, 1.0) * min(1.0, inl.sum() / 3.0) * min(1.0, 0.5 + margin * 2.5)
    )
    # Diagnostics: the 10 s of strongest motion.
    diag_sel = np.zeros(len(vv), bool)
    if len(vv):
        e = np.convolve(np.sum(ll**2, axis=1), np.ones(int(fs_f)), mode="same")
        centre = int(np.argmax(e))
        lo = max(0, centre - int(5 * fs_f))
        diag_sel[lo : lo + int(10 * fs_f)] = True
    t_al = (a_cur * tcf[ok] + b_cur)[diag_sel]
    diag = Diagnostics(
        lags_s=coarse_lags_s,
        score=np.where(np.isfinite(r), r, np.nan),
        peak_lag_s=lag0,
        t_log_s=t_al,
        log_signal=ll[diag_sel],
        video_signal=vv[diag_sel],
        labels=("p (roll)", "q (pitch)", "r (yaw)"),
        score_label="|omega| correlation",
        signal_label="rad/s",
    )
    details: dict[str, Any] = {
        "coarse_lag_s": lag0,
        "coarse_correlation": r_peak,
        "second_peak_correlation": r_second,
        "aligned_correlation": r_aligned,
        "windows": [
            {"t_video_s": float(t), "offset_s": float(o), "used": bool(u)}
            for t, o, u in zip(tm_a, lag_a, inl)
        ],
        "camera_to_body": [[float(x) for x in row] for row in rot],
    }
    return Alignment(
        a=a_cur,
        b=b_cur,
        method=sig.kind,
        residual_s=residual,
        confidence=conf,
        notes=(
            f"{sig.kind}: coarse |omega| correlation {r_peak:.2f} at {lag0:+.3f} s, "
            f"{int(inl.sum())}/{len(results)} windows refined, aligned correlation {r_aligned:.2f}",
        ),
        details=details,
        diagnostics=diag,
    )


def align_gyro(
    tel: Telemetry | None,
    flight: Flight,
    *,
    seed: Alignment | None = None,
    search_s: float | None = None,
    window_s: float | None = None,
    progress: ProgressFn | None = None,
) -> Alignment:
    """Align by cross-correlating the camera gyro with the log's IMU gyro (or body rates).

    Parameters
    ----------
    seed : Alignment, optional
        A prior (e.g. from :func:`align_gps`); the coarse search is then limited to
        ``seed ± search_s`` (default 3 s). Without it, every lag with enough overlap is searched.
    search_s : float, optional
        Half-width of the coarse search (s).
    window_s : float, optional
        Length of the refinement windows (default: overlap / 6, 5-60 s).
    """
    if tel is None or len(tel.gyro) == 0:
        raise SyncError("video telemetry has no gyro (GPMF GYRO): gyro sync unavailable")
    t_log, w_log, src = _log_rates(flight)
    g = tel.gyro
    sig = _Signals(
        t_cam=g["t_s"].to_numpy(np.float64),
        w_cam=g[["x_rad_s", "y_rad_s", "z_rad_s"]].to_numpy(np.float64),
        t_log=t_log,
        w_log=w_log,
        kind="gyro",
    )
    al = _rate_align(
        sig, seed=seed, search_s=search_s, linear_map=False, window_s=window_s, progress=progress
    )
    return al.with_notes(f"gyro: log side is the {src}")


# ============================================================================ flow
def image_motion_rates(
    video: Video,
    *,
    t_start_s: float | None = None,
    duration_s: float | None = None,
    width: int = 320,
    hfov_deg: float | None = None,
    progress: ProgressFn | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Image-motion angular rates between consecutive frames (sparse LK flow, OpenCV).

    Returns ``(t_s, rates)``: ``t_s`` the midpoints of consecutive frames (video clock), ``rates``
    (N, 3) rad/s approximations in the camera frame (x right, y down, z optical):
    ``[dy/f, -dx/f, dtheta] / dt`` from a similarity transform fitted to the tracked points
    (``f`` from ``hfov_deg``, default the HERO8 Linear 92.6 deg). Vehicle translation adds a slowly
    varying bias, which the flow sync removes with a high-pass filter.
    """
    import cv2

    width = min(width, video.width) if video.width else width
    hfov = math.radians(hfov_deg or DEFAULT_HFOV_DEG)
    f_px = (width / 2.0) / math.tan(hfov / 2.0)
    t0 = video.start_s if t_start_s is None else t_start_s
    t1 = video.duration_s if duration_s is None else min(video.duration_s, t0 + duration_s)
    ft = video.frame_times()
    sel = ft[(ft >= t0) & (ft <= t1)]
    if len(sel) < 3:
        raise SyncError("too few frames for optical-flow sync")
    out_t: list[float] = []
    out_w: list[tuple[float, float, float]] = []
    prev_gray: np.ndarray | None = None
    prev_t = 0.0
    total = len(sel)
    for n, fr in enumerate(video.frames(times_s=sel, width=width)):
        gray = cv2.cvtColor(fr.image, cv2.COLOR_RGB2GRAY)
        if prev_gray is not None and fr.t_s > prev_t:
            pts = cv2.goodFeaturesToTrack(
                prev_gray, maxCorners=150, qualityLevel=0.01, minDistance=7
            )
            dt = fr.t_s - prev_t
            if pts is not None and len(pts) >= 8:
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(
                    prev_gray, gray, pts, None, winSize=(21, 21), maxLevel=3
                )
                good = st.reshape(-1) == 1
                if good.sum() >= 8:
                    m, _inl = cv2.estimateAffinePartial2D(
                        pts[good], nxt[good], method=cv2.RANSAC, ransacReprojThreshold=2.0
                    )
                    if m is not None:
                        dx, dy = float(m[0, 2]), float(m[1, 2])
                        # Translation is about the image origin: refer it to the centre.
                        cx, cy = gray.shape[1] / 2.0, gray.shape[0] / 2.0
                        dx = float(m[0, 0] * cx + m[0, 1] * cy + m[0, 2] - cx)
                        dy = float(m[1, 0] * cx + m[1, 1] * cy + m[1, 2] - cy)
                        th = math.atan2(float(m[1, 0]), float(m[0, 0]))
                        out_t.append(0.5 * (fr.t_s + prev_t))
                        out_w.append((dy / f_px / dt, -dx / f_px / dt, th / dt))
        prev_gray, prev_t = gray, fr.t_s
        if progress and n % 25 == 0:
            progress(n, total, "frames")
    if len(out_t) < 20:
        raise SyncError(f"optical flow found too few trackable frame pairs ({len(out_t)})")
    return np.asarray(out_t), np.asarray(out_w, dtype=np.float64)


def align_flow(
    video: Video,
    flight: Flight,
    *,
    seed: Alignment | None = None,
    search_s: float | None = None,
    max_duration_s: float = 60.0,
    width: int = 320,
    hfov_deg: float | None = None,
    progress: ProgressFn | None = None,
) -> Alignment:
    """Align by correlating optical-flow image-motion rates with the log's body rates.

    Decodes at most ``max_duration_s`` of video (from the middle of the recording, or the part
    the seed says overlaps the log) at ``width`` pixels.
    """
    t_log, w_log, src = _log_rates(flight)
    dur = min(max_duration_s, video.duration_s - video.start_s)
    t0 = video.start_s + max(0.0, (video.duration_s - video.start_s - dur) / 2.0)
    if seed is not None:
        l0, l1 = _log_span(flight)
        v0 = max(video.start_s, float(seed.to_video(l0)))
        v1 = min(video.duration_s, float(seed.to_video(l1)))
        if v1 > v0:
            dur = min(dur, v1 - v0)
            t0 = v0 + max(0.0, (v1 - v0 - dur) / 2.0)
    t, w = image_motion_rates(
        video, t_start_s=t0, duration_s=dur, width=width, hfov_deg=hfov_deg, progress=progress
    )
    sig = _Signals(t_cam=t, w_cam=w, t_log=t_log, w_log=w_log, kind="flow")
    al = _rate_align(sig, seed=seed, search_s=search_s, linear_map=True)
    fp = 1.0 / video.fps if video.fps else math.nan
    return al.with_notes(
        f"flow: {len(t)} frame pairs from {t0:.1f} to {t0 + dur:.1f} s vs log {src} "
        f"(precision limited to about a frame period, {fp * 1e3:.0f} ms)"
    )


# ============================================================================ trigger
def align_trigger(
    frame_times_s: ArrayLike, flight: Flight, *, seed: Alignment | None = None
) -> Alignment:
    """Match the log's camera trigger events to frames.

    Each trigger is taken to be a capture by this camera: one trigger = the start of recording
    (the first frame); several = frames captured at those instants. Without a ``seed`` the first
    trigger is matched to the first frame. Each trigger then goes to the nearest frame under the
    current estimate and a line ``t_trigger = a * t_frame + b`` is fitted (twice).
    """
    trig = flight.triggers
    if len(trig) == 0:
        raise MissingDataError("log has no camera trigger events: trigger sync unavailable")
    ft = np.sort(np.asarray(frame_times_s, dtype=np.float64))
    if len(ft) == 0:
        raise SyncError("video has no frames to match triggers to")
    tt = trig["t_s"].to_numpy(np.float64)
    period = float(np.median(np.diff(ft))) if len(ft) > 1 else math.nan
    if seed is not None:
        a, b = seed.a, seed.b
    else:
        a, b = 1.0, float(tt[0] - ft[0])
    notes = []
    if len(tt) == 1:
        notes.append("trigger: a single trigger taken as the start of recording")
        return Alignment(
            a=1.0,
            b=float(tt[0] - ft[0]),
            method="trigger",
            residual_s=period / 2.0 if np.isfinite(period) else math.nan,
            confidence=0.5,
            notes=tuple(notes),
            details={"triggers": 1, "matched": 1},
        )
    matched_t = matched_f = np.zeros(0)
    for _ in range(3):
        pred = (tt - b) / a
        j = np.clip(np.searchsorted(ft, pred), 1, len(ft) - 1)
        near = np.where(np.abs(ft[j - 1] - pred) <= np.abs(ft[j] - pred), ft[j - 1], ft[j])
        inside = (pred >= ft[0] - period) & (pred <= ft[-1] + period)
        tol = 0.5 * period if np.isfinite(period) else 0.05
        ok = inside & (np.abs(near - pred) <= tol)
        if ok.sum() == 0:
            raise SyncError("no trigger matched a frame under the current estimate")
        matched_t, matched_f = tt[ok], near[ok]
        if ok.sum() >= 3 and np.ptp(matched_f) >= 10.0:
            s, c, inl = _robust_line(matched_f, matched_t - matched_f)
            a, b = 1.0 + s, c
        else:
            a, b = 1.0, float(np.median(matched_t - matched_f))
    res = matched_t - (a * matched_f + b)
    rms = float(np.sqrt(np.mean(res**2)))
    # Captures of this camera line up with frames; unrelated events (photo triggers on a timer)
    # land at random phases, whose RMS residual is period / sqrt(12) ~ 0.29 period.
    frac = rms / period if np.isfinite(period) and period > 0 else 0.0
    conf = float(np.clip(min(1.0, len(matched_t) / 5.0) * (1.0 - frac / 0.25), 0.0, 1.0))
    if len(matched_t) >= 5 and frac > 0.2:
        notes.append(
            f"trigger: times do not line up with frames (residual {rms * 1e3:.1f} ms, "
            f"{100 * frac:.0f} % of a frame): probably not captures of this camera"
        )
    if seed is None:
        conf = min(conf, 0.5)  # the first-trigger = first-frame assumption cannot be verified
    notes.append(
        f"trigger: {len(matched_t)}/{len(tt)} triggers matched to frames "
        f"({'seeded by ' + seed.method if seed is not None else 'assuming the first trigger started the recording'}); "
        f"precision limited to the frame period"
    )
    return Alignment(
        a=a,
        b=b,
        method="trigger",
        residual_s=rms,
        confidence=conf,
        notes=tuple(notes),
        details={"triggers": int(len(tt)), "matched": int(len(matched_t))},
    )


# ============================================================================ dispatch
def align(
    video: Video,
    flight: Flight,
    *,
    method: str = "auto",
    time_offset_s: float | None = None,
    progress: ProgressFn | None = None,
) -> Alignment:
    """Align ``video``'s clock to ``flight``'s: ``t_log = a * t_video + b``.

    Parameters
    ----------
    video : Video
        From :func:`tarspot.video.open_video` (telemetry read on demand).
    flight : Flight
    method : {"auto", "gps", "gyro", "flow", "trigger", "manual"}
    time_offset_s : float, optional
        For ``manual`` (required), and for ``auto`` a user seed that replaces the gps seed.

    Raises
    ------
    SyncError, MissingDataError
        The chosen method cannot work with these inputs (the message says why).
    NoOverlapError
        Video and log do not overlap in time (both spans in the message).
    """
    if method not in METHODS:
        raise InputError(f"unknown sync method {method!r}; choose one of {', '.join(METHODS)}")
    span = (video.start_s, video.duration_s)
    if method == "manual" or (time_offset_s is not None and method != "auto"):
        if time_offset_s is None:
            raise InputError("manual sync needs --time-offset SECONDS")
        if method != "manual":
            log.warning("--time-offset given: using it instead of method %s", method)
        al = align_manual(time_offset_s)
        check_overlap(al, span, flight)
        return al
    tel = video.telemetry if method != "flow" else None
    if method == "gps":
        al = align_gps(tel, flight)
    elif method == "gyro":
        al = align_gyro(tel, flight, progress=progress)
    elif method == "flow":
        al = align_flow(video, flight, progress=progress)
    elif method == "trigger":
        al = align_trigger(video.frame_times(), flight)
    else:
        al = _align_auto(video, tel, flight, time_offset_s=time_offset_s, progress=progress)
    check_overlap(al, span, flight)
    return al


def _align_auto(
    video: Video,
    tel: Telemetry | None,
    flight: Flight,
    *,
    time_offset_s: float | None,
    progress: ProgressFn | None,
) -> Alignment:
    notes: list[str] = []
    seed: Alignment | None = None
    if time_offset_s is not None:
        seed = align_manual(time_offset_s)
        notes.append(f"seed: manual offset {time_offset_s:+.3f} s")
    else:
        if tel is None:
            log.warning(
                "%s has no GPMF telemetry: falling back to optical flow / triggers", video.path.name
            )
            notes.append("video has no GPMF telemetry: gps and gyro unavailable")
        try:
            seed = align_gps(tel, flight)
            notes.append(f"seed: gps {seed.b:+.3f} s (residual {seed.residual_s * 1e3:.0f} ms)")
        except (SyncError, MissingDataError) as exc:
            if tel is not None:
                notes.append(f"gps unavailable: {exc}")
    search = None
    if seed is not None:
        res = seed.residual_s if math.isfinite(seed.residual_s) else 1.0
        search = float(np.clip(4.0 * res + 1.5, 1.5, 10.0))
    refine_errors: list[str] = []
    has_rates = flight.has("imu") or flight.has("rates") or len(flight.attitude) >= 20
    if tel is not None and len(tel.gyro) and has_rates:
        seeded: Alignment | None = None
        try:
            seeded = align_gyro(tel, flight, seed=seed, search_s=search, progress=progress)
        except (SyncError, MissingDataError) as exc:
            refine_errors.append(f"gyro: {exc}")
        if seeded is not None and (seed is None or seeded.confidence >= 0.5):
            return _combine(seed, seeded, notes)
        if seed is not None:
            # The seed may be wrong by more than the window (camera GPS without the leap-second
            # count, a wrong manual offset): search every lag before settling for the seed.
            try:
                wide = align_gyro(tel, flight, progress=progress)
            except (SyncError, MissingDataError) as exc:
                wide = None
                refine_errors.append(f"gyro (all lags): {exc}")
            if (
                wide is not None
                and wide.confidence >= 0.5
                and (seeded is None or wide.confidence > seeded.confidence + 0.1)
            ):
                jump = wide.b - seed.b
                return wide.with_notes(
                    *notes,
                    f"warning: the {seed.method} seed is off by {jump:+.3f} s"
                    + (" (camera GPS leap seconds?)" if seed.method == "gps" else ""),
                    "auto: gyro over all lags (the seeded search found no good peak)",
                    method="gyro",
                )
        if seeded is not None:
            return _combine(seed, seeded, notes)
    elif tel is not None and not len(tel.gyro):
        refine_errors.append("gyro: video telemetry has no GYRO")
    if has_rates and (tel is None or not len(tel.gyro)):
        try:
            al = align_flow(video, flight, seed=seed, search_s=search, progress=progress)
            return _combine(seed, al, notes)
        except (SyncError, MissingDataError) as exc:
            refine_errors.append(f"flow: {exc}")
    if not has_rates:
        refine_errors.append(
            "log has no IMU gyro, body rates or attitude: gyro/flow refinement unavailable"
        )
    if seed is not None:
        return seed.with_notes(*notes, *refine_errors, "auto: using the seed alone (not refined)")
    if flight.has("triggers"):
        al = align_trigger(video.frame_times(), flight)
        return al.with_notes(*notes, *refine_errors, "auto: fell back to camera triggers")
    raise SyncError(
        "no sync method works here: " + "; ".join([*notes, *refine_errors]) + " (try --time-offset)"
    )


def _combine(seed: Alignment | None, refined: Alignment, notes: list[str]) -> Alignment:
    if seed is None:
        return refined.with_notes(*notes, f"auto: {refined.method} (no seed: searched every lag)")
    diff = refined.b - seed.b
    tol = max(3.0 * (seed.residual_s if math.isfinite(seed.residual_s) else 1.0), 1.0)
    if refined.confidence < 0.3 and seed.confidence >= 0.3:
        return seed.with_notes(
            *notes,
            *refined.notes,
            f"auto: {refined.method} refinement rejected (confidence {refined.confidence:.2f}); "
            f"using {seed.method}",
        )
    extra = []
    if abs(diff) > tol:
        extra.append(f"warning: {refined.method} differs from the seed by {diff:+.3f} s")
    return replace(
        refined,
        method=f"{seed.method}+{refined.method}",
        notes=(
            *notes,
            *refined.notes,
            *extra,
            f"auto: {seed.method} seed refined by {refined.method}",
        ),
        details={**refined.details, "seed": seed.to_dict()},
    )


# ============================================================================ poses
POSE_COLUMNS = (
    "t_video_s",
    "t_log_s",
    "north_m",
    "east_m",
    "down_m",
    "lat_deg",
    "lon_deg",
    "alt_m",
    "agl_m",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "p_rad_s",
    "q_rad_s",
    "r_rad_s",
    "speed_m_s",
    "dt_nearest_s",
)


def frame_poses(
    flight: Flight,
    alignment: Alignment,
    frames_t_video_s: ArrayLike,
    *,
    ground_alt_m: float | None = None,
) -> pd.DataFrame:
    """The vehicle state at each frame's log time (columns :data:`POSE_COLUMNS`).

    Position from the local ``position`` stream (or ``global_position`` / ``gps`` converted with
    the log's origin); lat/lon/alt from ``global_position`` (or converted); ``agl_m`` is
    ``alt_m - ground_alt_m`` when given, else the relative altitude above home, else
    ``-down_m``; rates from ``rates`` (else the IMU gyro); ``speed_m_s`` the 3-D speed;
    ``dt_nearest_s`` the time to the nearest position sample. NaN outside the log.
    """
    tv = np.atleast_1d(np.asarray(frames_t_video_s, dtype=np.float64))
    tl = alignment.to_log(tv)
    out: dict[str, FloatArray] = {"t_video_s": tv, "t_log_s": tl}
    nan = np.full(len(tv), np.nan)
    pos_stream = None
    if flight.has("position"):
        p = flight.at("position", tl, columns=["north_m", "east_m", "down_m"])
        n, e, d = (p[c].to_numpy() for c in ("north_m", "east_m", "down_m"))
        pos_stream = "position"
    else:
        n = e = d = nan
    lat = lon = alt = nan
    rel = nan
    gsrc = (
        "global_position"
        if flight.has("global_position")
        else ("gps" if flight.has("gps") else None)
    )
    if gsrc is not None:
        cols = ["lat_deg", "lon_deg", "alt_m"] + (
            ["rel_alt_m"] if gsrc == "global_position" else []
        )
        g = flight.at(gsrc, tl, columns=cols)
        lat, lon, alt = (g[c].to_numpy() for c in ("lat_deg", "lon_deg", "alt_m"))
        if gsrc == "global_position":
            rel = g["rel_alt_m"].to_numpy()
        if pos_stream is None and flight.origin is not None:
            n, e, d = flight.global_to_local(lat, lon, alt)
            pos_stream = gsrc
    elif pos_stream is not None and flight.origin is not None:
        lat, lon, alt = flight.local_to_global(n, e, d)
    out.update(north_m=n, east_m=e, down_m=d, lat_deg=lat, lon_deg=lon, alt_m=alt)
    if ground_alt_m is not None:
        agl = alt - ground_alt_m
    else:
        agl = np.where(np.isfinite(rel), rel, -d)
    out["agl_m"] = agl
    if flight.has("attitude"):
        a = flight.at("attitude", tl, columns=["roll_rad", "pitch_rad", "yaw_rad"])
        for c in ("roll_rad", "pitch_rad", "yaw_rad"):
            out[c] = a[c].to_numpy()
    else:
        out.update(roll_rad=nan, pitch_rad=nan, yaw_rad=nan)
    if flight.has("rates"):
        r = flight.at("rates", tl, columns=["p_rad_s", "q_rad_s", "r_rad_s"])
        for c in ("p_rad_s", "q_rad_s", "r_rad_s"):
            out[c] = r[c].to_numpy()
    elif flight.has("imu"):
        r = flight.at("imu", tl, columns=["gx_rad_s", "gy_rad_s", "gz_rad_s"])
        out.update(
            p_rad_s=r["gx_rad_s"].to_numpy(),
            q_rad_s=r["gy_rad_s"].to_numpy(),
            r_rad_s=r["gz_rad_s"].to_numpy(),
        )
    else:
        out.update(p_rad_s=nan, q_rad_s=nan, r_rad_s=nan)
    if flight.has("velocity"):
        v = flight.at("velocity", tl, columns=["vn_m_s", "ve_m_s", "vd_m_s"])
        out["speed_m_s"] = np.sqrt(
            sum(v[c].to_numpy() ** 2 for c in ("vn_m_s", "ve_m_s", "vd_m_s"))
        )
    elif gsrc == "gps":
        out["speed_m_s"] = flight.at("gps", tl, columns=["speed_m_s"])["speed_m_s"].to_numpy()
    else:
        out["speed_m_s"] = nan
    out["dt_nearest_s"] = (
        flight.nearest_dt(pos_stream, tl) if pos_stream else np.full(len(tv), np.inf)
    )
    return pd.DataFrame({c: out[c] for c in POSE_COLUMNS})


# ============================================================================ selection
def _footprint_extent_fn(camera: Camera | None, width: int, height: int) -> Callable[..., float]:
    """A function (height_m, roll, pitch, yaw, direction unit NE) -> footprint length along it."""
    cam = camera
    if cam is None:
        try:
            from tarspot.geo.camera import Camera as _Camera

            cam = _Camera.load("hero8-linear", width=width or None, height=height or None)
        except Exception as exc:  # geo module missing or profile unavailable: pinhole fallback
            log.debug("camera profile unavailable (%s): pinhole footprint", exc)
            cam = None
    if cam is not None:
        from tarspot.geo.project import footprint

        def extent(h: float, roll: float, pitch: float, yaw: float, d: FloatArray) -> float:
            fp = footprint(
                cam, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, height_m=h, n_per_edge=8
            )
            proj = fp @ d
            return float(proj.max() - proj.min())

        return extent
    hf = math.radians(DEFAULT_HFOV_DEG)
    aspect = (height / width) if width else 9.0 / 16.0
    vf = 2.0 * math.atan(math.tan(hf / 2.0) * aspect)

    def extent_pinhole(h: float, roll: float, pitch: float, yaw: float, d: FloatArray) -> float:
        # Nadir pinhole rectangle, image top toward the nose: height axis along the body x.
        along = 2.0 * h * math.tan(vf / 2.0)
        across = 2.0 * h * math.tan(hf / 2.0)
        fwd = np.array([math.cos(yaw), math.sin(yaw)])
        right = np.array([-math.sin(yaw), math.cos(yaw)])
        return float(abs(d @ fwd) * along + abs(d @ right) * across)

    return extent_pinhole


def nearest_on_grid(t_in: np.ndarray, every_s: float) -> np.ndarray:
    """The frame time nearest each time of ``t_in[0], t_in[0] + every_s, ...`` (sorted, unique).

    ``t_in``: sorted frame times (s); an earlier frame wins a tie. ``select_frames(every_s=...)``
    applies this to the frames inside the log's position data.
    """
    grid = np.arange(t_in[0], t_in[-1] + 1e-9, every_s)
    j = (
        np.clip(np.searchsorted(t_in, grid), 1, len(t_in) - 1)
        if len(t_in) > 1
        else np.zeros(len(grid), int)
    )
    if len(t_in) > 1:
        j = np.where(np.abs(t_in[j - 1] - grid) <= np.abs(t_in[j] - grid), j - 1, j)
    return np.unique(t_in[j])


def select_frames(
    video: Video | ArrayLike,
    flight: Flight,
    alignment: Alignment,
    *,
    every_s: float | None = None,
    distance_m: float | None = None,
    overlap: float | None = None,
    camera: Camera | None = None,
    ground_alt_m: float | None = None,
) -> FloatArray:
    """Video times (s) of the frames to keep, inside the log's position coverage.

    ``every_s``: one frame per interval (the nearest frame to each grid time). ``distance_m``:
    mapillary-style greedy walk, keeping a frame when its 3-D distance from the last kept one is
    at least ``distance_m``. ``overlap``: keep a frame when its ground footprint overlaps the last
    kept one by at most ``overlap`` (fraction) along the displacement, using ``camera``
    (default the HERO8 Linear profile at the video's resolution; a pinhole with 92.6 deg HFOV if
    the lens profiles are unavailable). With none given, every frame is returned.

    ``video`` may also be an array of frame times.
    """
    if sum(x is not None for x in (every_s, distance_m, overlap)) > 1:
        raise InputError("give only one of --every, --distance, --overlap")
    if isinstance(video, (np.ndarray, list, tuple)):
        ft = np.sort(np.asarray(video, dtype=np.float64))
        width = height = 0
    else:
        vv: Any = video
        ft = vv.frame_times()
        width, height = vv.width, vv.height
    if len(ft) == 0:
        raise SyncError("video has no frames")
    poses = frame_poses(flight, alignment, ft, ground_alt_m=ground_alt_m)
    n = poses["north_m"].to_numpy()
    e = poses["east_m"].to_numpy()
    d = poses["down_m"].to_numpy()
    inside = np.isfinite(n) & np.isfinite(e) & np.isfinite(d)
    if not inside.any():
        raise NoOverlapError(
            "no frame falls inside the log's position data after alignment "
            f"(video {ft[0]:.2f}-{ft[-1]:.2f} s -> log {alignment.to_log(ft[0]):.2f}-"
            f"{alignment.to_log(ft[-1]):.2f} s, log spans {_log_span(flight)[0]:.2f}-"
            f"{_log_span(flight)[1]:.2f} s)"
        )
    idx = np.flatnonzero(inside)
    if every_s is not None:
        if not every_s > 0:
            raise InputError(f"--every must be > 0 (got {every_s})")
        return nearest_on_grid(ft[idx], every_s)
    if distance_m is not None:
        if not distance_m > 0:
            raise InputError(f"--distance must be > 0 m (got {distance_m})")
        keep = [idx[0]]
        last = np.array([n[idx[0]], e[idx[0]], d[idx[0]]])
        for i in idx[1:]:
            cur = np.array([n[i], e[i], d[i]])
            if np.linalg.norm(cur - last) >= distance_m:
                keep.append(i)
                last = cur
        return ft[np.asarray(keep)]
    if overlap is not None:
        if not 0.0 <= overlap < 1.0:
            raise InputError(f"--overlap must be in [0, 1) (got {overlap})")
        extent = _footprint_extent_fn(camera, width, height)
        agl = poses["agl_m"].to_numpy()
        att = {c: poses[c].to_numpy() for c in ("roll_rad", "pitch_rad", "yaw_rad")}
        for c in att:
            att[c] = np.nan_to_num(att[c], nan=0.0)
        keep = [idx[0]]
        k0 = idx[0]
        ext_cache: dict[tuple[int, int], float] = {}
        for i in idx[1:]:
            dv = np.array([n[i] - n[k0], e[i] - e[k0]])
            dist = float(np.hypot(*dv))
            if dist < 1e-6:
                continue
            h = float(agl[k0]) if np.isfinite(agl[k0]) and agl[k0] > 0.5 else math.nan
            if not np.isfinite(h):
                continue  # on the ground / unknown height: no footprint to overlap
            u = dv / dist
            key = (int(k0), int(round(math.degrees(math.atan2(u[1], u[0])) / 5.0)))
            if key not in ext_cache:
                ext_cache[key] = extent(
                    h, att["roll_rad"][k0], att["pitch_rad"][k0], att["yaw_rad"][k0], u
                )
            if dist >= (1.0 - overlap) * ext_cache[key]:
                keep.append(i)
                k0 = i
        return ft[np.asarray(keep)]
    return ft[idx]


# ============================================================================ plot
def _nice_ticks(lo: float, hi: float, n: int = 5) -> FloatArray:
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return np.array([lo])
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 5, 10) if m * mag >= raw), default=raw)
    return np.arange(math.ceil(lo / step) * step, hi + step * 1e-9, step)


def _panel(
    img: np.ndarray,
    rect: tuple[int, int, int, int],
    series: list[tuple[FloatArray, FloatArray, tuple[int, int, int]]],
    *,
    title: str,
    xlabel: str,
    vline: float | None = None,
    xlim: tuple[float, float] | None = None,
) -> None:
    import cv2

    x0, y0, w, h = rect
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, title, (x0, y0 - 8), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (0, 0, 0), 1)
    xs = [s[0][np.isfinite(s[1])] for s in series if len(s[0])]
    ys = [s[1][np.isfinite(s[1])] for s in series if len(s[0])]
    if not xs or not any(len(x) for x in xs):
        cv2.putText(img, "no data", (x0 + 10, y0 + h // 2), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        return
    if xlim is None:
        xlo = min(float(x.min()) for x in xs if len(x))
        xhi = max(float(x.max()) for x in xs if len(x))
    else:
        xlo, xhi = xlim
    inx = [(x >= xlo) & (x <= xhi) for x in xs]
    yv = np.concatenate([y[m] for y, m in zip(ys, inx)]) if inx else np.zeros(0)
    ylo, yhi = (float(yv.min()), float(yv.max())) if len(yv) else (0.0, 1.0)
    if yhi <= ylo:
        ylo, yhi = ylo - 0.5, yhi + 0.5
    pad = 0.05 * (yhi - ylo)
    ylo, yhi = ylo - pad, yhi + pad
    if xhi <= xlo:
        xlo, xhi = xlo - 0.5, xhi + 0.5

    def px(x: FloatArray, y: FloatArray) -> np.ndarray:
        u = x0 + (x - xlo) / (xhi - xlo) * w
        v = y0 + h - (y - ylo) / (yhi - ylo) * h
        return np.stack([u, v], axis=1).round().astype(np.int32)

    for t in _nice_ticks(xlo, xhi):
        u = int(round(x0 + (t - xlo) / (xhi - xlo) * w))
        cv2.line(img, (u, y0 + h), (u, y0 + h + 4), (0, 0, 0), 1)
        cv2.putText(img, f"{t:.6g}", (u - 18, y0 + h + 18), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for t in _nice_ticks(ylo, yhi, 4):
        v = int(round(y0 + h - (t - ylo) / (yhi - ylo) * h))
        cv2.line(img, (x0 - 4, v), (x0, v), (0, 0, 0), 1)
        cv2.line(img, (x0, v), (x0 + w, v), (225, 225, 225), 1)
        cv2.putText(img, f"{t:.3g}", (x0 - 48, v + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (x0 + w // 2 - 40, y0 + h + 34), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    if vline is not None and xlo <= vline <= xhi:
        u = int(round(x0 + (vline - xlo) / (xhi - xlo) * w))
        cv2.line(img, (u, y0), (u, y0 + h), (200, 0, 0), 1)
    for x, y, color in series:
        ok = np.isfinite(y) & (x >= xlo) & (x <= xhi)
        if ok.sum() >= 2:
            cv2.polylines(img, [px(x[ok], y[ok])], False, color, 1, cv2.LINE_AA)


def sync_plot(alignment: Alignment, *, width: int = 1200, height: int = 900) -> np.ndarray:
    """An RGB image (H, W, 3) uint8 showing the search curve and the aligned signals.

    Top: the coarse search score against the lag (full range, and +-0.25 s around the peak).
    Bottom: per axis, the log signal (blue) and the video signal mapped to the log clock
    (orange) over the 10 s of strongest motion. Lines that lie on top of each other mean the
    sync is right.
    """
    import cv2

    img = np.full((height, width, 3), 255, np.uint8)
    d = alignment.diagnostics or Diagnostics()
    head = (
        f"{alignment.method}: offset {alignment.b:+.4f} s, drift {alignment.drift_ppm:+.1f} ppm, "
        f"residual {alignment.residual_s * 1e3:.2f} ms, confidence {alignment.confidence:.2f}"
    )
    cv2.putText(img, head, (20, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    blue, orange = (31, 119, 180), (255, 127, 14)
    lm, top, gap = 70, 80, 70
    ph = int((height - top - 40) * 0.3)
    pw = (width - lm - 40 - 60) // 2
    peak = d.peak_lag_s
    _panel(img, (lm, top, pw, ph), [(d.lags_s, d.score, blue)], title=d.score_label + " vs lag",
           xlabel="lag t_log - t_video (s)", vline=peak)  # fmt: skip
    zoom = (peak - 0.25, peak + 0.25) if np.isfinite(peak) else None
    _panel(img, (lm + pw + 60, top, pw, ph), [(d.lags_s, d.score, blue)], title="around the peak (+-0.25 s)",
           xlabel="lag (s)", vline=peak, xlim=zoom)  # fmt: skip
    n_ax = d.log_signal.shape[1] if d.log_signal.ndim == 2 and d.log_signal.size else 1
    y = top + ph + gap
    rh = max(40, (height - y - 45 - (n_ax - 1) * 50) // n_ax)
    for k in range(n_ax):
        label = d.labels[k] if k < len(d.labels) else f"axis {k}"
        ls = d.log_signal[:, k] if d.log_signal.size else np.zeros(0)
        vs = d.video_signal[:, k] if d.video_signal.size else np.zeros(0)
        _panel(img, (lm, y, width - lm - 40, rh), [(d.t_log_s, ls, blue), (d.t_log_s, vs, orange)],
               title=f"{label} ({d.signal_label}): log (blue), video aligned (orange)",
               xlabel="log time (s)" if k == n_ax - 1 else "")  # fmt: skip
        y += rh + 50
    return img
