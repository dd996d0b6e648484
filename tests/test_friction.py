"""LuGre friction against its closed forms (docs/models.md, the plant)."""
import math

import numpy as np
import pytest

from fmus.models.friction import LuGre, LuGreParams, phi1, phi2

P = LuGreParams()
F = LuGre(P)  # the law the plant integrates with


def g(v: float) -> float:
    """The Stribeck curve, written out here (independently of the product's code)."""
    return 0.088 + (0.11 - 0.088) * math.exp(-((v / 0.056) ** 2))


def rate(v: float) -> float:
    return 86.4 * abs(v) / g(v)


def test_phi_functions_match_their_definitions():
    # series branch and closed-form branch agree with the definitions (relative 1e-12)
    for x in [0.0, 1e-8, 1e-5, 9e-5, 1e-4, 5e-3, 9.9e-3, 1e-2, 0.3, 1.0, 50.0, 1e4]:
        if x == 0.0:
            assert phi1(x) == 1.0 and phi2(x) == 0.5
            continue
        e1 = float(-np.expm1(-np.longdouble(x)) / np.longdouble(x))
        e2 = float((np.longdouble(x) + np.expm1(-np.longdouble(x))) / np.longdouble(x) ** 2)
        assert phi1(x) == pytest.approx(e1, rel=1e-12)
        assert phi2(x) == pytest.approx(e2, rel=1e-12)


@pytest.mark.parametrize("v", [s * m for m in np.logspace(-4, 1, 11) for s in (1.0, -1.0)])
def test_steady_state_friction(v):
    # after settling, T_f = g(v) sgn(v) + sigma_2 v (relative 1e-9); one exact step of
    # 1e4 time constants settles z to machine precision at any speed
    z = 0.0
    for _ in range(3):
        z, _ = F.z_step(z, v, 1e4 / rate(v))
    expected = math.copysign(g(v), v) + 0.01 * v
    assert F.torque(z, v) == pytest.approx(expected, rel=1e-9)
    assert F.steady_state(v) == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize("v", [0.01, 0.056, -0.3, 2.0, -10.0])
@pytest.mark.parametrize("h", [1e-6, 1e-4, 1e-3, 0.05, 3.0])
def test_constant_velocity_closed_form_at_any_step(v, h):
    # z(t) = z_ss + (z0 - z_ss) exp(-a t) with z_ss = g sgn(v) / sigma_0; the step is
    # exact, so any step size reproduces it (relative 1e-12 over 20 steps)
    a = rate(v)
    z_ss = math.copysign(g(v), v) / 86.4
    z0 = -0.9 * math.copysign(0.11, v) / 86.4
    z = z0
    for k in range(1, 21):
        z, z_mean = F.z_step(z, v, h)
        t = k * h
        exact = z_ss + (z0 - z_ss) * math.exp(-a * t)
        assert z == pytest.approx(exact, rel=1e-12, abs=1e-18)
        # mean over the last step: integral of the closed form divided by h
        t0 = t - h
        mean = z_ss + (z0 - z_ss) * (math.exp(-a * t0) - math.exp(-a * t)) / (a * h)
        assert z_mean == pytest.approx(mean, rel=1e-10, abs=1e-18)
        # T_f(t) from the closed form: sigma_0 z + sigma_1 z' + sigma_2 v
        z_dot = -a * (z0 - z_ss) * math.exp(-a * t)
        T_f = 86.4 * exact + 4.7 * z_dot + 0.01 * v
        assert F.torque(z, v) == pytest.approx(T_f, rel=1e-9, abs=1e-13)


def test_zero_velocity_keeps_the_bristle_state():
    z, z_mean = F.z_step(1e-3, 0.0, 10.0)
    assert z == 1e-3 and z_mean == 1e-3


@pytest.mark.parametrize("X", [1e-4, 5e-4, 1e-3, 3e-3])
def test_presliding_loop_peak(X):
    # x = X sin(w t) with X w << q_dot_s: g ~ T_s and z follows dz/dx = 1 - sigma_0/T_s
    # sgn(x') z, whose symmetric loop peaks at sigma_0 z = T_s tanh(sigma_0 X / T_s).
    # From z = 0 the loop converges by exp(-2 sigma_0 X / T_s) per half cycle, so run
    # enough cycles for 1e-6, then check the last cycle's friction peak to 1e-3 relative.
    w = 2 * math.pi * 0.1  # X w <= 1.9e-3 rad/s, (X w / q_dot_s)^2 (T_s-T_c)/T_s < 3e-4
    k = P.sigma_0 * X / P.T_s
    cycles = math.ceil(14.0 / (4 * k)) + 1
    n = 4000
    h = (2 * math.pi / w) / n
    z, x_prev = 0.0, 0.0
    peak = 0.0
    for i in range(1, cycles * n + 1):
        x = X * math.sin(w * i * h)
        v = (x - x_prev) / h  # mean velocity over the step: the displacement is exact
        z, _ = F.z_step(z, v, h)
        x_prev = x
        if i > (cycles - 1) * n:
            v_now = X * w * math.cos(w * i * h)
            peak = max(peak, F.torque(z, v_now))
    expected = P.T_s * math.tanh(P.sigma_0 * X / P.T_s)
    assert peak == pytest.approx(expected, rel=1e-3)


def test_bristle_state_stays_inside_its_bound_under_random_velocity():
    rng = np.random.default_rng(1)
    bound = P.T_s / P.sigma_0
    z = 0.99 * bound
    for v, h in zip(rng.normal(0, 0.5, 50000), rng.uniform(1e-5, 1e-2, 50000)):
        z, z_mean = F.z_step(z, float(v), float(h))
        assert abs(z) <= bound and abs(z_mean) <= bound


def test_stribeck_curve_limits():
    assert F.g(0.0) == P.T_s
    assert F.g(100.0) == pytest.approx(P.T_c, rel=1e-15)
    for v in np.linspace(-0.3, 0.3, 61):
        assert F.g(v) == pytest.approx(g(v), rel=1e-15)
        assert F.h(v) == pytest.approx(abs(v) / g(v), rel=1e-15)


def test_the_steady_state_map_has_exactly_the_steady_state_parameters():
    # STEADY_STATE names what a velocity sweep can show: the steady-state friction changes
    # with each of them and with none of DYNAMIC (the identification splits its fits so)
    from fmus.models.friction import DYNAMIC, STEADY_STATE, LuGre
    from orchestrator.identify import static

    assert set(STEADY_STATE) | set(DYNAMIC) == set(LuGreParams.flat_params()) and not set(STEADY_STATE) & set(DYNAMIC)
    assert static.ORDER == STEADY_STATE and static.NAMES[:-1] == STEADY_STATE
    speeds = (-0.5, -0.03, 0.01, 0.056, 0.2, 1.5)
    base = [F.steady_state(v) for v in speeds]
    for name in P.flat_params():
        changed = LuGre(P.replace(**{name: (0.9 if name == "T_c" else 1.1) * getattr(P, name)}))
        moved = any(changed.steady_state(v) != b for v, b in zip(speeds, base))
        assert moved == (name in STEADY_STATE), name
        numpy_map = static.static_map(np.array(speeds), **{k: getattr(changed.params, k) for k in STEADY_STATE})
        np.testing.assert_allclose(numpy_map, [changed.steady_state(v) for v in speeds], rtol=1e-14)
