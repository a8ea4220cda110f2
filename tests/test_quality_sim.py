"""quality.assess on a simulated flight written to a real log agrees with the simulator's metrics."""

from __future__ import annotations

import pytest

from tarspot import quality as Q


@pytest.fixture(scope="module")
def circle(tmp_path_factory):
    from tarspot.logs import read_flight, write_flight
    from tarspot.sim.metrics import tracking_metrics
    from tarspot.sim.run import simulate

    r = simulate("gps")  # the paper's 360 s circle with GPS errors, estimate in the loop
    truth = r.truth
    mission = truth.t_s[truth.phase == 2]
    p = write_flight(r.to_flight(autopilot="ardupilot"), tmp_path_factory.mktemp("c") / "circle.bin")
    return read_flight(p), tracking_metrics(truth, 0.01, 0.1), (float(mission.iloc[0]), float(mission.iloc[-1]))


def test_iae_from_logged_setpoints_matches_simulator(circle):
    flight, m, window = circle
    q = Q.assess(flight, t_range_s=window)
    for axis, key in (("north", "x"), ("east", "y"), ("down", "z")):
        a = q.axis(axis)
        # the log is decimated (50 Hz vs 100 Hz) and integrated by trapezoids, the simulator sums
        # rectangles: within 5 %, plus 0.1 m·s for the near-zero vertical axis
        assert a.iae_m_s == pytest.approx(m[f"iae_est_{key}_m_s"], rel=0.05, abs=0.1), axis
        assert a.sigma_m == pytest.approx(m[f"std_est_{key}_m"], rel=0.15, abs=0.005), axis
    # without the window, take-off and landing add error: more IAE, not less
    q_all = Q.assess(flight)
    assert q_all.axis("down").iae_m_s > q.axis("down").iae_m_s


def test_j_control_is_the_paper_sum_at_the_log_rate(circle):
    flight, m, window = circle
    q = Q.assess(flight, t_range_s=window)
    c = {x.channel: x for x in q.controls}
    assert "N*m" in c["roll"].unit
    # Σ|u| scales with the sample count: 50 Hz in the log vs 100 Hz in the simulator
    ratio = 100.0 / c["roll"].rate_hz
    for ch, key in (("roll", "j_tau_phi_nm"), ("pitch", "j_tau_theta_nm"), ("yaw", "j_tau_psi_nm"),
                    ("thrust", "j_u_s_n")):
        assert c[ch].j_sum * ratio == pytest.approx(m[key], rel=0.1), ch
    # the rate-independent integral: J_sum / rate
    assert c["thrust"].j_int_s == pytest.approx(c["thrust"].j_sum / c["thrust"].rate_hz, rel=0.02)
