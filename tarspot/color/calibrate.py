"""Fit box thresholds per colour space from labelled pixels, maximising F1 (or another metric).

Like picking pixels in MATLAB's Color Thresholder, but reproducible: labelled pixels are reduced to
unique colours with positive/negative counts, each space's box starts from robust percentiles of
the positives and is improved by exact coordinate ascent (each bound in turn moves to its best
position given the other five, evaluated over all candidate values with cumulative sums) until no
bound moves. HSV hue is fitted on the circle, so a hue range through red comes out as a
wrap-around set. Final bounds sit midway between the nearest included and excluded colour values,
rounded to the app's 3 decimals when that changes nothing; a bound with no colour beyond it (among
colours the other two channels admit) goes to the end of the channel's range.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from tarspot.color.spaces import CHANNEL_RANGES, INTEGER_SPACES, SPACES, convert
from tarspot.color.thresholds import ThresholdSet
from tarspot.errors import InputError
from tarspot.progress import ProgressFn

METRICS: Final = ("f1", "f2", "f0.5", "iou", "mcc", "balanced_accuracy")
"""Objectives :func:`fit_space` can maximise (f1 and iou have the same optimum)."""


class LabelError(InputError):
    """Labelled data is unusable (no positives, size mismatch, ...)."""


@dataclass(frozen=True)
class LabelledPixels:
    """Labelled pixels reduced to unique colours.

    Attributes
    ----------
    colours : (K, 3) uint8 RGB, unique
    pos, neg : (K,) int64
        How many labelled pixels of each colour are dry leaf (positive) / not (negative).
    """

    colours: NDArray[np.uint8]
    pos: NDArray[np.int64]
    neg: NDArray[np.int64]

    @property
    def n_pos(self) -> int:
        return int(self.pos.sum())

    @property
    def n_neg(self) -> int:
        return int(self.neg.sum())

    @staticmethod
    def from_images(
        pairs: Iterable[tuple[NDArray[np.uint8], NDArray[np.bool_]]]
        | Iterable[tuple[NDArray[np.uint8], NDArray[np.bool_], NDArray[np.bool_] | None]],
        *,
        names: Sequence[str] | None = None,
    ) -> LabelledPixels:
        """Collect ``(image RGB (H,W,3) uint8, positive (H,W) bool[, valid (H,W) bool])`` pairs.

        Pixels where ``valid`` is False are ignored (e.g. LabelMe "ignore" shapes).
        """
        keys: list[NDArray[np.int64]] = []
        for i, item in enumerate(pairs):
            image, label = item[0], item[1]
            valid = item[2] if len(item) > 2 else None  # type: ignore[misc]
            what = names[i] if names is not None and i < len(names) else f"pair {i + 1}"
            img = np.asarray(image)
            lab = np.asarray(label).astype(bool)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise LabelError(
                    f"{what}: image must be (H, W, 3) uint8 RGB, got {img.dtype} {img.shape}"
                )
            if lab.shape != img.shape[:2]:
                raise LabelError(
                    f"{what}: label mask is {lab.shape[1]}x{lab.shape[0]} but the image is "
                    f"{img.shape[1]}x{img.shape[0]}"
                )
            k = (
                img[..., 0].astype(np.int64)
                | (img[..., 1].astype(np.int64) << 8)
                | (img[..., 2].astype(np.int64) << 16)
            )
            k = (k << 1) | lab
            if valid is not None:
                v = np.asarray(valid, dtype=bool)
                if v.shape != lab.shape:
                    raise LabelError(
                        f"{what}: valid mask shape {v.shape} != label shape {lab.shape}"
                    )
                k = k[v]
            keys.append(k.ravel())
        if not keys:
            raise LabelError("no labelled images given")
        allk = np.concatenate(keys)
        u, counts = np.unique(allk, return_counts=True)
        colour_key = u >> 1
        is_pos = (u & 1).astype(bool)
        ck, inv = np.unique(colour_key, return_inverse=True)
        pos = np.zeros(ck.size, dtype=np.int64)
        neg = np.zeros(ck.size, dtype=np.int64)
        np.add.at(pos, inv[is_pos], counts[is_pos])
        np.add.at(neg, inv[~is_pos], counts[~is_pos])
        colours = np.empty((ck.size, 3), dtype=np.uint8)
        colours[:, 0] = ck & 0xFF
        colours[:, 1] = (ck >> 8) & 0xFF
        colours[:, 2] = ck >> 16
        return LabelledPixels(colours, pos, neg)


@dataclass(frozen=True)
class Metrics:
    """Pixel counts and scores of a mask against labels (positive = dry leaf)."""

    tp: int
    fp: int
    fn: int
    tn: int

    @property
    def precision(self) -> float:
        d = self.tp + self.fp
        return self.tp / d if d else float("nan")

    @property
    def recall(self) -> float:
        d = self.tp + self.fn
        return self.tp / d if d else float("nan")

    @property
    def f1(self) -> float:
        d = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / d if d else float("nan")

    @property
    def iou(self) -> float:
        d = self.tp + self.fp + self.fn
        return self.tp / d if d else float("nan")

    def as_dict(self) -> dict[str, float | int]:
        return {
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "tn": self.tn,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "iou": self.iou,
        }


def evaluate(ts: ThresholdSet, data: LabelledPixels) -> Metrics:
    """Metrics of the reference mask of ``ts`` on labelled pixels."""
    m = ts.mask(data.colours)
    tp = int(data.pos[m].sum())
    fp = int(data.neg[m].sum())
    return Metrics(tp=tp, fp=fp, fn=data.n_pos - tp, tn=data.n_neg - fp)


def _score(
    metric: str, tp: NDArray[np.float64], fp: NDArray[np.float64], P: float, N: float
) -> NDArray[np.float64]:
    fn = P - tp
    tn = N - fp
    with np.errstate(divide="ignore", invalid="ignore"):
        if metric == "f1" or metric == "iou":
            s = 2 * tp / (2 * tp + fp + fn) if metric == "f1" else tp / (tp + fp + fn)
        elif metric in ("f2", "f0.5"):
            b2 = 4.0 if metric == "f2" else 0.25
            s = (1 + b2) * tp / ((1 + b2) * tp + b2 * fn + fp)
        elif metric == "mcc":
            den = np.sqrt((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
            s = (tp * tn - fp * fn) / den
        elif metric == "balanced_accuracy":
            s = 0.5 * (tp / P + (tn / N if N else 1.0))
        else:
            raise ValueError(f"unknown metric {metric!r} (one of {', '.join(METRICS)})")
    return np.nan_to_num(s, nan=-1.0)


def _wquantile(x: NDArray[np.float64], w: NDArray[np.int64], q: float) -> float:
    o = np.argsort(x, kind="stable")
    cw = np.cumsum(w[o])
    i = int(np.searchsorted(cw, q * cw[-1], side="left"))
    return float(x[o][min(i, x.size - 1)])


def _coordinate_ascent(
    v: NDArray[np.float64],
    pos: NDArray[np.float64],
    neg: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    metric: str,
    max_rounds: int = 30,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    P, N = float(pos.sum()), float(neg.sum())
    lo, hi = lo.copy(), hi.copy()

    def inside(skip: int | None = None) -> NDArray[np.bool_]:
        m = np.ones(v.shape[0], dtype=bool)
        for c in range(3):
            if c != skip:
                m &= (v[:, c] >= lo[c]) & (v[:, c] <= hi[c])
        return m

    def current() -> float:
        m = inside()
        return float(
            _score(
                metric,
                np.array([pos[m].sum()], dtype=np.float64),
                np.array([neg[m].sum()], dtype=np.float64),
                P,
                N,
            )[0]
        )

    best = current()
    for _ in range(max_rounds):
        moved = False
        for c in range(3):
            for side in ("lo", "hi"):
                m = inside(skip=c)
                m &= (v[:, c] <= hi[c]) if side == "lo" else (v[:, c] >= lo[c])
                if not m.any():
                    continue
                x, p, n = v[m, c], pos[m], neg[m]
                ux, inv = np.unique(x, return_inverse=True)
                pu = np.bincount(inv, weights=p, minlength=ux.size)
                nu = np.bincount(inv, weights=n, minlength=ux.size)
                if side == "lo":  # include values >= candidate: suffix sums
                    tp = np.cumsum(pu[::-1])[::-1]
                    fp = np.cumsum(nu[::-1])[::-1]
                else:  # include values <= candidate: prefix sums
                    tp = np.cumsum(pu)
                    fp = np.cumsum(nu)
                s = _score(metric, tp.astype(np.float64), fp.astype(np.float64), P, N)
                k = int(np.argmax(s))
                if s[k] > best + 1e-12:
                    best = float(s[k])
                    if side == "lo":
                        lo[c] = ux[k]
                    else:
                        hi[c] = ux[k]
                    moved = True
        if not moved:
            break
    return lo, hi, best


def _between(inc: float, exc: float | None, integer: bool, end: float) -> float:
    """A bound that keeps data value ``inc`` and drops its excluded neighbour ``exc``.

    Midway between them, with as few decimals as keep it strictly between (3 first, as the
    Color Thresholder prints); ``end`` (the channel's range end) when nothing is excluded.
    """
    if exc is None:
        return end
    if integer:
        return float(math.floor(exc) + 1) if exc < inc else float(math.ceil(exc) - 1)
    mid = 0.5 * (inc + exc)
    lo_side = exc < inc
    for d in (3, 4, 5, 6, 8, 10, 12, 15):
        r = round(mid, d)
        if (exc < r <= inc) if lo_side else (inc <= r < exc):
            return r
    return inc


@dataclass(frozen=True)
class SpaceFit:
    """The fitted set of one colour space with its scores."""

    set: ThresholdSet
    train: Metrics
    validate: Metrics | None = None


def fit_space(
    data: LabelledPixels,
    space: str,
    *,
    metric: str = "f1",
    name: str | None = None,
    percentiles: Sequence[tuple[float, float]] = ((0.0, 100.0), (1.0, 99.0), (5.0, 95.0)),
    provenance: str = "",
) -> ThresholdSet:
    """Fit an inclusive box in ``space`` maximising ``metric`` on ``data``.

    Each start box spans the given (low, high) weighted percentiles of the positives per channel;
    the best result after coordinate ascent wins. Raises :class:`LabelError` without positives.
    """
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r} (one of {', '.join(METRICS)})")
    if space not in SPACES:
        raise ValueError(f"unknown space {space!r}")
    if data.n_pos == 0:
        raise LabelError("the labelled pixels contain no positive (dry-leaf) pixels")
    v = convert(data.colours, space).astype(np.float64)
    pos = data.pos.astype(np.float64)
    neg = data.neg.astype(np.float64)
    shift = 0
    if space == "hsv":
        # Fit hue on the circle: work on the ranks of the distinct hue values (exact, no float
        # rounding), rotated so the cut falls in the widest hue gap between positive colours.
        uh, hrank = np.unique(v[:, 0], return_inverse=True)
        pr = np.unique(hrank[data.pos > 0])
        if pr.size > 1:
            gaps = np.diff(np.concatenate([uh[pr], [uh[pr[0]] + 1.0]]))
            j = int(np.argmax(gaps))
            shift = int(pr[j] + 1) % uh.size
        v[:, 0] = (hrank - shift) % uh.size
    ispos = data.pos > 0
    best: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
    for qlo, qhi in percentiles:
        lo0 = np.array([_wquantile(v[ispos, c], data.pos[ispos], qlo / 100) for c in range(3)])
        hi0 = np.array([_wquantile(v[ispos, c], data.pos[ispos], qhi / 100) for c in range(3)])
        lo, hi, s = _coordinate_ascent(v, pos, neg, lo0, hi0, metric)
        if best is None or s > best[0] + 1e-12:
            best = (s, lo, hi)
    assert best is not None
    _, lo, hi = best
    integer = space in INTEGER_SPACES
    rngs = CHANNEL_RANGES[space]
    lo_p = [float(x) for x in lo]
    hi_p = [float(x) for x in hi]
    wrap = False
    h0 = convert(data.colours, "hsv")[:, 0] if space == "hsv" else None
    passes = [(v[:, c] >= lo[c]) & (v[:, c] <= hi[c]) for c in range(3)]
    # Open each bound into the gap to the nearest excluded colour, one channel at a time: only
    # colours admitted by the other two channels (as already opened) are decided by this one, so
    # the selected training colours never change.
    for c in range(3):
        others = passes[(c + 1) % 3] & passes[(c + 2) % 3]
        if h0 is not None and c == 0:
            # Hue was fitted on ranks: place its bounds between the original hue values.
            arc = others & passes[0]
            a0, b0 = float(h0[v[:, 0] == lo[0]][0]), float(h0[v[:, 0] == hi[0]][0])
            hv = h0[others & ~arc]
            if a0 <= b0:  # the arc does not cross hue 0
                below, above = hv[hv < a0], hv[hv > b0]
                lo_p[0] = _between(a0, float(below.max()) if below.size else None, False, 0.0)
                hi_p[0] = _between(b0, float(above.min()) if above.size else None, False, 1.0)
            elif hv.size == 0:  # through red, nothing excluded: the whole circle
                lo_p[0], hi_p[0] = 0.0, 1.0
            else:  # through red: the excluded hues all lie in (b0, a0)
                lo_p[0] = _between(a0, float(hv.max()), False, 0.0)
                hi_p[0] = _between(b0, float(hv.min()), False, 1.0)
                wrap = True
            if wrap:
                passes[0] = (h0 >= lo_p[0]) | (h0 <= hi_p[0])
            else:
                passes[0] = (h0 >= lo_p[0]) & (h0 <= hi_p[0])
            continue
        vc = v[others, c]
        below, above = vc[vc < lo[c]], vc[vc > hi[c]]
        lo_p[c] = _between(
            float(lo[c]), float(below.max()) if below.size else None, integer, rngs[c][0]
        )
        hi_p[c] = _between(
            float(hi[c]), float(above.min()) if above.size else None, integer, rngs[c][1]
        )
        passes[c] = (v[:, c] >= lo_p[c]) & (v[:, c] <= hi_p[c])
    ts = _mk(name or space, space, lo_p, hi_p, wrap, provenance)
    assert ts is not None
    return ts


def _mk(
    name: str, space: str, lo: Sequence[float], hi: Sequence[float], wrap: bool, prov: str
) -> ThresholdSet | None:
    try:
        return ThresholdSet(
            name=name,
            space=space,
            lo=(lo[0], lo[1], lo[2]),
            hi=(hi[0], hi[1], hi[2]),
            hue_wrap=wrap,
            invert=False,
            provenance=prov,
        )
    except InputError:
        return None


def calibrate(
    train: LabelledPixels,
    *,
    spaces: Sequence[str] = SPACES,
    metric: str = "f1",
    name: str = "calibrated",
    validate: LabelledPixels | None = None,
    provenance: str = "",
    progress: ProgressFn | None = None,
) -> tuple[SpaceFit, ...]:
    """Fit one set per space and score it on the training (and validation) pixels.

    Set names are ``name`` for a single space, else ``f"{name}_{space}"``.
    """
    if train.n_pos == 0:
        raise LabelError("the training labels contain no positive (dry-leaf) pixels")
    if train.n_neg == 0:
        raise LabelError("the training labels contain no negative pixels (everything is dry leaf)")
    out = []
    for i, sp in enumerate(spaces):
        nm = name if len(spaces) == 1 else f"{name}_{sp}"
        prov = provenance or (
            f"tarspot calibrate: {metric}-optimal box on {train.n_pos} positive and "
            f"{train.n_neg} negative labelled pixels"
        )
        ts = fit_space(train, sp, metric=metric, name=nm, provenance=prov)
        out.append(
            SpaceFit(
                set=ts,
                train=evaluate(ts, train),
                validate=evaluate(ts, validate) if validate is not None else None,
            )
        )
        if progress is not None:
            progress(i + 1, len(spaces), "spaces")
    return tuple(out)
