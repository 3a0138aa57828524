"""Integral augmentation of a channel (section 4.1 of the paper) and its controllability.

Two modes:

``"paper"``
    Eq (34) literally: ``x_a = [rate, angle, ∫rate, ∫angle]`` with eq (36)'s
    ``A_a = [[A, 0], [I, 0]]``. Since ∫rate and angle obey the same dynamics
    (∫p ≡ φ - φ(0)), the mode ``angle - ∫rate`` is uncontrollable at s = 0 and no
    stabilising Riccati solution exists; :func:`augment` raises naming that mode.
``"integral_error"`` (default)
    ``x_a = [rate, angle - ref, ∫(angle - ref)]``: the well-posed augmentation.
    The paper's four-entry Q maps onto it through ``x4 = T x3`` with
    ``T = [[1,0,0],[0,1,0],[0,1,0],[0,0,1]]`` (∫rate replaced by the angle), so
    ``Q3 = Tᵀ Q4 T``; for a diagonal Q4 that is ``diag(q1, q2 + q3, q4)``.
"""

import numpy as np

from ..errors import DesignError

__all__ = ["PAPER_TO_INTEGRAL_ERROR", "augment", "map_weights", "uncontrollable_modes"]

STATE_NAMES = {
    "paper": ("rate", "angle", "int_rate", "int_angle"),
    "integral_error": ("rate", "angle_err", "int_angle_err"),
}

PAPER_TO_INTEGRAL_ERROR = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def uncontrollable_modes(A, B, *, continuous=True, tol=1e-9):
    """PBH test: unstable or marginal modes (Re λ >= 0, or |λ| >= 1) that B cannot reach.

    Returns
    -------
    list of (complex, ndarray)
        Each eigenvalue with a left vector ``w`` such that ``wᵀ[A - λI, B] = 0``.
    """
    n = A.shape[0]
    out = []
    for lam in np.unique(np.round(np.linalg.eigvals(A), 9)):
        marginal = lam.real >= -tol if continuous else abs(lam) >= 1 - tol
        if not marginal:
            continue
        M = np.hstack([A - lam * np.eye(n), B])
        u, s, _ = np.linalg.svd(M)
        if s[-1] < tol * max(1.0, s[0]):
            w = u[:, -1]
            w = w / w[np.argmax(np.abs(w))]
            out.append((complex(lam), np.real_if_close(w)))
    return out


def _describe(w, names):
    terms = [f"{c:+.3g}*{n}" for c, n in zip(np.real(w), names, strict=True) if abs(c) > 1e-9]
    return " ".join(terms)


def augment(A, B, mode, *, channel="?"):
    """Augmented ``(A_a, B_a, state_names)`` of a channel ``x = [rate, angle]``.

    Raises
    ------
    DesignError
        For ``mode="paper"``, naming the uncontrollable mode of eq (36).
    """
    if mode == "paper":
        n = A.shape[0]
        Aa = np.block([[A, np.zeros((n, n))], [np.eye(n), np.zeros((n, n))]])
        Ba = np.vstack([B, np.zeros_like(B)])
    elif mode == "integral_error":
        Aa = np.array([[A[0, 0], A[0, 1], 0.0], [A[1, 0], A[1, 1], 0.0], [0.0, 1.0, 0.0]])
        Ba = np.vstack([B, [[0.0]]])
    else:
        raise ValueError(f"unknown augmentation {mode!r}")
    names = STATE_NAMES[mode]
    bad = uncontrollable_modes(Aa, Ba)
    if bad:
        lam, w = bad[0]
        raise DesignError(
            f"{channel}: augmentation {mode!r} is not stabilisable: the mode "
            f"{_describe(w, names)} at s = {lam.real:g} is uncontrollable "
            "(∫rate and angle obey the same dynamics, ∫p ≡ φ - φ(0)), so no stabilising "
            "Riccati solution exists. Use augmentation = 'integral_error'."
        )
    return Aa, Ba, names


def map_weights(Q, q_layout, mode):
    """State weight over the augmented state of ``mode`` from Q as written in the spec."""
    if mode == "paper" or q_layout == "integral_error":
        return np.array(Q, dtype=float)
    T = PAPER_TO_INTEGRAL_ERROR
    return T.T @ np.asarray(Q, dtype=float) @ T
