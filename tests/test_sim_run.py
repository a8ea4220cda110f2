"""Closed-loop behaviour: physics, divergence of Table 1, determinism, integration accuracy,
BS vs PD under matched perturbations, missions, scenarios, and the autopilot's view."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from tarspot.errors import DivergedError, InputError
from tarspot.flight import Flight
from tarspot.geo.earth import geodetic_to_ned
from tarspot.sim.disturbance import dryden, dryden_params
from tarspot.sim.model import Vehicle, body_rates, deriv, paper_to_zyx, rotation_paper
from tarspot.sim.run import simulate
from tarspot.sim.scenario import Scenario
from tarspot.sim.sensors import SensorConfig, draw_errors
from tarspot.sim.trajectory import TrajectoryConfig, build_reference, survey_rows


def short(preset: str, duration: float, **over) -> Scenario:
    return Scenario.load(preset).with_overrides({"duration_s": duration, **over})


@pytest.fixture(scope="module")
def full60():
    return simulate(short("full", 60.0))


# ---------------------------------------------------------------------- plant
def test_plant_hover_equilibrium_and_model_11() -> None:
    veh = Vehicle()
    prm = veh.params()
    alloc = veh.allocation()
    s = np.zeros(16)
    s[2] = 2.3
    s[12:] = veh.hover_thrust_n
    ds = np.zeros(16)
    dl = np.zeros(4)
    deriv(s, s[12:].copy(), alloc, np.zeros(3), prm, np.zeros(20), 0.0, 2.3, 0.0, 0.0, ds, dl)
    assert np.allclose(ds, 0.0, atol=1e-12)
    # tilted: (11) x'' = -(u/m) sin(theta), y'' = (u/m) cos(theta) sin(phi)
    s[6], s[7] = 0.1, 0.2
    deriv(s, s[12:].copy(), alloc, np.zeros(3), prm, np.zeros(20), 0.0, 2.3, 0.0, 0.0, ds, dl)
    u = 4 * veh.hover_thrust_n
    assert ds[3] == pytest.approx(-(u / veh.mass_kg) * math.sin(0.2))
    assert ds[4] == pytest.approx((u / veh.mass_kg) * math.cos(0.2) * math.sin(0.1))
    assert ds[5] == pytest.approx((u / veh.mass_kg) * math.cos(0.2) * math.cos(0.1) - 9.81)


def test_attitude_conventions_zyx_and_body_rates() -> None:
    rng = np.random.default_rng(0)
    phi, th, psi = rng.uniform(-0.5, 0.5, (3, 50))
    roll, pitch, yaw = paper_to_zyx(phi, th, psi)
    # ZYX rebuild of the same rotation
    cr, sr, cp, sp_, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    r_zyx = np.empty((50, 3, 3))
    r_zyx[:, 0] = np.stack([cy * cp, cy * sp_ * sr - sy * cr, cy * sp_ * cr + sy * sr], -1)
    r_zyx[:, 1] = np.stack([sy * cp, sy * sp_ * sr + cy * cr, sy * sp_ * cr - cy * sr], -1)
    r_zyx[:, 2] = np.stack([-sp_, cp * sr, cp * cr], -1)
    assert np.allclose(r_zyx, rotation_paper(phi, th, psi), atol=1e-12)
    # body rates: skew(w) = R^T dR/dt, numerically
    d = rng.uniform(-1, 1, 3)
    h = 1e-6
    r0 = rotation_paper(phi[0], th[0], psi[0])
    r1 = rotation_paper(phi[0] + d[0] * h, th[0] + d[1] * h, psi[0] + d[2] * h)
    w = r0.T @ (r1 - r0) / h
    p, q, r = body_rates(phi[0], th[0], d[0], d[1], d[2])
    assert [w[2, 1], w[0, 2], w[1, 0]] == pytest.approx([p, q, r], abs=1e-5)


def test_closed_loop_hover_holds_without_disturbance() -> None:
    res = simulate(short("nominal", 16.0, controller={"sign": "tanh"}))
    tr = res.truth
    hold = tr[(tr.t_s > 12.0) & (tr.t_s < 15.0)]  # the hover after the climb
    assert not res.diverged
    err = np.hypot(hold.north_m - hold.ref_north_m, hold.east_m - hold.ref_east_m)
    assert err.max() < 0.01
    assert np.abs(hold.down_m - hold.ref_down_m).max() < 0.002
    assert hold.u_s_n.mean() == pytest.approx(1.3 * 9.81, rel=1e-3)


# ---------------------------------------------------------------------- stability / accuracy
def test_table1_diverges_and_retuned_does_not() -> None:
    bad = simulate(short("nominal", 40.0, controller={"variant": "printed", "gains": "table1"}))
    assert bad.diverged
    assert bad.divergence_reason
    assert bad.divergence_t_s is not None and bad.divergence_t_s < 40.0
    assert len(bad.truth) == round(bad.divergence_t_s / 0.01)
    with pytest.raises(DivergedError, match="diverged at t ="):
        bad.raise_if_diverged()
    good = simulate(short("full", 40.0, controller={"variant": "printed", "gains": "retuned"}))
    assert not good.diverged


def test_deterministic_per_seed(full60) -> None:
    again = simulate(short("full", 60.0))
    pd.testing.assert_frame_equal(full60.truth, again.truth)
    other = simulate(short("full", 60.0, seed=1))
    assert not np.allclose(other.truth.north_m.to_numpy(), full60.truth.north_m.to_numpy())


def test_rk4_substeps_agree() -> None:
    # RK4 at T with ZOH vs RK4 at T/10: same metrics (the sgn chatter makes sub-mm details
    # differ, hence the absolute floor of 0.01 m s on IAE)
    a = simulate(short("wind", 40.0))
    b = simulate(short("wind", 40.0, timing={"substeps": 10}))
    ma, mb = a.metrics(), b.metrics()
    assert ma["iae_true_x_m_s"] > 0.5
    for k in ("iae_true_x_m_s", "iae_true_y_m_s", "iae_true_z_m_s", "j_tau_theta_nm", "j_u_s_n"):
        assert ma[k] == pytest.approx(mb[k], rel=0.03, abs=0.01), k
    diff = np.abs(a.truth[["north_m", "east_m", "down_m"]].to_numpy()
                  - b.truth[["north_m", "east_m", "down_m"]].to_numpy())  # fmt: skip
    # lift-off in the wind differs by ~2 cm: ground contact is resolved once per period
    airborne = a.truth.t_s.to_numpy() > 5.0
    assert diff[airborne].max() < 0.005
    assert diff.max() < 0.05


def test_bs_beats_pd_on_iae_z_under_matched() -> None:
    for seed in (0, 1):
        bs = simulate(short("matched", 45.0, seed=seed)).metrics()
        pd_ = simulate(short("matched", 45.0, seed=seed, controller={"kind": "pd"})).metrics()
        assert bs["tracking_s"] > 25
        assert bs["iae_true_z_m_s"] * 10 < pd_["iae_true_z_m_s"]


def test_compare_table_and_findings() -> None:
    from tarspot.sim.compare import compare

    res = compare(short("matched", 35.0), runs=2)
    md = res.to_markdown()
    assert "| IAEz |" in md and "J_tau_psi" in md
    row = next(r for r in res.rows if r["index"] == "IAEz")
    assert row["verdict"].startswith("BS better")
    assert any("BS wins on" in f for f in res.findings)
    assert res.to_csv().splitlines()[0].startswith("table,index,metric")
    assert '"rows"' in res.to_json()


# ---------------------------------------------------------------------- missions
def test_survey_rows_cover_field_with_overlap() -> None:
    cfg = TrajectoryConfig(kind="survey", altitude_m=10.0, side_overlap=0.7, hfov_deg=92.6,
                           field_width_m=40.0, field_length_m=60.0)  # fmt: skip
    spacing = cfg.row_spacing_m()
    assert spacing == pytest.approx(2 * 10 * math.tan(math.radians(46.3)) * 0.3)
    rows = survey_rows(cfg)
    east = sorted({round(a[1], 6) for a, _ in rows})
    assert np.allclose(np.diff(east), spacing)
    footprint = spacing / 0.3
    assert east[0] - footprint / 2 <= cfg.field_east_m
    assert east[-1] + footprint / 2 >= cfg.field_east_m + cfg.field_width_m
    # boustrophedon: alternate directions
    assert rows[0][0][0] < rows[0][1][0] and rows[1][0][0] > rows[1][1][0]
    ref = build_reference(cfg, 0.01)
    assert np.abs(np.diff(ref.pos, axis=0)).max() < 0.05  # continuous
    assert np.abs(ref.vel).max() <= cfg.speed_m_s + 1e-9
    assert np.abs(ref.acc).max() <= cfg.accel_m_s2 + 1e-6
    on = ref.on_row
    assert ref.pos[on, 2].min() == pytest.approx(10.0)


def test_waypoint_csv(tmp_path) -> None:
    p = tmp_path / "wp.csv"
    p.write_text("# a square\nnorth_m,east_m,alt_m,speed_m_s\n0,0,5,\n10,0,5,2\n10,10,5,\n")
    sc = Scenario.load("nominal").with_overrides(
        {"trajectory": {"kind": "waypoints", "file": str(p)}}
    )
    res = simulate(sc)
    assert not res.diverged
    tr = res.truth
    assert tr.north_m.max() == pytest.approx(10.0, abs=0.1)
    assert tr.east_m.max() == pytest.approx(10.0, abs=0.1)
    assert tr.down_m.iloc[-1] == pytest.approx(0.0, abs=0.01)  # landed
    p.write_text("x,y\n1,2\n")
    with pytest.raises(InputError, match="north_m"):
        simulate(sc)


# ---------------------------------------------------------------------- scenarios
def test_scenario_toml_errors_name_the_key(tmp_path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('base = "wind"\n[disturbance.wind]\nspeed = 3\n')
    with pytest.raises(InputError, match="disturbance.wind.speed"):
        Scenario.load(p)
    p.write_text('[controller]\nkind = "lqr"\n')
    with pytest.raises(InputError, match="controller.kind"):
        Scenario.load(p)
    p.write_text('[sensors]\ngps_rate_hz = "fast"\n')
    with pytest.raises(InputError, match="sensors.gps_rate_hz"):
        Scenario.load(p)
    p.write_text("[vehicle\n")
    with pytest.raises(InputError, match="malformed TOML"):
        Scenario.load(p)
    with pytest.raises(InputError, match="unknown scenario"):
        Scenario.load("stormy")


def test_scenario_presets_inherit_and_round_trip(tmp_path) -> None:
    full = Scenario.load("full")
    assert full.disturbance.matched.enabled and full.disturbance.wind.enabled
    assert not full.sensors.perfect_state and full.vehicle.motor_tau_s == 0.03
    assert Scenario.load("nominal").sensors.perfect_state
    assert Scenario.from_dict(full.to_dict()) == full
    p = tmp_path / "mine.toml"
    p.write_text(full.to_toml())
    assert Scenario.load(p) == full
    p.write_text('base = "matched"\nseed = 7\n[controller]\nkind = "pd"\n')
    s = Scenario.load(p)
    assert s.seed == 7 and s.controller.kind == "pd" and s.disturbance.matched.enabled


# ---------------------------------------------------------------------- disturbances / sensors
def test_dryden_light_turbulence_statistics() -> None:
    su, sw, lu, lw = dryden_params(2.3, "light")
    assert su == pytest.approx(1.51, abs=0.02) and sw == pytest.approx(0.77, abs=0.01)
    assert lu == pytest.approx(23.0, abs=0.5) and lw == pytest.approx(3.05, abs=0.01)
    turb = dryden(np.full(400_000, 5.0), 0.01, 2.3, "light", np.random.default_rng(3))
    assert turb[:, 0].std() == pytest.approx(su, rel=0.15)
    assert turb[:, 1].std() == pytest.approx(su, rel=0.15)
    assert turb[:, 2].std() == pytest.approx(sw, rel=0.1)


def test_gps_error_is_about_1p5_m() -> None:
    cfg = SensorConfig()
    e = draw_errors(cfg, 200_000, 0.01, np.random.default_rng(0))
    assert e.is_gps.mean() == pytest.approx(0.1, abs=1e-3)
    assert e.gps_pos[:, :2].std() == pytest.approx(cfg.gps_horizontal_sigma_m, rel=0.2)


# ---------------------------------------------------------------------- the autopilot's view
def test_to_flight_streams(full60) -> None:
    f = full60.to_flight(autopilot="ardupilot")
    assert isinstance(f, Flight)
    assert f.origin is not None and f.origin.projection == "ardupilot"
    assert f.controls_unit == "SI: N*m, N*m, N*m, N"
    assert "ArduCopter V4.5.7" in f.meta.firmware
    gps = f.gps
    rate = (len(gps) - 1) / (gps.t_s.iloc[-1] - gps.t_s.iloc[0])
    assert 5.0 <= rate <= 10.5
    assert np.allclose(gps.utc_s - gps.t_s, full60.utc_start_s)
    assert f.utc_offset_s == pytest.approx(full60.utc_start_s)
    assert set(gps.fix_type) == {3.0}
    trig = f.triggers
    assert len(trig) >= 5 and np.allclose(np.diff(trig.t_s), 2.0)
    assert trig.seq.iloc[0] == 1
    assert list(f.actuators.columns) == ["t_s", "m1", "m2", "m3", "m4"]
    assert f.actuators[["m1", "m2", "m3", "m4"]].to_numpy().max() <= 1.0
    # the log shows the estimate, not the truth
    tr = full60.truth
    est = tr.set_index("t_s").loc[f.position.t_s.to_numpy()]
    assert np.allclose(f.position.north_m, est.est_north_m, atol=0.02)


def test_global_position_consistent_with_the_world_in_both_projections() -> None:
    # perfect state: the autopilot's estimate is the truth, so its lat/lon must be the world's
    sc = Scenario.load("nominal").with_overrides(
        {"trajectory": {"kind": "survey", "field_length_m": 80.0, "field_width_m": 20.0},
         "duration_s": 70.0}
    )  # fmt: skip
    res = simulate(sc)
    tr = res.truth.set_index("t_s")
    for ap in ("ardupilot", "px4"):
        f = res.to_flight(autopilot=ap)
        g = f.global_position
        t = tr.loc[g.t_s.to_numpy()]
        n, e, _ = geodetic_to_ned(g.lat_deg.to_numpy(), g.lon_deg.to_numpy(), g.alt_m.to_numpy(),
                                  res.origin)  # fmt: skip
        assert np.abs(n - t.north_m.to_numpy()).max() < 0.005
        assert np.abs(e - t.east_m.to_numpy()).max() < 0.005
        assert np.hypot(t.north_m, t.east_m).max() > 40


def test_user_controller_protocol_runs_the_same_loop() -> None:
    """A Python controller goes through the same sensors/estimator/plant: wrapping the
    built-in PD gives the compiled run's results exactly."""
    from tarspot.sim.control import Controller, ControllerConfig, build_controller

    sc = short("gps", 12.0, controller={"kind": "pd"})

    class Wrapped:
        name = "wrapped PD"

        def __init__(self) -> None:
            self.inner = build_controller(ControllerConfig(kind="pd"), sc.vehicle)

        def reset(self) -> None:
            self.inner.reset()

        def compute(self, t_s, est, ref, period_s):
            return self.inner.compute(t_s, est, ref, period_s)

        def describe(self):
            return {"name": self.name}

    mine = Wrapped()
    assert isinstance(mine, Controller)
    a = simulate(sc)
    b = simulate(sc, controller=mine)
    cols = ["north_m", "east_m", "down_m", "roll_rad", "est_north_m", "u_s_n", "tau_phi_nm"]
    np.testing.assert_allclose(a.truth[cols].to_numpy(), b.truth[cols].to_numpy(), atol=1e-9)
    assert b.controller["name"] == "wrapped PD"


def test_mixer_bounds_and_exactness() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from tarspot.sim.kernel import mix

    veh = Vehicle(frame="X")
    alloc = veh.allocation()
    ainv = np.linalg.inv(alloc)
    fmax = veh.thrust_max_n

    @settings(max_examples=300, deadline=None)
    @given(
        st.floats(0, 40), st.floats(-3, 3), st.floats(-3, 3), st.floats(-0.3, 0.3)
    )
    def check(u: float, tphi: float, tth: float, tpsi: float) -> None:
        f = np.zeros(4)
        sat = mix(u, tphi, tth, tpsi, ainv, fmax, f)
        assert np.all(f >= 0) and np.all(f <= fmax)
        if sat == 0.0:
            assert np.allclose(alloc @ f, [u, tphi, tth, tpsi], atol=1e-9)
        else:
            # roll/pitch keep their ratio even when limited
            got = alloc @ f
            if abs(tphi) + abs(tth) > 1e-6 and abs(got[1]) + abs(got[2]) > 1e-6:
                assert tphi * got[2] - tth * got[1] == pytest.approx(0.0, abs=1e-6)

    check()


def test_camera_triggers_by_distance() -> None:
    res = simulate(short("nominal", 60.0, trajectory={"kind": "survey"},
                         camera={"distance_m": 5.0}))  # fmt: skip
    f = res.to_flight()
    trig = f.triggers
    assert len(trig) > 3
    n, e, _ = geodetic_to_ned(trig.lat_deg.to_numpy(), trig.lon_deg.to_numpy(),
                              trig.alt_m.to_numpy(), res.origin)  # fmt: skip
    gaps = np.hypot(np.diff(n), np.diff(e))
    assert np.all(gaps >= 4.9) and np.median(gaps) < 5.2


def test_rigid6dof_conserves_momentum_and_matches_paper_near_hover() -> None:
    from tarspot.sim.model import rk4_step

    veh = Vehicle(plant="rigid6dof", motor_tau_s=0.0)
    prm = veh.params()
    prm[0] = 1e9  # huge mass: thrust-free rotation only matters here
    alloc = veh.allocation()
    inertia = np.array([veh.ixx_kg_m2, veh.iyy_kg_m2, veh.izz_kg_m2])
    s = np.zeros(16)
    s[2] = 10.0
    s[6:9] = [0.3, -0.2, 0.1]
    s[9:12] = [1.0, -2.0, 3.0]

    def invariants(x: np.ndarray) -> tuple[float, float]:
        w = np.array(body_rates(x[6], x[7], x[9], x[10], x[11]))
        return float(np.linalg.norm(inertia * w)), float(0.5 * np.sum(inertia * w * w))

    l0, e0 = invariants(s)
    dl = np.zeros(4)
    for _ in range(200):  # 2 s of torque-free tumbling
        rk4_step(s, np.zeros(4), alloc, np.zeros(3), prm, np.zeros(20), 0.0, 0.01, 10, 0.0, 0.0,
                 0.0, dl)  # fmt: skip
    l1, e1 = invariants(s)
    assert l1 == pytest.approx(l0, rel=1e-8) and e1 == pytest.approx(e0, rel=1e-8)
    # near hover it is model (11): same closed-loop metrics
    a = simulate(short("wind", 40.0)).metrics()
    b = simulate(short("wind", 40.0, vehicle={"plant": "rigid6dof"})).metrics()
    for k in ("iae_true_x_m_s", "iae_true_y_m_s", "j_tau_theta_nm"):
        assert b[k] == pytest.approx(a[k], rel=0.02), k


def test_scenario_waypoint_file_relative_to_scenario(tmp_path) -> None:
    d = tmp_path / "mission"
    d.mkdir()
    (d / "wp.csv").write_text("north_m,east_m,alt_m\n4,0,3\n")
    (d / "s.toml").write_text('base = "nominal"\n[trajectory]\nkind = "waypoints"\nfile = "wp.csv"\n')
    sc = Scenario.load(d / "s.toml")
    assert sc.trajectory.file == str(d / "wp.csv")
    res = simulate(sc)
    assert res.truth.north_m.max() == pytest.approx(4.0, abs=0.1)


def test_survey_along_track_yaw_turns_at_row_starts() -> None:
    cfg = TrajectoryConfig(kind="survey", yaw_mode="along-track", field_length_m=30.0,
                           field_width_m=15.0)  # fmt: skip
    ref = build_reference(cfg, 0.01)
    on = ref.on_row
    heads = np.unique(np.round(np.degrees(np.abs(ref.yaw_rad[on]))))
    assert set(heads) == {0.0, 180.0}
    assert np.abs(ref.yaw_rate_rad_s).max() <= math.radians(cfg.yaw_rate_deg_s) + 1e-9
    # the yaw reference is continuous (on the circle)
    jumps = np.angle(np.exp(1j * np.diff(ref.yaw_rad)))
    assert np.abs(jumps).max() < 0.01
    sc = Scenario.load("nominal").with_overrides(
        {"trajectory": {"kind": "survey", "yaw_mode": "along-track", "field_length_m": 30.0,
                        "field_width_m": 15.0}, "duration_s": 70.0}
    )  # fmt: skip
    res = simulate(sc)
    tr = res.truth[res.truth.on_row]
    err = np.angle(np.exp(1j * (tr.yaw_rad - tr.ref_yaw_rad)))
    assert np.degrees(np.abs(err)).max() < 3.0
    assert res.metrics()["max_true_x_m"] < 0.5


@pytest.mark.parametrize("kind", ["circle", "survey"])
def test_takeoff_is_robust_across_seeds(kind: str) -> None:
    """GPS-grade estimate errors on the ground must not flip the vehicle at lift-off."""
    for seed in range(12):
        res = simulate(short("full", 20.0, seed=seed, trajectory={"kind": kind}))
        assert not res.diverged, (seed, res.divergence_reason, res.divergence_t_s)
        assert res.truth.down_m.min() < -2.0  # it climbed


def test_gps_latency_is_fused_with_delay() -> None:
    a = simulate(short("full", 120.0)).metrics()
    b = simulate(short("full", 120.0, sensors={"gps_latency_s": 0.2})).metrics()
    assert not b["diverged"]
    assert b["iae_est_x_m_s"] == pytest.approx(a["iae_est_x_m_s"], rel=0.3)


def test_simulator_numba_cache_goes_to_the_user_cache_on_a_read_only_install(tmp_path):
    """tarspot.sim's kernels (cache=True) must not try to write into a read-only site-packages."""
    import os
    import subprocess
    import sys

    code = (
        "import tarspot.color.lut as L\n"
        "L._package_writable = lambda: False  # what os.access reports on a read-only install\n"
        "import tarspot.sim.model, numba\n"
        "print(numba.config.CACHE_DIR)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "TARSPOT_CACHE_DIR")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert r.stdout.split() == [str(tmp_path / "tarspot" / "numba")]
