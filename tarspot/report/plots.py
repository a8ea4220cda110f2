"""Hand-built inline SVG: line charts and the survey map (no matplotlib, no network)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

import numpy as np

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf")
SEVERITY_FILL = ("#b7e4a0", "#ffe066", "#ff9f40", "#e03131")


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    ticks = []
    t = first
    while t <= hi + 1e-9 * step:
        ticks.append(round(t, 10))
        t += step
    return ticks


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    if abs(v) >= 1000 or abs(v) < 0.01:
        return f"{v:.3g}"
    return f"{v:.6g}"


def _polyline(xs: np.ndarray, ys: np.ndarray) -> list[str]:
    """Polyline point strings, split at NaNs."""
    parts, cur = [], []
    for x, y in zip(xs, ys):
        if math.isfinite(x) and math.isfinite(y):
            cur.append(f"{x:.1f},{y:.1f}")
        elif cur:
            parts.append(" ".join(cur))
            cur = []
    if cur:
        parts.append(" ".join(cur))
    return parts


def decimate_minmax(y: np.ndarray, n_buckets: int) -> np.ndarray:
    """Indices that keep the first minimum and maximum of ``y`` in each of ``n_buckets`` buckets.

    Buckets split ``range(len(y))`` at ``linspace(0, len(y), n_buckets + 1)``; NaNs are ignored
    and a bucket without a finite value contributes nothing. Indices ascend (one per bucket when
    its minimum and maximum are the same sample). Vectorised: one sort instead of a loop.
    """
    y = np.asarray(y, float)
    n = len(y)
    idx = np.linspace(0, n, n_buckets + 1).astype(int)
    sizes = np.diff(idx)
    if n == 0 or not (sizes > 0).any():
        return np.zeros(0, dtype=np.int64)
    bucket = np.repeat(np.arange(len(sizes)), sizes)
    order = np.arange(n)
    first = np.r_[True, bucket[1:] != bucket[:-1]]  # in bucket order, which the sorts keep
    # NaN sorts last, ties by position: the first element per bucket is nanargmin / nanargmax
    i_min = np.lexsort((order, y, bucket))[first]
    i_max = np.lexsort((order, -y, bucket))[first]
    finite = np.add.reduceat(np.isfinite(y).astype(np.int64), idx[:-1][sizes > 0]) > 0
    lo, hi = np.minimum(i_min, i_max)[finite], np.maximum(i_min, i_max)[finite]
    pairs = np.stack([lo, hi], axis=1)
    single = np.stack([np.ones(len(lo), bool), hi != lo], axis=1)
    return pairs[single]


@dataclass(frozen=True)
class Series:
    x: np.ndarray
    y: np.ndarray
    label: str
    colour: str = ""
    dashed: bool = False
    points: bool = False


def line_chart(
    series: Sequence[Series],
    *,
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    width: int = 760,
    height: int = 220,
    hlines: Sequence[tuple[float, str]] = (),
    max_points: int = 2000,
) -> str:
    """An SVG line chart; long series are decimated to ``max_points`` (min/max kept per bucket)."""
    ml, mr, mt, mb = 62, 14, 24 if title else 10, 38
    pw, ph = width - ml - mr, height - mt - mb
    xs_all = [np.asarray(s.x, float) for s in series]
    ys_all = [np.asarray(s.y, float) for s in series]
    fx = np.concatenate([x[np.isfinite(x)] for x in xs_all]) if xs_all else np.zeros(0)
    fy = np.concatenate([y[np.isfinite(y)] for y in ys_all] + [np.array([h for h, _ in hlines])]) if ys_all else np.zeros(0)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" class="chart" role="img" aria-label="{escape(title)}">']
    if title:
        out.append(f'<text x="{ml}" y="15" class="ct">{escape(title)}</text>')
    if fx.size == 0 or fy.size == 0:
        out.append(f'<text x="{width / 2}" y="{height / 2}" text-anchor="middle" class="muted">no data</text></svg>')
        return "".join(out)
    x0, x1 = float(fx.min()), float(fx.max())
    y0, y1 = float(fy.min()), float(fy.max())
    if x1 <= x0:
        x1 = x0 + 1
    if y1 <= y0:
        y0, y1 = y0 - 0.5, y1 + 0.5
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad

    def sx(v: np.ndarray | float) -> np.ndarray:
        return ml + (np.asarray(v, float) - x0) / (x1 - x0) * pw

    def sy(v: np.ndarray | float) -> np.ndarray:
        return mt + ph - (np.asarray(v, float) - y0) / (y1 - y0) * ph

    out.append(f'<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" class="frame"/>')
    for t in nice_ticks(y0, y1):
        yy = float(sy(t))
        out.append(f'<line x1="{ml}" x2="{ml + pw}" y1="{yy:.1f}" y2="{yy:.1f}" class="grid"/>'
                   f'<text x="{ml - 4}" y="{yy + 4:.1f}" text-anchor="end" class="tick">{_fmt(t)}</text>')
    for t in nice_ticks(x0, x1, 8):
        xx = float(sx(t))
        out.append(f'<line x1="{xx:.1f}" x2="{xx:.1f}" y1="{mt}" y2="{mt + ph}" class="grid"/>'
                   f'<text x="{xx:.1f}" y="{mt + ph + 14}" text-anchor="middle" class="tick">{_fmt(t)}</text>')
    for h, lab in hlines:
        yy = float(sy(h))
        out.append(f'<line x1="{ml}" x2="{ml + pw}" y1="{yy:.1f}" y2="{yy:.1f}" class="hl"/>'
                   f'<text x="{ml + pw - 4}" y="{yy - 3:.1f}" text-anchor="end" class="tick">{escape(lab)}</text>')
    for k, (s, x, y) in enumerate(zip(series, xs_all, ys_all)):
        col = s.colour or PALETTE[k % len(PALETTE)]
        if len(x) > max_points:
            keep = decimate_minmax(y, max_points // 2)
            x, y = x[keep], y[keep]
        if s.points:
            for px, py in zip(sx(x), sy(y)):
                if math.isfinite(px) and math.isfinite(py):
                    out.append(f'<circle cx="{px:.1f}" cy="{py:.1f}" r="2" fill="{col}"/>')
        else:
            dash = ' stroke-dasharray="5 3"' if s.dashed else ""
            for pts in _polyline(sx(x), sy(y)):
                out.append(f'<polyline points="{pts}" fill="none" stroke="{col}" stroke-width="1.3"{dash}/>')
        lx = ml + 8 + 130 * k
        out.append(f'<rect x="{lx}" y="{mt + 5}" width="10" height="3" fill="{col}"/>'
                   f'<text x="{lx + 14}" y="{mt + 10}" class="tick">{escape(s.label)}</text>')
    out.append(f'<text x="{ml + pw / 2}" y="{height - 4}" text-anchor="middle" class="lab">{escape(xlabel)}</text>')
    out.append(f'<text x="12" y="{mt + ph / 2}" text-anchor="middle" class="lab" '
               f'transform="rotate(-90 12 {mt + ph / 2})">{escape(ylabel)}</text></svg>')
    return "".join(out)


def scale_bar_length(span_m: float) -> float:
    """A round length about a fifth of ``span_m`` (1, 2, 5 × 10^k metres)."""
    target = max(span_m / 5.0, 1e-3)
    mag = 10 ** math.floor(math.log10(target))
    return max(m * mag for m in (1, 2, 5) if m * mag <= target * 1.0001)


@dataclass(frozen=True)
class MapLayers:
    """Map content in local metres (north, east): polygons, a track, suspects."""

    track: np.ndarray                       # (N, 2)
    footprints: Sequence[np.ndarray]        # (K, 2) each
    cells: Sequence[np.ndarray]             # (4, 2) each
    cell_severity: Sequence[int]
    cell_titles: Sequence[str]
    suspects: np.ndarray                    # (M, 2)
    suspect_sigma_m: np.ndarray             # (M,)
    suspect_status: Sequence[str]
    suspect_titles: Sequence[str]
    suspect_labels: Sequence[str]


def survey_map(layers: MapLayers, *, width: int = 760, max_height: int = 640) -> str:
    """SVG map, north up, equal scale, with a scale bar, north arrow and legend."""
    pts = [layers.track.reshape(-1, 2), layers.suspects.reshape(-1, 2)]
    pts += [np.asarray(p).reshape(-1, 2) for p in layers.cells]
    pts += [np.asarray(p).reshape(-1, 2) for p in layers.footprints]
    allp = np.vstack([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((0, 2))
    allp = allp[np.isfinite(allp).all(axis=1)]
    if len(allp) == 0:
        return '<svg xmlns="http://www.w3.org/2000/svg" width="300" height="40"><text x="10" y="25">no map data</text></svg>'
    n0, e0 = allp.min(axis=0)
    n1, e1 = allp.max(axis=0)
    span_e, span_n = max(e1 - e0, 1.0), max(n1 - n0, 1.0)
    m = 30
    s = min((width - 2 * m) / span_e, (max_height - 2 * m - 30) / span_n)
    h = int(span_n * s + 2 * m + 30)

    def xy(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, float).reshape(-1, 2)
        return m + (p[:, 1] - e0) * s, m + (n1 - p[:, 0]) * s

    def poly(p: np.ndarray) -> str:
        x, y = xy(p)
        return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y) if math.isfinite(a) and math.isfinite(b))

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{h}" viewBox="0 0 {width} {h}" '
           'class="map" role="img" aria-label="survey map">',
           f'<rect x="0" y="0" width="{width}" height="{h}" fill="#fbfbf7"/>']
    out.append('<g class="cells">')
    for c, sev, title in zip(layers.cells, layers.cell_severity, layers.cell_titles):
        fill = SEVERITY_FILL[int(min(max(sev, 0), 3))]
        out.append(f'<polygon points="{poly(c)}" fill="{fill}" fill-opacity="0.75" stroke="#888" '
                   f'stroke-width="0.4"><title>{escape(title)}</title></polygon>')
    out.append('</g><g class="footprints">')
    for fp in layers.footprints:
        out.append(f'<polygon points="{poly(fp)}" fill="none" stroke="#7a7a7a" stroke-opacity="0.35" stroke-width="0.6"/>')
    out.append("</g>")
    if len(layers.track) >= 2:
        x, y = xy(layers.track)
        for pts_ in _polyline(x, y):
            out.append(f'<polyline points="{pts_}" fill="none" stroke="#1f5fbf" stroke-width="1.4"/>')
    out.append('<g class="suspects">')
    sx, sy = xy(layers.suspects) if len(layers.suspects) else (np.zeros(0), np.zeros(0))
    for k in range(len(sx)):
        col = "#d00000" if layers.suspect_status[k] == "confirmed" else "#f08c00"
        r = max(float(layers.suspect_sigma_m[k]) * s, 2.0)
        out.append(f'<circle cx="{sx[k]:.1f}" cy="{sy[k]:.1f}" r="{r:.1f}" fill="none" stroke="{col}" '
                   f'stroke-dasharray="3 2" stroke-width="0.8"/>'
                   f'<circle cx="{sx[k]:.1f}" cy="{sy[k]:.1f}" r="3.2" fill="{col}" stroke="#fff" stroke-width="0.8">'
                   f'<title>{escape(layers.suspect_titles[k])}</title></circle>')
        if layers.suspect_labels[k]:
            out.append(f'<text x="{sx[k] + 5:.1f}" y="{sy[k] - 5:.1f}" class="sl">{escape(layers.suspect_labels[k])}</text>')
    out.append("</g>")
    # scale bar (bottom left) and north arrow (top right)
    L = scale_bar_length(span_e)
    bx, by = m, h - 18
    out.append(f'<g class="scalebar"><rect x="{bx}" y="{by - 6}" width="{L * s:.1f}" height="6" fill="#222"/>'
               f'<rect x="{bx + L * s / 2:.1f}" y="{by - 6}" width="{L * s / 2:.1f}" height="6" fill="#fff" stroke="#222"/>'
               f'<text x="{bx}" y="{by + 10}" class="tick">0</text>'
               f'<text x="{bx + L * s:.1f}" y="{by + 10}" text-anchor="middle" class="tick">{_fmt(L)} m</text></g>')
    ax, ay = width - 24, 14
    out.append(f'<g class="north"><polygon points="{ax},{ay} {ax - 7},{ay + 20} {ax},{ay + 15} {ax + 7},{ay + 20}" '
               f'fill="#222"/><text x="{ax}" y="{ay + 33}" text-anchor="middle" class="lab">N</text></g>')
    # legend
    lx, ly = width - 200, h - 26
    items = [("#d00000", "confirmed suspect"), ("#f08c00", "tentative"), ("#1f5fbf", "track")]
    for k, (col, lab) in enumerate(items):
        out.append(f'<rect x="{lx + 0}" y="{ly - 40 + 12 * k}" width="9" height="9" fill="{col}"/>'
                   f'<text x="{lx + 13}" y="{ly - 32 + 12 * k}" class="tick">{lab}</text>')
    for k, col in enumerate(SEVERITY_FILL):
        out.append(f'<rect x="{lx + 28 * k}" y="{ly}" width="26" height="9" fill="{col}"/>'
                   f'<text x="{lx + 28 * k + 13}" y="{ly + 19}" text-anchor="middle" class="tick">{k}</text>')
    out.append(f'<text x="{lx + 118}" y="{ly + 8}" class="tick">severity</text>')
    out.append("</svg>")
    return "".join(out)
