"""Per-channel analysis of a verified design: poles, margins, attenuation, step metrics."""

import math

import numpy as np
from scipy.linalg import sqrtm

__all__ = [
    "analyse",
    "converge_time",
    "frequency_response",
    "gain_margins",
    "hinf_norm",
    "phase_margin",
    "recovery_time",
    "response_metrics",
    "step_metrics",
]


def frequency_response(A, B, C, D, points):
    """``C (sI - A)⁻¹ B + D`` at every complex ``s`` of ``points``: an array ``(len(points), p, m)``."""
    points = np.atleast_1d(np.asarray(points, dtype=complex))
    M = points[:, None, None] * np.eye(A.shape[0]) - A
    return C @ np.linalg.solve(M, np.broadcast_to(B, (len(points), *B.shape))) + D


def _sigma_max(A, B, C, D, s):
    """The largest singular value of the response at each point of ``s``."""
    return np.linalg.svd(frequency_response(A, B, C, D, s), compute_uv=False)[:, 0]


#: the bracket's refinement: points a round, and rounds (the bracket shrinks 16-fold a round)
ZOOM_POINTS, ZOOM_ROUNDS = 33, 8


def _zoom_max(f, lo, hi):
    """Maximise ``f`` (vectorised) on ``[lo, hi]``: a grid of the bracket, narrowed to the two cells
    beside its best point, round after round; returns ``(value, argument)`` of the best point seen."""
    best = (-np.inf, lo)
    for _ in range(ZOOM_ROUNDS):
        ws = np.linspace(lo, hi, ZOOM_POINTS)
        vals = f(ws)
        j = int(np.argmax(vals))
        if vals[j] > best[0]:
            best = (float(vals[j]), float(ws[j]))
        lo, hi = ws[max(j - 1, 0)], ws[min(j + 1, ZOOM_POINTS - 1)]
    return best


def _bisect_roots(f, lo, hi, *, rtol=1e-12):
    """Roots of ``f`` (vectorised), one in each bracket ``[lo[i], hi[i]]`` where it changes sign:
    every bracket halved at once until it is narrower than ``rtol`` of its end."""
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    f_lo = f(lo)
    while np.any(hi - lo > rtol * hi):
        mid = 0.5 * (lo + hi)
        f_mid = f(mid)
        left = np.sign(f_mid) == np.sign(f_lo)
        lo, f_lo = np.where(left, mid, lo), np.where(left, f_mid, f_lo)
        hi = np.where(left, hi, mid)
    return 0.5 * (lo + hi)


def hinf_norm(A, B, C, D=None, *, dt=None, n_grid=1500):
    """H∞ norm of a stable system by a log-frequency sweep, its peak's bracket refined by grids.

    ``dt=None`` means continuous time; otherwise the unit circle up to Nyquist is swept.
    """
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else D
    if dt is None:
        w_hi = 1e3 * max(1.0, np.abs(np.linalg.eigvals(A)).max())
        ws = np.concatenate([[0.0], np.logspace(-4, np.log10(w_hi), n_grid)])

        def point(w):
            return 1j * w
    else:
        ws = np.concatenate([[0.0], np.logspace(-4, np.log10(np.pi / dt), n_grid)])

        def point(w):
            return np.exp(1j * w * dt)

    vals = _sigma_max(A, B, C, D, point(ws))
    i = int(np.argmax(vals))
    lo, hi = ws[max(i - 1, 0)], ws[min(i + 1, len(ws) - 1)]
    if hi > lo:
        peak, w = _zoom_max(lambda w: _sigma_max(A, B, C, D, point(w)), lo, hi)
        return (peak, w) if peak > vals[i] else (vals[i], ws[i])
    return vals[i], ws[i]


def phase_margin(A, B, K, dt, *, n_grid=2000):
    """Phase margin (degrees) of ``L(z) = K (zI - A)⁻¹ B`` broken at the plant input, and its frequency.

    Every gain crossover ``|L(e^{jωT})| = 1`` on ``0 < ω ≤ π/T`` is bracketed on a log grid and
    solved by bisection to 1e-12 of its frequency; the margin at a crossover is ``∠L + 180°`` wrapped to [-180°, 180°),
    and the one of smallest magnitude is returned, as python-control's ``stability_margins``
    chooses. ``(inf, nan)`` when the loop gain never crosses 1.
    """
    D = np.zeros((1, 1))

    def loop(w):
        return frequency_response(A, B, K, D, np.exp(1j * np.atleast_1d(w) * dt))[:, 0, 0]

    ws = np.logspace(-5, np.log10(np.pi / dt), n_grid)
    excess = np.abs(loop(ws)) - 1.0
    cross = np.nonzero(np.sign(excess[:-1]) * np.sign(excess[1:]) < 0)[0]
    if cross.size == 0:
        return float("inf"), float("nan")
    wc = _bisect_roots(lambda w: np.abs(loop(w)) - 1.0, ws[cross], ws[cross + 1])
    pm = np.remainder(np.angle(loop(wc), deg=True), 360.0) - 180.0
    j = int(np.argmin(np.abs(pm)))
    return float(pm[j]), float(wc[j])


def step_metrics(Acl, Ts, *, angle_index=1, t_end=10.0):
    """Unit set-point step on the linear closed loop in error coordinates.

    With ``e = [rate, angle - ref, ∫(angle - ref)]`` and a constant reference, the error
    state obeys ``e_{k+1} = Acl e_k`` from ``e_0 = [0, -1, 0]``; the angle is ``e[1] + 1``.
    Returns rise time (10-90 %), 2 % settling time, overshoot (%) and final error.
    """
    n = round(t_end / Ts)
    e = np.zeros(Acl.shape[0])
    e[angle_index] = -1.0
    y = np.empty(n + 1)
    for k in range(n + 1):
        y[k] = e[angle_index] + 1.0
        e = Acl @ e
    return response_metrics(y, Ts)


def response_metrics(y, Ts):
    """Rise time (10-90 %), 2 % settling time, overshoot (%) and final error of a unit step's
    response ``y`` sampled every ``Ts`` from the step on."""
    n = len(y) - 1
    t = np.arange(n + 1) * Ts
    t10 = t[np.argmax(y >= 0.1)] if np.any(y >= 0.1) else np.inf
    t90 = t[np.argmax(y >= 0.9)] if np.any(y >= 0.9) else np.inf
    outside = np.nonzero(np.abs(y - 1.0) > 0.02)[0]
    settle = t[outside[-1] + 1] if outside.size and outside[-1] + 1 <= n else (0.0 if not outside.size else np.inf)
    return {
        "rise_time": float(t90 - t10),
        "settling_time_2pct": float(settle),
        "overshoot_pct": float(max(0.0, (y.max() - 1.0) * 100.0)),
        "final_error": float(abs(y[-1] - 1.0)),
    }


def _stable_with_gain(A, B, K, k):
    return np.abs(np.linalg.eigvals(A - k * (B @ K))).max() < 1.0


def gain_margins(A, B, K, *, k_max=1e6, rtol=1e-6):
    """Exact gain margins of ``u = -k K x`` (discrete): the range of k around 1 that stays stable.

    Found by bisection on the closed loop's spectral radius rather than from phase
    crossings, which python-control's ``stability_margins`` misses at the Nyquist frequency.

    Returns
    -------
    (k_up, k_down) : float
        Largest and smallest stabilising factors (``inf`` / ``0`` if unbounded).
    """

    def edge(lo, hi, ok_at_lo):
        while hi / lo - 1 > rtol:
            mid = np.sqrt(lo * hi)
            if _stable_with_gain(A, B, K, mid) == ok_at_lo:
                lo = mid
            else:
                hi = mid
        return lo if ok_at_lo else hi

    k = 2.0
    while _stable_with_gain(A, B, K, k) and k < k_max:
        k *= 2.0
    up = float("inf") if k >= k_max else edge(k / 2.0, k, True)
    k = 0.5
    while _stable_with_gain(A, B, K, k) and k > 1 / k_max:
        k /= 2.0
    down = 0.0 if k <= 1 / k_max else edge(k, 2.0 * k, False)
    return up, down


def _margins(A, B, K, dt):
    """Margins of ``L = K (zI - A)⁻¹ B`` broken at the plant input (negative feedback).

    The integral-augmented plant is conditionally stable, so there are two gain margins:
    how far the loop gain may rise (``gm_up_db``) and fall (``gm_down_db``, <= 0 dB).
    """
    up, down = gain_margins(A, B, K)
    pm, wgc = phase_margin(A, B, K, dt)
    return {
        "gm_up_db": float(20 * np.log10(up)) if np.isfinite(up) else float("inf"),
        "gm_down_db": float(20 * np.log10(down)) if down > 0 else float("-inf"),
        "phase_margin_deg": float(pm),
        "w_gain_crossover": float(wgc),
    }


def _perf_output(Q, R, K):
    Qh = np.real(sqrtm(0.5 * (Q + Q.T)))
    return np.vstack([Qh, -np.sqrt(R) * K])


def analyse(cd):
    """Closed-loop poles, margins at the plant input, attenuation and step metrics."""
    p = cd.problem
    K, Kd = cd.game.K, cd.game.Kd
    Acl = cd.A - cd.Bu @ K
    Awc = Acl + cd.Bd @ Kd
    z = np.linalg.eigvals(Acl)
    out = {
        "poles_z": z,
        "poles_s": np.log(z.astype(complex)) / cd.Ts,
        "poles_worst_case_z": np.linalg.eigvals(Awc),
        "margins": _margins(cd.A, cd.Bu, K, cd.Ts),
        "margins_lqr": _margins(cd.A, cd.Bu, cd.K_lqr, cd.Ts),
        "step": step_metrics(Acl, cd.Ts),
        "step_lqr": step_metrics(cd.A - cd.Bu @ cd.K_lqr, cd.Ts),
    }
    # L2 gain from d (N·m) to z = [Q^½ x; R^½ u]: the game guarantees <= γ = √Rd (continuous).
    gamma = float(np.sqrt(p.Rd))
    c = cd.continuous
    att_c = None
    if c.ok:
        att_c = hinf_norm(p.A - p.Bu @ c.K, p.Bd, _perf_output(p.Q, p.R, c.K))[0]
    att_d = hinf_norm(Acl, cd.Bd, _perf_output(p.Q, p.R, K), dt=cd.Ts)[0]
    out["attenuation"] = {"gamma": gamma, "continuous": att_c, "discrete": float(att_d)}
    return out


def converge_time(t, y_deg, band):
    """First time after which |y| stays within ``band`` degrees to the end."""
    outside = np.nonzero(np.abs(y_deg) > band)[0]
    if outside.size == 0:
        return 0.0
    return float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else math.inf


def recovery_time(t, e_deg, t0, band, hold=2.0):
    """Time after ``t0`` until |e| stays within ``band`` degrees for ``hold`` s (inf: never)."""
    t, e = np.asarray(t, dtype=float), np.asarray(e_deg, dtype=float)
    end = np.searchsorted(t, t + hold, side="right")  # each window [t_j, t_j + hold], its end exclusive
    bad = np.concatenate(([0], np.cumsum(np.abs(e) > band)))
    ok = (bad[end] == bad[np.arange(len(t))]) & (t + hold <= t[-1]) & (t >= t0)
    first = np.flatnonzero(ok)
    return float(t[first[0]] - t0) if first.size else math.inf
