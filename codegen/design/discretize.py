"""Zero-order-hold discretisation of a plant and of its quadratic cost (Van Loan, 1978)."""

import numpy as np
from scipy.linalg import expm

__all__ = ["euler_cost", "van_loan_cost", "zoh"]


def zoh(A, B, Ts):
    """Exact ZOH discretisation: ``Ad = e^{A Ts}``, ``Bd = ∫_0^Ts e^{A t} dt B``."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def van_loan_cost(A, B, Q, W, Ts):
    """Sampled-data equivalent of ``∫ (xᵀQx + vᵀWv) dt`` over one period with v held.

    With ``z = [x; v]``, ``ż = F z``, ``F = [[A, B], [0, 0]]`` and ``Qz = blkdiag(Q, W)``,

    .. math::

        \\exp\\left(\\begin{bmatrix}-F^T & Q_z \\\\ 0 & F\\end{bmatrix} T_s\\right)
        = \\begin{bmatrix}\\cdot & G_{12} \\\\ 0 & Φ\\end{bmatrix},\\quad
        \\int_0^{T_s} e^{F^T t} Q_z e^{F t}\\,dt = Φ^T G_{12}

    which holds ``[[Qd, N], [Nᵀ, Wd]]``; Φ holds ``[Ad, Bd]``. Exact for any Ts.

    Returns
    -------
    Ad, Bd, Qd, N, Wd : ndarray
        Stage cost ``xᵀQd x + 2 xᵀN v + vᵀWd v`` reproduces the continuous integral exactly.
    """
    n, m = B.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    Qz = np.zeros_like(F)
    Qz[:n, :n], Qz[n:, n:] = Q, W
    k = n + m
    M = np.zeros((2 * k, 2 * k))
    M[:k, :k], M[:k, k:], M[k:, k:] = -F.T, Qz, F
    E = expm(M * Ts)
    Phi = E[k:, k:]
    C = Phi.T @ E[:k, k:]
    C = 0.5 * (C + C.T)
    return Phi[:n, :n], Phi[:n, n:], C[:n, :n], C[:n, n:], C[n:, n:]


def euler_cost(Q, W, Ts):
    """First-order approximation ``Qd = Q Ts, N = 0, Wd = W Ts`` (documented as approximate)."""
    return Q * Ts, np.zeros((Q.shape[0], W.shape[0])), W * Ts
