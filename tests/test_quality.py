"""Flight-quality metrics on in-memory flights with known answers."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from tarspot import quality as Q
from tarspot.errors import InputError
from tarspot.flight import Flight
from tarspot.geo.earth import Origin

ORIGIN = Origin(40.0, -88.0, 200.0, "ardupilot")


def circle(t, r=5.0, period=360.0, z=2.3, t0=0.0):
    w = 2 * math.pi / period
    return np.column_stack([r * (1 - np.cos(w * (t - t0))), -r * np.sin(w * (t - t0)),
                            np.full(len(t), -z)])


def make_flight(*, setpoints=True, controls=True, gap=None, n=10001, dt=0.01):
    t = np.arange(n) * dt
    ref = circle(t)
    est = ref.copy()
    est[:, 0] -= 0.5 * np.sin(2 * math.pi * t / 10.0)   # e_north = +0.5 sin
    est[:, 2] -= 0.2                                      # e_down = +0.2
    pos = pd.DataFrame({"t_s": t, "north_m": est[:, 0], "east_m": est[:, 1], "down_m": est[:, 2]})
    streams = {"position": pos}
    if setpoints:
        sp = pd.DataFrame({"t_s": t, "north_m": ref[:, 0], "east_m": ref[:, 1],
                           "down_m": ref[:, 2], "yaw_rad": 0.0})
        if gap is not None:
            sp = sp[(sp.t_s < gap[0]) | (sp.t_s > gap[1])]
        streams["setpoints"] = sp
    if controls:
        streams["controls"] = pd.DataFrame({"t_s": t, "roll": 0.01 * np.sin(t), "pitch": -0.02,
                                            "yaw": 0.0, "thrust": 0.5})
    gps_t = t[::20]
    streams["gps"] = pd.DataFrame({"t_s": gps_t, "lat_deg": 40.0, "lon_deg": -88.0, "alt_m": 200.0,
                                   "fix_type": np.where(gps_t < 50, 3, 6), "satellites": 14,
                                   "hdop": 0.8, "speed_m_s": 0.1, "utc_s": 1.7e9 + gps_t})
    return Flight.build(origin=ORIGIN, controls_unit="normalised", **streams)


def test_iae_sigma_from_setpoints_match_closed_form():
    q = Q.assess(make_flight())
    n, e, d = (q.axis(a) for a in Q.AXES)
    # ∫|0.5 sin(2πt/10)| over 100 s = 100 * 2*0.5/π
    assert n.iae_m_s == pytest.approx(100 / math.pi, rel=1e-3)
    assert n.sigma_m == pytest.approx(0.5 / math.sqrt(2), rel=1e-3)
    assert e.iae_m_s == pytest.approx(0.0, abs=1e-9)
    assert d.iae_m_s == pytest.approx(20.0, rel=1e-6) and d.sigma_m == pytest.approx(0, abs=1e-9)
    assert d.ise_m2_s == pytest.approx(0.04 * 100, rel=1e-6)
    assert q.tracking_source.startswith("logged setpoints")
    assert q.tracking_window_source == "all"  # level flight only: no take-off/landing to cut


def test_tracking_phase_excludes_take_off_and_landing():
    """Table 2 is for the tracking phase: a whole-log IAE would be dominated by climb/descent."""
    t = np.arange(0.0, 100.0, 0.1)
    h = np.interp(t, [0, 10, 20, 80, 90, 100], [0, 0, 5, 5, 0, 0])  # climb, cruise, descend
    pos = pd.DataFrame({"t_s": t, "north_m": 0.0, "east_m": 0.0, "down_m": -h})
    # the vehicle lags its climb/descent setpoint by 1 m, and tracks cruise to 1 cm
    lag = np.where((t > 10) & (t < 20) | (t > 80) & (t < 90), 1.0, 0.01)
    sp = pd.DataFrame({"t_s": t, "north_m": 0.0, "east_m": 0.0, "down_m": -h - lag, "yaw_rad": 0.0})
    f = Flight.build(position=pos, setpoints=sp)
    w = Q.mission_window(f)
    # the window starts near the top of the climb (within the cruise tolerance) and ends early
    # in the descent
    assert w is not None and 15.0 <= w[0] <= 20.0 and 80.0 <= w[1] <= 85.0
    q = Q.assess(f)
    assert q.tracking_window_source == "auto"
    whole = Q.assess(f, t_range_s=(0.0, 100.0))
    assert whole.tracking_window_source == "given"
    assert whole.axis("down").iae_m_s > 3 * q.axis("down").iae_m_s


def test_gaps_not_integrated():
    q = Q.assess(make_flight(gap=(40.0, 50.0)))
    assert q.axis("down").iae_m_s == pytest.approx(0.2 * 90, rel=2e-3)


def test_circle_reference_like_the_paper():
    ref = Q.parse_reference("circle:r=5,period=360,z=2.3")
    t = np.array([0.0, 90.0, 180.0])
    p = ref.positions(t, t_first=0.0)
    # paper: x = -5cos(πt/180)+5, y = -5 sin(πt/180)
    assert p[1] == pytest.approx([5.0, -5.0, -2.3]) and p[2] == pytest.approx([10.0, 0.0, -2.3])
    q = Q.assess(make_flight(setpoints=False), reference=ref)
    assert q.axis("north").iae_m_s == pytest.approx(100 / math.pi, rel=1e-3)
    assert "circle" in q.tracking_source
    # a shifted start time changes the result; outside the lap nothing is scored
    ref2 = Q.parse_reference("circle:r=5,period=360,z=2.3,t0=50,laps=0.1")
    q2 = Q.assess(make_flight(setpoints=False), reference=ref2)
    assert q2.axis("down").duration_s == pytest.approx(36.0, abs=0.02)


def test_reference_csv_xyz(tmp_path):
    t = np.arange(0, 100.01, 0.5)
    c = circle(t)
    p = tmp_path / "ref.csv"
    pd.DataFrame({"t_s": t, "x": c[:, 0], "y": c[:, 1], "z": -c[:, 2]}).to_csv(p, index=False)
    q = Q.assess(make_flight(setpoints=False), reference=Q.parse_reference(p))
    assert q.axis("down").iae_m_s == pytest.approx(20.0, rel=1e-3)


@pytest.mark.parametrize("spec", ["circle:r=5,speed=3", "circle:r=5,period=0", "nope.csv"])
def test_bad_reference(spec):
    with pytest.raises(InputError):
        Q.parse_reference(spec)


def test_no_setpoints_reports_unavailable_rest_runs():
    q = Q.assess(make_flight(setpoints=False))
    assert q.tracking == () and "unavailable" in q.tracking_note
    assert "unavailable" in q.headline()
    assert q.gps is not None and q.gps.rtk_frac == pytest.approx(0.5, abs=0.01)
    tables = Q.quality_tables(q)
    assert tables["table2"][1][1] == "-"


def test_control_effort_paper_sum_and_integral():
    q = Q.assess(make_flight())
    c = {x.channel: x for x in q.controls}
    assert c["pitch"].j_sum == pytest.approx(0.02 * 10001)
    assert c["pitch"].j_int_s == pytest.approx(0.02 * 100, rel=1e-9)
    assert c["thrust"].symbol == "u_s" and c["pitch"].rate_hz == pytest.approx(100)
    assert c["roll"].activity > 0
    assert c["yaw"].j_sum == 0.0


def test_blur_correlation_and_usable_share():
    rng = np.random.default_rng(1)
    rate = rng.uniform(0, 2, 200)
    ratio = 1.0 - 0.3 * rate + rng.normal(0, 0.05, 200)
    frames = pd.DataFrame({"blur_varlap": 100 * ratio, "blur_ratio": ratio, "rate_rad_s": rate,
                           "speed_m_s": 5.0, "usable": ratio >= 0.5})
    q = Q.assess(make_flight(), frames=frames, max_blur=0.5, frames_failed=3)
    assert q.blur.corr_rate_pearson > 0.9 and q.blur.corr_rate_spearman > 0.9
    assert q.blur.frac_blurred == pytest.approx(np.mean(ratio < 0.5))
    assert q.usable_frac == pytest.approx(np.mean(ratio >= 0.5)) and q.frames_failed == 3
    assert math.isnan(q.blur.corr_speed_pearson)  # constant speed: undefined, not 0


def test_coverage_union():
    sq = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    assert Q.coverage_area_m2([sq, sq + [5, 0]]) == pytest.approx(150, rel=0.03)
    assert Q.coverage_area_m2([]) == 0.0


def test_tables_in_paper_layout_two_flights():
    a = Q.assess(make_flight())
    b = Q.assess(make_flight(gap=(0, 50)))
    t = Q.quality_tables([a, b], ["BS", "PD"])
    assert t["table2"][0] == ["Performance Index", "BS", "PD", "σ_BS", "σ_PD"]
    assert [r[0].split()[0] for r in t["table2"][1:]] == ["IAEx", "IAEy", "IAEz"]
    assert [r[0].split()[0] for r in t["table3"][1:]] == ["J_τ_φ", "J_τ_θ", "J_u_s", "J_τ_ψ"]
    txt = Q.format_tables(t)
    assert "Table 2" in txt and "σ_PD" in txt
    d = a.to_dict()
    assert d["tracking"][0]["axis"] == "north"
