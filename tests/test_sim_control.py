"""Controller maths: symbolic Lyapunov identity of the consistent laws, hover equilibrium,
linearised pole sets / sampled spectral radii as regression oracles (simulator notes, section 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from tarspot.sim.control import ControllerConfig, build_controller
from tarspot.sim.control.backstepping import (
    BacksteppingGains,
    x_consistent,
    y_consistent,
)
from tarspot.sim.control.pd import second_order_gains
from tarspot.sim.model import G, Vehicle
from tarspot.sim.stability import continuous_poles, spectral_radius


def _consistent_law_symbolic(axis: str):
    """The consistent law written from the notes (3.3), its V4 and the system it controls."""
    p, v, th, q = sp.symbols("p v th q", real=True)
    a, al, k, kk, k3, b1, b2, delta, big, sg = sp.symbols(
        "a al k kk k3 b1 b2 delta Delta sg", positive=True
    )
    t = sp.tan(th)
    c2 = sp.cos(th) ** 2
    d1 = 1 / b1 + al * k
    d2 = al + k
    w = v + al * p
    if axis == "x":
        mu1 = (d1 * p + d2 * v) / a
        a0 = kk * d1 / a + a * b1 * al / b2
        b0 = (d1 + kk * d2) / a + a * b1 / b2
        c0 = d2 + kk
        mu2 = c2 * (a0 * p + b0 * v - c0 * t)
        vdot = -a * t
    else:
        mu1 = -(d1 * p + d2 * v) / a
        a0 = kk * d1 / a + a * b1 * al / b2
        b0 = (d1 + kk * d2) / a + a * b1 / b2
        c0 = d2 + kk
        mu2 = -c2 * (a0 * p + b0 * v + c0 * t)
        vdot = a * t
    z2 = t - mu1
    z3 = q - mu2
    u = (
        sp.diff(mu2, p) * v
        + sp.diff(mu2, v) * vdot
        + sp.diff(mu2, th) * q
        - b2 * z2 / c2
        - k3 * z3
        - big * sg
    )
    V = p**2 / 2 + b1 * w**2 / 2 + b2 * z2**2 / 2 + z3**2 / 2
    f = {p: v, v: vdot, th: q, q: u + delta}
    Vdot = sum(sp.diff(V, s) * rhs for s, rhs in f.items())
    target = -al * p**2 - b1 * k * w**2 - b2 * kk * z2**2 - k3 * z3**2 + z3 * (delta - big * sg)
    syms = dict(p=p, v=v, th=th, q=q, a=a, al=al, k=k, kk=kk, k3=k3, b1=b1, b2=b2, big=big, sg=sg)
    return Vdot, target, u, z3, syms


@pytest.mark.parametrize("axis", ["x", "y"])
def test_consistent_law_vdot_identity_and_code_matches(axis: str) -> None:
    Vdot, target, u, z3, s = _consistent_law_symbolic(axis)
    residual = sp.simplify(sp.expand(Vdot - target))
    assert residual == 0
    # the compiled law is that formula: compare at random points (sg = sign(z3))
    rng = np.random.default_rng(1)
    law = x_consistent if axis == "x" else y_consistent
    fu = sp.lambdify([s[n] for n in ("p", "v", "th", "q", "a", "al", "k", "kk", "k3", "b1", "b2",
                                     "big", "sg")], u)  # fmt: skip
    fz = sp.lambdify([s[n] for n in ("p", "v", "th", "q", "a", "al", "k", "kk", "b1", "b2")], z3)
    for _ in range(20):
        x5, x6, x7, x8 = rng.normal(0, [1.0, 0.5, 0.3, 0.5])
        a, al, k, kk, k3, b1, b2, d = rng.uniform(0.1, 12.0, 8)
        zz = fz(x5, x6, x7, x8, a, al, k, kk, b1, b2)
        expect = fu(x5, x6, x7, x8, a, al, k, kk, k3, b1, b2, d, math.copysign(1.0, zz))
        got, z3_code = law(x5, x6, x7, x8, a, k, kk, k3, al, b1, b2, d, 0, 0.05)
        assert z3_code == pytest.approx(zz, rel=1e-9, abs=1e-9)
        assert got == pytest.approx(expect, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize(
    "kind,variant", [("backstepping", "printed"), ("backstepping", "consistent"), ("pd", "printed")]
)
def test_hover_equilibrium_commands_weight_and_no_torque(kind: str, variant: str) -> None:
    veh = Vehicle()
    ctrl = build_controller(ControllerConfig(kind=kind, variant=variant), veh)
    est = np.zeros(12)
    est[2] = 2.3
    ref = np.zeros(11)
    ref[2] = 2.3
    u = ctrl.compute(0.0, est, ref, 0.01)
    assert u[0] == pytest.approx(veh.mass_kg * G, rel=1e-12)
    assert np.allclose(u[1:], 0.0, atol=1e-12)


def test_table1_y_phi_unstable_at_100hz_regression() -> None:
    g = BacksteppingGains.load("table1")
    assert spectral_radius(g, variant="printed", axis="y") == pytest.approx(1.0088, abs=2e-4)
    assert spectral_radius(g, variant="printed", axis="x") == pytest.approx(0.9983, abs=2e-4)
    with_lag = spectral_radius(g, variant="printed", axis="y", motor_tau_s=0.03, delay_steps=1)
    assert with_lag == pytest.approx(1.074, abs=2e-3)
    # continuous time it is (barely) stable: zeta = 0.016 at 22.47 rad/s
    poles = continuous_poles(g, variant="printed", axis="y")
    assert np.all(poles.real < 0)
    osc = poles[np.argmax(np.abs(poles.imag))]
    assert abs(osc.imag) == pytest.approx(22.47, abs=0.02)
    assert -osc.real / abs(osc) == pytest.approx(0.016, abs=0.001)


def test_fixed_gains_are_stable_with_lag_and_delay() -> None:
    fix = BacksteppingGains.load("table1-beta3fix")
    assert spectral_radius(fix, variant="printed", axis="y") == pytest.approx(0.9990, abs=2e-4)
    ret = BacksteppingGains.load("retuned")
    for variant in ("printed", "consistent"):
        for axis in ("x", "y"):
            r = spectral_radius(ret, variant=variant, axis=axis, motor_tau_s=0.03, delay_steps=1)
            assert r < 0.995
    assert spectral_radius(ret, variant="printed", axis="x") == pytest.approx(0.9894, abs=2e-4)


def test_pd_gains_from_overshoot_and_settling() -> None:
    kp, kd = second_order_gains(0.10, 4.0)
    assert kp == pytest.approx(2.86, abs=0.01)
    assert kd == pytest.approx(2.0, abs=0.01)
    # the resulting loop really overshoots 10 % and settles (2 %) in about 4 s
    t = np.linspace(0, 10, 20001)
    zeta = kd / (2 * math.sqrt(kp))
    wn = math.sqrt(kp)
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    assert y.max() - 1 == pytest.approx(0.10, abs=0.005)


def test_gains_file_errors_name_the_key(tmp_path) -> None:
    from tarspot.errors import InputError

    p = tmp_path / "g.toml"
    p.write_text("k5 = 1.0\nk55 = 2.0\n")
    with pytest.raises(InputError, match="k55"):
        BacksteppingGains.load(p)
    p.write_text("k5 = -1.0\n")
    with pytest.raises(InputError, match="k5"):
        BacksteppingGains.load(p)
    with pytest.raises(InputError, match="not a preset"):
        BacksteppingGains.load("table9")
