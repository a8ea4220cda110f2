"""BS vs PD over N seeds: the paper's Tables 2-3, honestly (means, sigma, spread, verdicts).

Both controllers fly the same scenario with the same seeds, so each seed's disturbances and
sensor errors are identical for both ("matched seeds"). A difference counts as a win only when
the paired per-seed difference exceeds twice its standard error and 5 % of the larger mean;
otherwise the row says "tie" (not significant) or "tie (< 5 %)" (significant but negligible).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tarspot.progress import ProgressFn
from tarspot.sim.scenario import Scenario

IAE_ROWS = [
    ("IAEx", "iae_true_x_m_s", "std_true_x_m", "true"),
    ("IAEy", "iae_true_y_m_s", "std_true_y_m", "true"),
    ("IAEz", "iae_true_z_m_s", "std_true_z_m", "true"),
    ("IAEx (estimate)", "iae_est_x_m_s", "std_est_x_m", "est"),
    ("IAEy (estimate)", "iae_est_y_m_s", "std_est_y_m", "est"),
    ("IAEz (estimate)", "iae_est_z_m_s", "std_est_z_m", "est"),
    ("IAEx (GPS)", "iae_gps_x_m_s", "std_gps_x_m", "gps"),
    ("IAEy (GPS)", "iae_gps_y_m_s", "std_gps_y_m", "gps"),
    ("IAEz (GPS)", "iae_gps_z_m_s", "std_gps_z_m", "gps"),
]
J_ROWS = [
    ("J_tau_phi [N m]", "j_tau_phi_nm"),
    ("J_tau_theta [N m]", "j_tau_theta_nm"),
    ("J_u_s [N]", "j_u_s_n"),
    ("J_tau_psi [N m]", "j_tau_psi_nm"),
    ("motor saturation [fraction]", "motor_saturation_frac"),
    ("RMS body rate [rad/s]", "rms_body_rate_rad_s"),
    ("RMS tilt [rad]", "rms_tilt_rad"),
]


@dataclass(frozen=True)
class CompareResult:
    """Per-seed metrics of both controllers and the aggregated table rows."""

    scenario: str
    runs: int
    seeds: tuple[int, ...]
    labels: tuple[str, str]
    per_seed: dict[str, list[dict[str, Any]]]
    rows: list[dict[str, Any]]
    findings: list[str]
    divergences: dict[str, int]
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_markdown(self) -> str:
        bs, pd_ = self.labels
        out = [
            f"## BS vs PD — scenario `{self.scenario}`, {self.runs} seeds "
            f"({self.seeds[0]}..{self.seeds[-1]})",
            "",
            f"BS = {bs}; PD = {pd_}. Mission phase only. IAE = ∫|e| dt in m·s (true position, "
            "the autopilot's estimate, raw GPS fixes); σ = standard deviation of the error "
            "signal in m (mean over seeds); spread = standard deviation of the index across "
            "seeds. Divergences: "
            f"BS {self.divergences.get('bs', 0)}/{self.runs}, "
            f"PD {self.divergences.get('pd', 0)}/{self.runs} (diverged runs are excluded).",
            "",
            "### Tracking (layout of the paper's Table 2)",
            "",
            "| Performance index | BS | PD | σ_BS [m] | σ_PD [m] | spread BS | spread PD | verdict |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in self.rows:
            if r["table"] != "iae":
                continue
            out.append(
                f"| {r['index']} | {_f(r['bs_mean'])} | {_f(r['pd_mean'])} | {_f(r['bs_sigma'])} | "
                f"{_f(r['pd_sigma'])} | {_f(r['bs_spread'])} | {_f(r['pd_spread'])} | {r['verdict']} |"
            )
        out += [
            "",
            "### Control effort (layout of the paper's Table 3; J = Σ|u_k| at the controller rate, SI)",
            "",
            "| Performance index | BS | PD | spread BS | spread PD | verdict |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for r in self.rows:
            if r["table"] != "j":
                continue
            out.append(
                f"| {r['index']} | {_f(r['bs_mean'])} | {_f(r['pd_mean'])} | "
                f"{_f(r['bs_spread'])} | {_f(r['pd_spread'])} | {r['verdict']} |"
            )
        out += ["", "### Findings", ""]
        out += [f"- {s}" for s in self.findings]
        return "\n".join(out) + "\n"

    def to_csv(self) -> str:
        buf = io.StringIO()
        cols = ["table", "index", "metric", "bs_mean", "pd_mean", "bs_sigma", "pd_sigma",
                "bs_spread", "pd_spread", "diff_mean", "diff_se", "verdict"]  # fmt: skip
        w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in self.rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
        return buf.getvalue()

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "runs": self.runs,
            "seeds": list(self.seeds),
            "labels": {"bs": self.labels[0], "pd": self.labels[1]},
            "divergences": self.divergences,
            "rows": self.rows,
            "findings": self.findings,
            "per_seed": self.per_seed,
            "wall_s": round(self.wall_s, 3),
        }

    def to_json(self) -> str:
        return json.dumps(_clean(self.to_dict()), indent=2)


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, np.generic):
        return _clean(x.item())
    return x


def _f(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 0.01:
        return f"{v:.3f}"
    return f"{v:.2e}" if a > 0 else "0"


#: Smallest relative difference reported as a win (smaller ones are "tie (< 5 %)").
MIN_RELATIVE = 0.05


def _verdict(bs: np.ndarray, pd_: np.ndarray, lower_is_better: bool = True) -> tuple[str, float, float]:
    """'BS better' / 'PD better' when the paired difference exceeds 2 standard errors AND 5 %."""
    ok = np.isfinite(bs) & np.isfinite(pd_)
    if not ok.any():
        return "n/a", math.nan, math.nan
    d = bs[ok] - pd_[ok]
    mean = float(d.mean())
    scale = max(abs(float(bs[ok].mean())), abs(float(pd_[ok].mean())))
    if ok.sum() > 1:
        se = float(d.std(ddof=1) / math.sqrt(ok.sum()))
        significant = abs(mean) > 2 * se
    else:
        se = math.nan
        significant = True
    if not significant or scale == 0:
        return "tie", mean, se
    if abs(mean) < MIN_RELATIVE * scale:
        return "tie (< 5 %)", mean, se
    better_bs = (mean < 0) == lower_is_better
    ref = float(pd_[ok].mean()) if better_bs else float(bs[ok].mean())
    other = float(bs[ok].mean()) if better_bs else float(pd_[ok].mean())
    pct = (1 - other / ref) * 100 if ref else 0.0
    return (f"BS better ({pct:.0f} % lower)" if better_bs else f"PD better ({pct:.0f} % lower)"), mean, se


def compare(
    scenario: Scenario,
    *,
    runs: int = 10,
    seed0: int | None = None,
    bs: dict[str, Any] | None = None,
    pd: dict[str, Any] | None = None,
    progress: ProgressFn | None = None,
) -> CompareResult:
    """Fly ``scenario`` with BS and with PD for ``runs`` seeds and aggregate the indices.

    ``bs`` / ``pd`` are ``[controller]`` overrides (default: the scenario's backstepping
    settings, and ``kind = "pd"`` with the scenario's PD specs).
    """
    import time

    from tarspot.sim.run import simulate

    t0 = time.perf_counter()
    first = scenario.seed if seed0 is None else seed0
    seeds = tuple(range(first, first + runs))
    bs_over = {"kind": "backstepping", **(bs or {})}
    pd_over = {"kind": "pd", **(pd or {})}
    scen = {
        "bs": scenario.with_overrides({"controller": bs_over}),
        "pd": scenario.with_overrides({"controller": pd_over}),
    }
    per_seed: dict[str, list[dict[str, Any]]] = {"bs": [], "pd": []}
    div = {"bs": 0, "pd": 0}
    total = 2 * runs
    done = 0
    for seed in seeds:
        for key in ("bs", "pd"):
            res = simulate(scen[key].with_overrides({"seed": seed}))
            m = res.metrics()
            m["seed"] = seed
            per_seed[key].append(m)
            div[key] += int(res.diverged)
            done += 1
            if progress is not None:
                progress(done, total, "flights")
    labels = (scen["bs"].controller.label, scen["pd"].controller.label)

    def arr(key: str, metric: str) -> np.ndarray:
        return np.array(
            [np.nan if m["diverged"] else float(m.get(metric, np.nan)) for m in per_seed[key]]
        )

    def stats(a: np.ndarray) -> tuple[float, float]:
        a = a[np.isfinite(a)]
        if len(a) == 0:
            return math.nan, math.nan
        return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0

    rows: list[dict[str, Any]] = []
    for label, metric, sigma_metric, src in IAE_ROWS:
        b, p = arr("bs", metric), arr("pd", metric)
        (bm, bsd), (pm, psd) = stats(b), stats(p)
        verdict, dm, dse = _verdict(b, p)
        rows.append({
            "table": "iae", "index": label, "metric": metric, "source": src,
            "bs_mean": bm, "pd_mean": pm,
            "bs_sigma": stats(arr("bs", sigma_metric))[0], "pd_sigma": stats(arr("pd", sigma_metric))[0],
            "bs_spread": bsd, "pd_spread": psd, "diff_mean": dm, "diff_se": dse, "verdict": verdict,
        })  # fmt: skip
    for label, metric in J_ROWS:
        b, p = arr("bs", metric), arr("pd", metric)
        (bm, bsd), (pm, psd) = stats(b), stats(p)
        verdict, dm, dse = _verdict(b, p)
        rows.append({
            "table": "j", "index": label, "metric": metric, "bs_mean": bm, "pd_mean": pm,
            "bs_sigma": None, "pd_sigma": None, "bs_spread": bsd, "pd_spread": psd,
            "diff_mean": dm, "diff_se": dse, "verdict": verdict,
        })  # fmt: skip
    return CompareResult(
        scenario=scenario.name,
        runs=runs,
        seeds=seeds,
        labels=labels,
        per_seed=per_seed,
        rows=rows,
        findings=_findings(rows, div, runs),
        divergences=div,
        wall_s=time.perf_counter() - t0,
    )


def _findings(rows: list[dict[str, Any]], div: dict[str, int], runs: int) -> list[str]:
    out: list[str] = []
    by = {r["index"]: r for r in rows}
    wins = [r["index"] for r in rows if r["verdict"].startswith("BS better")]
    losses = [r["index"] for r in rows if r["verdict"].startswith("PD better")]
    ties = [r["index"] for r in rows if r["verdict"].startswith("tie")]
    if wins:
        out.append("BS wins on: " + ", ".join(wins) + ".")
    if losses:
        out.append("BS does NOT win (PD better) on: " + ", ".join(losses) + ".")
    if ties:
        out.append("No significant or no practical (< 5 %) difference (tie) on: "
                   + ", ".join(ties) + ".")  # fmt: skip
    true_rows = [by[k] for k in ("IAEx", "IAEy") if k in by]
    est_rows = [by[k] for k in ("IAEx (estimate)", "IAEy (estimate)") if k in by]
    if true_rows and est_rows and any(r["verdict"].startswith("tie") for r in true_rows) and any(
        r["verdict"].startswith("BS better") for r in est_rows
    ):
        out.append(
            "Horizontal TRUE-position IAE is dominated by the GPS error the estimator follows: "
            "there BS and PD tie, although BS tracks its own (logged) estimate better. "
            "Theorem 1's robustness covers only matched perturbations, not sensor errors."
        )
    if div["bs"] or div["pd"]:
        out.append(f"Divergences: BS {div['bs']}/{runs}, PD {div['pd']}/{runs}.")
    return out
