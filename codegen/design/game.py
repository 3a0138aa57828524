"""Zero-sum LQ differential game (section 4.2) and LQR, continuous and discrete, with checks.

The controller minimises and the disturbance maximises

.. math::

    J = \\int_0^\\infty x^T Q x + u^T R u - d^T R_d d \\; dt      \\qquad (38)

Steady state of eqs (41)-(44): the paper writes two coupled Riccati equations for
``P_a`` and ``P_ad``; for the zero-sum game with this cost they have the same solution
``P`` of the single game Riccati equation

.. math::

    A^T P + P A + Q - P (B_u R^{-1} B_u^T - B_d R_d^{-1} B_d^T) P = 0,

so ``K = R^{-1} B_u^T P`` (eq 41) and ``K_d = R_d^{-1} B_d^T P`` (eq 42, whose
``P_{a_d}`` is the same P). Eq (43) also prints ``+P S_d P``, where the game has ``-``.

In discrete time the stage cost is ``xᵀQx + 2xᵀN v + vᵀW v`` over ``v = [u; d]`` with
``W = [[W_uu, W_ud], [W_du, W_dd]]`` and ``W_dd`` negative definite. scipy's
``solve_discrete_are`` accepts this indefinite weight but returns an answer even where the
game has no saddle point, so every solution here is checked; nothing is assumed.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import LinAlgError, solve_continuous_are, solve_discrete_are

__all__ = [
    "Check",
    "GameSolution",
    "solve_continuous_game",
    "solve_continuous_lqr",
    "solve_discrete_game",
    "solve_discrete_lqr",
]

RESIDUAL_TOL = 1e-8
EIG_TOL = 1e-10


@dataclass(frozen=True)
class Check:
    """One verified condition: its value, whether it holds, and what it means."""

    name: str
    value: float
    ok: bool
    meaning: str

    def as_dict(self):
        return {"value": self.value, "ok": self.ok, "meaning": self.meaning}


@dataclass
class GameSolution:
    """Riccati solution, gains and the checks that establish it.

    ``u = -K x`` and the worst-case disturbance ``d* = Kd x``. ``K`` and ``Kd`` are
    ``None`` when no Riccati solution could be computed at all.
    """

    P: np.ndarray | None
    K: np.ndarray | None
    Kd: np.ndarray | None
    checks: list = field(default_factory=list)

    @property
    def ok(self):
        return all(c.ok for c in self.checks)

    @property
    def failed(self):
        return [c for c in self.checks if not c.ok]


def _rel_residual(res, P, scale):
    return float(np.linalg.norm(res) / max(1.0, np.linalg.norm(P), scale))


def _psd_checks(P):
    """P positive semidefinite. Its symmetry is not a check here: SciPy's Riccati solvers refuse
    (LinAlgError, reported as ``riccati_solution``) a stable subspace whose ``U₀₀ᴴU₁₀`` is not
    symmetric, and return the symmetric part of what they solved, so a measure of ‖P - Pᵀ‖ on
    their output could not fail; the residual, measured on that output, is the check of it."""
    lam = float(np.linalg.eigvalsh(P).min())
    tol = EIG_TOL * max(1.0, np.linalg.norm(P))
    return [Check("P_psd", lam, lam >= -tol, "smallest eigenvalue of P (>= 0)")]


def _failed_solution(name, err):
    return GameSolution(None, None, None, [Check(name, float("nan"), False, f"no solution: {err}")])


def solve_continuous_game(A, Bu, Bd, Q, R, Rd):
    """Stabilising solution of the continuous game Riccati equation, verified.

    Checks: relative residual, P PSD, ``A - Bu K`` Hurwitz (controller alone)
    and ``A - Bu K + Bd Kd`` Hurwitz (against the worst-case disturbance).
    """
    R, Rd = np.atleast_2d(R), np.atleast_2d(Rd)
    B = np.hstack([Bu, Bd])
    W = np.block([[R, np.zeros((R.shape[0], Rd.shape[0]))], [np.zeros((Rd.shape[0], R.shape[0])), -Rd]])
    try:
        P = solve_continuous_are(A, B, Q, W)
    except (LinAlgError, ValueError) as e:
        return _failed_solution("riccati_solution", e)
    K = np.linalg.solve(R, Bu.T @ P)
    Kd = np.linalg.solve(Rd, Bd.T @ P)
    S = Bu @ np.linalg.solve(R, Bu.T) - Bd @ np.linalg.solve(Rd, Bd.T)
    res = A.T @ P + P @ A + Q - P @ S @ P
    wc = float(np.linalg.eigvals(A - Bu @ K + Bd @ Kd).real.max())
    ca = float(np.linalg.eigvals(A - Bu @ K).real.max())
    checks = [
        Check(
            "riccati_residual",
            r := _rel_residual(res, P, np.linalg.norm(Q)),
            r < RESIDUAL_TOL,
            "relative residual",
        ),
        *_psd_checks(P),
        Check("worst_case_stable", wc, wc < 0, "max Re λ(A - Bu K + Bd Kd) (< 0)"),
        Check("controller_stable", ca, ca < 0, "max Re λ(A - Bu K) (< 0)"),
    ]
    return GameSolution(P, K, Kd, checks)


def solve_discrete_game(A, Bu, Bd, Q, W, N=None):
    """Stabilising solution of the discrete game Riccati equation, verified.

    .. math::

        P = A^T P A + Q - (A^T P B + N)(W + B^T P B)^{-1}(B^T P A + N^T),\\quad B = [B_u\\ B_d]

    and ``[K; -Kd] = (W + BᵀPB)⁻¹(BᵀPA + Nᵀ)``.

    Checks: residual; P PSD; ``W_uu + B_uᵀPB_u ≻ 0`` (the controller's
    minimum exists); ``-(W_dd + B_dᵀPB_d) ≻ 0`` (the discrete saddle condition
    ``R_d - B_dᵀPB_d ≻ 0`` with the sampled-data weights); spectral radius of
    ``A - Bu K + Bd Kd`` and of ``A - Bu K`` below 1.
    """
    m = Bu.shape[1]
    B = np.hstack([Bu, Bd])
    N = np.zeros((A.shape[0], B.shape[1])) if N is None else N
    try:
        P = solve_discrete_are(A, B, Q, W, s=N)
    except (LinAlgError, ValueError) as e:
        return _failed_solution("riccati_solution", e)
    G = W + B.T @ P @ B
    try:
        F = np.linalg.solve(G, B.T @ P @ A + N.T)
    except LinAlgError as e:
        return _failed_solution("riccati_solution", e)
    K, Kd = F[:m], -F[m:]
    res = A.T @ P @ A - P + Q - (A.T @ P @ B + N) @ F
    Guu = G[:m, :m]
    Gdd = G[m:, m:]
    wc = float(np.abs(np.linalg.eigvals(A - Bu @ K + Bd @ Kd)).max())
    ca = float(np.abs(np.linalg.eigvals(A - Bu @ K)).max())
    cu = float(np.linalg.eigvalsh(Guu).min())
    sd = float(np.linalg.eigvalsh(-Gdd).min())
    checks = [
        Check(
            "riccati_residual",
            r := _rel_residual(res, P, np.linalg.norm(Q)),
            r < RESIDUAL_TOL,
            "relative residual",
        ),
        *_psd_checks(P),
        Check("control_convex", cu, cu > 0, "min eig(W_uu + B_uᵀ P B_u) (> 0)"),
        Check("saddle", sd, sd > 0, "min eig(-(W_dd + B_dᵀ P B_d)) = R_d - B_dᵀPB_d (> 0)"),
        Check("worst_case_stable", wc, wc < 1, "spectral radius of A - Bu K + Bd Kd (< 1)"),
        Check("controller_stable", ca, ca < 1, "spectral radius of A - Bu K (< 1)"),
    ]
    return GameSolution(P, K, Kd, checks)


def solve_continuous_lqr(A, B, Q, R):
    """Continuous LQR: ``(P, K)`` with ``K = R⁻¹BᵀP``."""
    P = solve_continuous_are(A, B, Q, np.atleast_2d(R))
    return P, np.linalg.solve(np.atleast_2d(R), B.T @ P)


def solve_discrete_lqr(A, B, Q, R, N=None):
    """Discrete LQR with cross term: ``(P, K)`` with ``K = (R + BᵀPB)⁻¹(BᵀPA + Nᵀ)``."""
    R = np.atleast_2d(R)
    N = np.zeros((A.shape[0], B.shape[1])) if N is None else N
    P = solve_discrete_are(A, B, Q, R, s=N)
    return P, np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + N.T)
