"""Game and LQR Riccati solutions against known answers and independent methods."""

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm, solve_discrete_are

from codegen.design import ChannelProblem
from codegen.design.discretize import van_loan_cost, zoh
from codegen.design.game import (
    solve_continuous_game,
    solve_continuous_lqr,
    solve_discrete_game,
    solve_discrete_lqr,
)


def value_iteration(A, B, Q, W, N, iters=200000, tol=1e-13):
    """Independent method: iterate the Riccati difference equation from P = 0."""
    P = np.zeros_like(Q)
    for _ in range(iters):
        G = W + B.T @ P @ B
        Pn = A.T @ P @ A + Q - (A.T @ P @ B + N) @ np.linalg.solve(G, B.T @ P @ A + N.T)
        if np.linalg.norm(Pn - P) <= tol * max(1.0, np.linalg.norm(Pn)):
            return Pn
        P = Pn
    raise AssertionError("value iteration did not converge")


def test_matlab_idare_documented_example():
    A = np.array([[-0.9, -0.3], [0.7, 0.1]])
    B = np.array([[1.0], [1.0]])
    X, _ = solve_discrete_lqr(A, B, np.diag([1.0, 3.0]), 0.1)
    np.testing.assert_allclose(X, [[4.7687, 0.9438], [0.9438, 3.2369]], atol=1e-4)


@pytest.mark.parametrize(
    "a, b, bd, q, r, rd",
    [
        (0.0, 1.0, 1.0, 1.0, 1.0, 2.0),
        (1.5, 2.0, 0.5, 3.0, 0.7, 1.1),
        (-2.0, 1.0, 3.0, 0.5, 1.0, 40.0),
    ],
)
def test_scalar_continuous_game_closed_form(a, b, bd, q, r, rd):
    sigma = b * b / r - bd * bd / rd
    p = (a + np.sqrt(a * a + q * sigma)) / sigma
    g = solve_continuous_game(np.array([[a]]), np.array([[b]]), np.array([[bd]]), np.array([[q]]), r, rd)
    assert g.ok
    assert g.P[0, 0] == pytest.approx(p, rel=1e-10)
    assert g.K[0, 0] == pytest.approx(b * p / r, rel=1e-10)
    assert g.Kd[0, 0] == pytest.approx(bd * p / rd, rel=1e-10)


@pytest.mark.parametrize(
    "a, b, bd, q, r, rd",
    [
        (0.9, 1.0, 1.0, 1.0, 1.0, 4.0),
        (1.2, 0.5, 0.3, 2.0, 0.4, 3.0),
        (1.0, 0.01, 0.01, 1e-3, 1.0, 5.0),
    ],
)
def test_scalar_discrete_game_closed_form(a, b, bd, q, r, rd):
    """P = q + a² P / (1 + σP), σ = b²/r - bd²/rd (matrix inversion lemma)."""
    sigma = b * b / r - bd * bd / rd
    c1 = 1 - q * sigma - a * a
    p = (-c1 + np.sqrt(c1 * c1 + 4 * sigma * q)) / (2 * sigma)
    g = solve_discrete_game(np.array([[a]]), np.array([[b]]), np.array([[bd]]), np.array([[q]]), np.diag([r, -rd]))
    assert g.ok
    assert g.P[0, 0] == pytest.approx(p, rel=1e-9)


def test_matched_continuous_game_is_lqr_with_effective_r():
    """With B_d = B_u the game Riccati equation is the LQR one with 1/R_eff = 1/R - 1/R_d."""
    A = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    B = np.array([[35.0], [0], [0]])
    Q = np.diag([0.05, 2.0, 8.0])
    for R, Rd in [(1.0, 3.0), (0.5, 0.6), (2.0, 100.0)]:
        g = solve_continuous_game(A, B, B, Q, R, Rd)
        P, _ = solve_continuous_lqr(A, B, Q, 1 / (1 / R - 1 / Rd))
        assert g.ok
        np.testing.assert_allclose(g.P, P, rtol=1e-9)


def test_continuous_game_without_saddle_point_fails_checks():
    A = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    B = np.array([[35.0], [0], [0]])
    g = solve_continuous_game(A, B, B, np.diag([0.05, 2.0, 8.0]), 1.0, 0.9)  # Rd < R
    assert not g.ok


def _table():
    """Discrete sampled-data games of the three default channels at several (Ts, Rd)."""
    from codegen.spec import load_spec

    from conftest import CONFIGS

    spec = load_spec(CONFIGS / "default.toml")
    cases = []
    for ch in ("roll", "pitch", "yaw"):
        prob = ChannelProblem.from_spec(spec, ch)
        for Ts, Rd in [(0.004, 3.0), (0.01, 2.0), (0.002, 1.5), (0.02, 10.0)]:
            cases.append((ch, prob, Ts, Rd))
    return cases


@pytest.mark.parametrize("ch, prob, Ts, Rd", _table(), ids=lambda v: str(v) if isinstance(v, (str, float)) else "")
def test_discrete_game_agrees_with_value_iteration(ch, prob, Ts, Rd):
    A, Bu, Bd, Q, W, N = prob.discrete(Ts, "zoh_exact", Rd=Rd)
    g = solve_discrete_game(A, Bu, Bd, Q, W, N)
    assert g.ok, [c.name for c in g.failed]
    P = value_iteration(A, np.hstack([Bu, Bd]), Q, W, N)
    np.testing.assert_allclose(g.P, P, rtol=1e-6)


def test_discrete_game_in_basar_form_without_cross_term():
    """Başar-Bernhard form P = Q + AᵀP(I + (BuR⁻¹Buᵀ - BdRd⁻¹Bdᵀ)P)⁻¹A, independent of scipy."""
    A, B = zoh(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[35.0], [0], [0]]), 0.004)
    Q = np.diag([0.05, 2.0, 8.0]) * 0.004
    R, Rd = 0.004, 0.012
    g = solve_discrete_game(A, B, B, Q, np.diag([R, -Rd]))
    S = B @ B.T * (1 / R - 1 / Rd)
    rhs = Q + A.T @ g.P @ np.linalg.solve(np.eye(3) + S @ g.P, A)
    np.testing.assert_allclose(g.P, rhs, rtol=1e-9)


def test_large_rd_recovers_lqr(default_spec):
    prob = ChannelProblem.from_spec(default_spec, "roll")
    A, Bu, Bd, Q, W, N = prob.discrete(0.004, "zoh_exact", Rd=1e12)
    g = solve_discrete_game(A, Bu, Bd, Q, W, N)
    _, K = solve_discrete_lqr(A, Bu, Q, W[:1, :1], N[:, :1])
    np.testing.assert_allclose(g.K, K, rtol=1e-8)
    assert np.abs(g.Kd).max() < 1e-9
    gc = solve_continuous_game(prob.A, prob.Bu, prob.Bd, prob.Q, prob.R, 1e12)
    _, Kc = solve_continuous_lqr(prob.A, prob.Bu, prob.Q, prob.R)
    np.testing.assert_allclose(gc.K, Kc, rtol=1e-8)


def test_scipy_returns_silently_where_no_saddle_point_exists(paper_spec):
    """The pitfall the checks exist for: scipy solves paper pitch at 250 Hz without raising."""
    prob = ChannelProblem.from_spec(paper_spec, "pitch")
    A, Bu, Bd, Q, W, N = prob.discrete(0.004, "zoh_exact")
    P = solve_discrete_are(A, np.hstack([Bu, Bd]), Q, W, s=N)  # no exception
    assert np.all(np.isfinite(P))
    g = solve_discrete_game(A, Bu, Bd, Q, W, N)
    assert not g.ok
    assert "saddle" in [c.name for c in g.failed]


def test_zoh_double_integrator_closed_form():
    k, Ts = 35.0, 0.01
    Ad, Bd = zoh(np.array([[0.0, 0], [1, 0]]), np.array([[k], [0]]), Ts)
    np.testing.assert_allclose(Ad, [[1, 0], [Ts, 1]], atol=1e-15)
    np.testing.assert_allclose(Bd, [[k * Ts], [k * Ts**2 / 2]], rtol=1e-12)


def test_van_loan_against_quadrature():
    A = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    B = np.array([[35.0, 35.0], [0, 0], [0, 0]])
    Q, W, Ts = np.diag([0.05, 2.0, 8.0]), np.diag([1.0, -3.0]), 0.05
    _, _, Qd, N, Wd = van_loan_cost(A, B, Q, W, Ts)
    F = np.block([[A, B], [np.zeros((2, 5))]])
    Qz = np.block([[Q, np.zeros((3, 2))], [np.zeros((2, 3)), W]])
    C, _ = quad_vec(lambda t: expm(F.T * t) @ Qz @ expm(F * t), 0, Ts, epsabs=1e-14, epsrel=1e-12)
    np.testing.assert_allclose(Qd, C[:3, :3], rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(N, C[:3, 3:], rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(Wd, C[3:, 3:], rtol=1e-9, atol=1e-14)


def test_sampled_data_design_converges_to_continuous(default_spec):
    """As Ts → 0 the Van Loan discrete game tends to the continuous one: K at O(Ts), P at O(Ts²)."""
    prob = ChannelProblem.from_spec(default_spec, "roll")
    gc = solve_continuous_game(prob.A, prob.Bu, prob.Bd, prob.Q, prob.R, prob.Rd)
    ek, ep = [], []
    for Ts in (4e-3, 1e-3, 2.5e-4):
        g = prob.solve(Ts, "zoh_exact")
        ek.append(np.linalg.norm(g.K - gc.K) / np.linalg.norm(gc.K))
        ep.append(np.linalg.norm(g.P - gc.P) / np.linalg.norm(gc.P))
    for i in (1, 2):
        assert ek[i] / ek[i - 1] == pytest.approx(1 / 4, rel=0.05)
        assert ep[i] / ep[i - 1] == pytest.approx(1 / 16, rel=0.05)
    assert ek[2] < 2e-3 and ep[2] < 1e-6
