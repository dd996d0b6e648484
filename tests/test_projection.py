"""The forgetting RLS that takes the friction regressors out of the network's target."""
import numpy as np
import pytest

from fmus.models.errors import InputError, StateError
from fmus.models.projection import ForgettingRls


def batch_fit(Phi, d, lam, p0):
    """theta minimizing sum_k lam^(n-k) (d_k - theta^T phi_k)^2 + lam^n |theta|^2 / p0,
    by the normal equations (an independent closed form of what RLS computes)."""
    n = len(d)
    w = lam ** np.arange(n - 1, -1, -1)
    A = (Phi * w[:, None]).T @ Phi + lam**n * np.eye(Phi.shape[1]) / p0
    return np.linalg.solve(A, (Phi * w[:, None]).T @ d)


@pytest.mark.parametrize("lam", [1.0, 0.999, 0.99])
def test_rls_equals_the_weighted_least_squares_solution(lam):
    rng = np.random.default_rng(4)
    Phi = rng.normal(0, 0.05, (600, 3))
    d = Phi @ np.array([0.3, -1.2, 0.05]) + rng.normal(0, 1e-3, 600) + 0.01 * np.sin(np.arange(600) / 9)
    rls = ForgettingRls(3, lam, p0=1e4, p_max=1e30)
    for k in range(len(d)):
        rls.update(Phi[k], d[k])
    np.testing.assert_allclose(rls.theta, batch_fit(Phi, d, lam, 1e4), rtol=1e-9, atol=1e-12)


def test_the_residual_is_orthogonal_to_the_regressors_at_the_fit():
    # what the network is trained on: d minus the fit; at the least-squares solution it is
    # uncorrelated with every regressor (up to the vanishing regularization)
    rng = np.random.default_rng(5)
    t = np.arange(5000) * 1e-3
    Phi = np.column_stack([np.sin(3 * t), np.cos(3 * t) * np.sign(np.sin(t)), 0.1 * np.cos(7 * t)])
    d = Phi @ np.array([0.02, -0.01, 0.3]) + 0.01 * np.sin(11 * t) ** 3 + rng.normal(0, 1e-3, t.size)
    rls = ForgettingRls(3, 1.0, p0=1e6)
    for k in range(t.size):
        rls.update(Phi[k], d[k])
    residual = d - Phi @ rls.theta
    assert np.max(np.abs(Phi.T @ residual)) < 1e-6 * np.sqrt(np.sum(Phi**2) * np.sum(residual**2))
    assert np.std(residual) > 0.5 * np.std(0.01 * np.sin(11 * t) ** 3)  # what the regressors cannot explain stays


def test_zero_regressors_leave_the_target_unchanged():
    rls = ForgettingRls(3, 0.999, p0=1e4)
    for k in range(1000):
        assert rls.update(np.zeros(3), 0.01 * k) == 0.01 * k
    assert np.all(rls.theta == 0.0)
    assert np.trace(rls.P) <= 3 * rls.p_max * (1 + 1e-12)  # no covariance wind-up


def test_state_round_trip_and_bad_values():
    rls = ForgettingRls(3, 0.99, p0=10.0)
    rng = np.random.default_rng(6)
    for _ in range(50):
        rls.update(rng.normal(size=3), rng.normal())
    other = ForgettingRls(3, 0.99, p0=10.0)
    other.load_state(rls.state())
    phi, d = rng.normal(size=3), rng.normal()
    assert other.update(phi, d) == rls.update(phi, d)
    np.testing.assert_array_equal(other.P, rls.P)
    with pytest.raises(InputError, match="forgetting"):
        ForgettingRls(3, 1.5, p0=1.0)
    with pytest.raises(InputError, match="not finite"):
        rls.update(phi, float("nan"))


def test_regressors_as_any_sequence_and_of_the_wrong_length():
    # the estimator passes a numpy slice; a list or a tuple is the same fit, to the bit
    rng = np.random.default_rng(8)
    a, b, c = (ForgettingRls(3, 0.999, p0=1e3) for _ in range(3))
    for _ in range(200):
        phi, d = rng.normal(size=3), rng.normal()
        assert a.update(phi, d) == b.update(list(phi), d) == c.update(tuple(float(x) for x in phi), d)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.P, c.P)
    with pytest.raises(InputError, match="RLS regressor has 2 values; this fit has 3"):
        a.update([0.1, 0.2], 0.0)


def test_a_state_of_another_size_is_refused():
    rls = ForgettingRls(3, 0.99, p0=10.0)
    two = ForgettingRls(2, 0.99, p0=10.0).state()
    with pytest.raises(StateError, match="2 parameters and a 2-row covariance; this one has 3 and 3 x 3"):
        rls.load_state(two)
    for part, cut in (("P", lambda s: s["P"][1].pop()), ("theta", lambda s: s["theta"].pop())):
        bad = rls.state()
        cut(bad)  # a ragged covariance; a parameter missing
        with pytest.raises(StateError, match="this one has 3 and 3 x 3"):
            rls.load_state(bad)



@pytest.mark.parametrize("scale", [1.0, 1e-3])  # 1e-3: regressors too weak, the wind-up clamp acts
def test_the_written_out_update_for_three_regressors_is_the_loops_bit_for_bit(scale):
    rng = np.random.default_rng(5)
    a, b = ForgettingRls(3, 0.99, 10.0, 20.0), ForgettingRls(3, 0.99, 10.0, 20.0)
    clamped = 0
    for _ in range(2000):
        phi, d = rng.standard_normal(3) * scale, float(rng.standard_normal())
        assert a.update(phi, d) == b._update_loops(phi.tolist(), d)
        clamped += abs(np.trace(a.P) - 3 * 20.0) < 1e-9
    assert a.state() == b.state()
    assert (clamped > 1000) == (scale < 1.0)
    assert b.state()["theta"] != ForgettingRls(3, 0.99, 10.0).state()["theta"]
