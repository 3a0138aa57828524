"""The loop that flies, linearised at level: the design's gains through the rotors' lag, with and
without the estimator between the sensors and the control law.

The design (:mod:`.channels`) solves the paper's per-channel game, in which the demanded moment
acts at once. The rig's moments follow the rotors, a first-order lag of the spec's
``rotor.time_constant``, and the control law sees the estimator's state, not the truth. This module
closes the generated core's loop around that plant, period by period as the core runs it:

1. the estimator predicts with the previous period's moments and fuses this period's sample
   (:func:`~codegen.estimator.ekf.steady_state`'s gain: the EKF at level converges to it);
2. the control law ``u = -(K_rate x̂_rate + K_angle (x̂_angle - ref) + K_int ∫)``, its integrator
   advanced by ``Ts (x̂_angle - ref)`` after it (:class:`~codegen.fixedpoint.reference_core`);
3. the moment ``u`` held over the period through the lag ``ṁ = (u - m)/τ`` (exact ZOH).

Two loops are analysed: the full state through the lag (the estimator replaced by the truth), and
the estimator in the loop (LQG). Each gives the step metrics of a unit set-point on one channel
and the margins at that channel's plant input with the other channels' loops closed. Saturation,
the mixer and the rig's nonlinear coupling are not in them: they hold for steps small enough to
leave the rotors in their range.
"""

import numpy as np

from ..criteria import ADDED_MASS_KG, ARM_FORCE, DISTURBANCE_AXES, LEVEL_START_DEG, level_band
from ..estimator.ekf import design_ekf, steady_state
from .analysis import converge_time, gain_margins, phase_margin, recovery_time, response_metrics
from .discretize import zoh

__all__ = ["FLOWN_LOOPS", "estimator_at_level", "flown_analysis", "loop_matrices", "scenario_predictions", "steps"]

#: the loops analysed, by name: what stands between the sensors and the control law
FLOWN_LOOPS = {"lag": "full state, through the rotor lag", "lqg": "estimator and rotor lag (LQG)"}

_S, _I, _XH, _UP = slice(0, 9), slice(9, 12), slice(12, 21), slice(21, 24)  # truth+lag, ∫, x̂, u of k-1
_N = 24
AXES = ("roll", "pitch", "yaw")
MARGIN_GRID = 300  #: log-frequency points (50 a decade) that bracket the crossovers; Brent's method refines each


def _plant(kappa, tau, Ts, *, torque=False):
    """Truth ``[p q r φ θ ψ m₁ m₂ m₃]`` over one period of held moments: ``(Ad, Bd)``; with
    ``torque`` the input is a disturbance torque on the body instead, which no rotor lags."""
    Ac, Bc = np.zeros((9, 9)), np.zeros((9, 3))
    for i in range(3):
        Ac[3 + i, i] = 1.0
        Ac[i, 6 + i] = kappa[i]
        Ac[6 + i, 6 + i] = -1.0 / tau
        if torque:
            Bc[i, i] = kappa[i]
        else:
            Bc[6 + i, i] = 1.0 / tau
    return zoh(Ac, Bc, Ts)


def estimator_at_level(spec):
    """``(F, G, H, L)`` of the estimator at level: predict ``F x̂ + G u``, fuse ``L (z - H x̂)``.

    Computed once per analysis and passed to :func:`loop_matrices`: a steady-state estimator's
    design searches its bias noise (:func:`~codegen.estimator.ekf.design_ekf`).
    """
    ekf = design_ekf(spec)
    x0 = np.zeros(9)
    G = np.column_stack([ekf.f(x0, np.eye(3)[i], 0.0) - ekf.f(x0, np.zeros(3), 0.0) for i in range(3)])
    return ekf.F(x0, 0.0), G, ekf.H(x0), steady_state(ekf).K


def loop_matrices(spec, kappa, K, estimator):
    """The closed loop as ``X' = Φ X + Γ ref`` and the control ``u = C_u X + D_u ref``.

    ``X = [truth and lag (9), integrators (3), estimate x̂ of the period before (9), u of the
    period before (3)]``; ``K`` is 3 × 3 over ``[rate, angle - ref, integral]`` per channel.
    ``estimator`` is :func:`estimator_at_level`'s; with None the control law reads the truth.
    """
    Ts = spec.control.Ts
    Ad, Bd = _plant(kappa, spec.rotor.time_constant, Ts)
    Kr, Ka, Ki = (np.diag(K[:, j]) for j in range(3))
    seen = np.zeros((9, _N))  # the state the control law reads, [p q r φ θ ψ b b b]
    if estimator is not None:
        F, G, H, L = estimator
        IKH = np.eye(9) - L @ H
        seen[:, _XH], seen[:, _UP], seen[:, 0:6] = IKH @ F, IKH @ G, L @ H[:, :6]
    else:
        seen[:6, 0:6] = np.eye(6)
    Cu = -(Kr @ seen[0:3] + Ka @ seen[3:6])
    Cu[:, _I] -= Ki
    Du = Ka.copy()
    Phi, Gam = np.zeros((_N, _N)), np.zeros((_N, 3))
    Phi[_S, _S] = Ad
    Phi[_S] += Bd @ Cu
    Gam[_S] = Bd @ Du
    Phi[_I, _I] = np.eye(3)
    Phi[_I] += Ts * seen[3:6]
    Gam[_I] = -Ts * np.eye(3)
    Phi[_XH] = seen
    Phi[_UP], Gam[_UP] = Cu, Du
    return Phi, Gam, Cu, Du, Bd


SETTLING_BANDS = np.round(np.arange(0.02, 0.1001, 0.005), 3)  #: the bands (of the step) settling is tabulated at


def _unit_steps(Phi, Gam, Ts, t_end=10.0):
    """The angle of each channel after a unit set-point step on it from rest at level (a column each)."""
    n = round(t_end / Ts)
    X, y = np.zeros((_N, 3)), np.empty((n + 1, 3))
    for k in range(n + 1):
        y[k] = X[3:6].diagonal()
        X = Phi @ X + Gam
    return y


def steps(Phi, Gam, Ts, t_end=10.0):
    """Unit set-point steps on each channel from rest at level, their
    :func:`~.analysis.response_metrics` per channel."""
    y = _unit_steps(Phi, Gam, Ts, t_end)
    return [response_metrics(y[:, i], Ts) for i in range(3)]


def step_responses(d, controller="game", t_end=10.0):
    """``(t, y)``: each channel's angle after a unit set-point step on it from rest at level, in the
    loop that flies (estimator and rotor lag) of design ``d`` with ``controller``'s gains (a column
    per channel), sampled every period."""
    spec = d.spec
    Phi, Gam, *_ = loop_matrices(spec, d.model.kappa, d.gain_matrix(controller), estimator_at_level(spec))
    y = _unit_steps(Phi, Gam, spec.control.Ts, t_end)
    return np.arange(len(y)) * spec.control.Ts, y


def _margins(Phi, Cu, Bd, i, Ts):
    """Margins at channel ``i``'s plant input, the other channels closed (negative feedback)."""
    B = _input_matrix(Bd)[:, i : i + 1]
    A = Phi - B @ Cu[i : i + 1]  # channel i's plant input opened
    K = -Cu[i : i + 1]  # the controller's u_i = Cu[i] X: in u = -K X form
    up, down = gain_margins(A, B, K)
    pm, wgc = phase_margin(A, B, K, Ts, n_grid=MARGIN_GRID)
    return {
        "gm_up_db": float(20 * np.log10(up)) if np.isfinite(up) else float("inf"),
        "gm_down_db": float(20 * np.log10(down)) if down > 0 else float("-inf"),
        "phase_margin_deg": float(pm),
        "w_gain_crossover": float(wgc),
    }


def _input_matrix(Bd):
    """The plant input matrix in the loop's state (the truth's rows only)."""
    B = np.zeros((_N, 3))
    B[_S] = Bd
    return B


def _run(Phi, Gd, X, w, n):
    """``n + 1`` states of ``X' = Φ X + Gd w`` from ``X``; the angles (deg) of each."""
    y = np.empty((n + 1, 3))
    for k in range(n + 1):
        y[k] = X[3:6]
        X = Phi @ X + Gd @ w
    return np.degrees(y)


def scenario_predictions(d):
    """What the loop that flies (estimator and rotor lag) of design ``d`` predicts of the
    scenarios' criteria, or None when ``d`` has no such loop (:attr:`~.channels.Design.flown`):

    - ``level``: per axis, the time to stay within its band, from the scenario's initial attitude
      (the estimator aligned to it, as the core aligns on its first sample);
    - ``disturbance``: per disturbed axis, the peak deviation within 5 s of the scenario's torque
      and the time until it stays within 0.5° for 2 s (the release's, by linearity, the same);
    - ``lqr_compare``: the pitch peak of the game and of LQR under the same torque;
    - ``square``: per axis, the unit step (the design's own, :attr:`~.channels.Design.flown`);
    - ``added_mass``: per axis, the unit step's settling time in each of :data:`SETTLING_BANDS`,
      on the rig with the scenario's masses (the gains designed without them).
    """
    if not d.flown:
        return None
    spec, kappa, Ts = d.spec, d.model.kappa, d.spec.control.Ts
    est = estimator_at_level(spec)
    t = np.arange(round(10.0 / Ts) + 1) * Ts
    _, Gd_torque = _plant(kappa, spec.rotor.time_constant, Ts, torque=True)
    Gd = np.zeros((_N, 3))
    Gd[_S] = Gd_torque
    torque = ARM_FORCE * spec.rotor.d_cg
    w = np.array([torque if ax in DISTURBANCE_AXES else 0.0 for ax in AXES])
    out = {"level": {}, "disturbance": {}, "added_mass": {}, "square": {ax: d.flown[ax]["lqg"]["step"] for ax in AXES}}
    Phi = {ctl: loop_matrices(spec, kappa, d.gain_matrix(ctl), est)[0] for ctl in ("game", "lqr")}
    under_torque = {ctl: _run(Phi[ctl], Gd, np.zeros(_N), w, len(t) - 1) for ctl in Phi}
    out["lqr_compare"] = {ctl: float(np.abs(y[t <= 5.0, AXES.index("pitch")]).max()) for ctl, y in under_torque.items()}
    y = under_torque["game"]
    for i, ax in enumerate(AXES):
        if ax in DISTURBANCE_AXES:
            out["disturbance"][ax] = {
                "dist_peak": float(np.abs(y[t <= 5.0, i]).max()),
                "dist_recovery": recovery_time(t, y[:, i], 0.0, 0.5),
            }
    X0 = np.zeros(_N)
    X0[3:6] = X0[_XH.start + 3 : _XH.start + 6] = np.radians(LEVEL_START_DEG)
    y = _run(Phi["game"], Gd, X0, np.zeros(3), len(t) - 1)
    for i, ax in enumerate(AXES):
        out["level"][ax] = converge_time(t, y[:, i], level_band(ax))
    Phi_m, Gam_m, *_ = loop_matrices(spec, _with_added_mass(kappa, spec.rotor.d_cg), d.gain_matrix("game"), est)
    y = _unit_steps(Phi_m, Gam_m, Ts)
    for i, ax in enumerate(AXES):
        out["added_mass"][ax] = {
            "settling_by_band": {f"{f:.3f}": converge_time(t, y[:, i] - 1.0, f) for f in SETTLING_BANDS}
        }
    return out


def _with_added_mass(kappa, d_cg):
    """κ (1/I per axis) of the rig carrying added_mass's masses: each mass m split at ±d_cg on
    its axis adds m d_cg² to that axis's inertia and to yaw's."""
    dI = np.array([ADDED_MASS_KG["roll"], ADDED_MASS_KG["pitch"], sum(ADDED_MASS_KG.values())]) * d_cg**2
    return 1.0 / (1.0 / np.asarray(kappa, dtype=float) + dI)


def flown_analysis(spec, kappa, K_game, K_lqr):
    """Per channel and loop (:data:`FLOWN_LOOPS`): the game's step metrics and margins and LQR's
    step metrics, as ``{channel: {loop: {"step", "margins", "step_lqr"}}}``."""
    out = {ch: {} for ch in AXES}
    est_at_level = estimator_at_level(spec)
    for loop in FLOWN_LOOPS:
        est = est_at_level if loop == "lqg" else None
        Phi, Gam, Cu, _, Bd = loop_matrices(spec, kappa, K_game, est)
        Phi_l, Gam_l, *_ = loop_matrices(spec, kappa, K_lqr, est)
        game, lqr = steps(Phi, Gam, spec.control.Ts), steps(Phi_l, Gam_l, spec.control.Ts)
        for i, ch in enumerate(out):
            out[ch][loop] = {"step": game[i], "margins": _margins(Phi, Cu, Bd, i, spec.control.Ts), "step_lqr": lqr[i]}
    return out
