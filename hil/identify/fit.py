"""Identification of ρ, the rotor time constant and the gyro biases from logged runs, with
error bars that hold (docs/identification.md).

1. Output error per channel, the other two rates taken from the log, is linear in ρ
   (:mod:`hil.identify.regressors`): the eight parameters come from one linear least-squares
   solve per channel. No starting point, no stages, no local minima.
2. The output error restarts every :data:`SEGMENT_SECONDS` with a free initial rate (multiple
   shooting). The gyro noise that the regressors integrate then stays a short random walk.
3. The rotor time constant τ and a constant gyro bias per log and axis enter non-linearly. They
   are fitted by variable projection: ``least_squares`` over them, with ρ solved linearly inside.
   So neither a wrong τ in the spec nor an uncalibrated gyro biases ρ.
4. Uncertainty: a cluster-robust sandwich ``B⁻¹ S B⁻¹`` over the segments, on the joint Jacobian of
   ρ, τ and the biases. It holds for any correlation of the residuals inside a segment.
5. Identifiability is judged from that covariance. A parameter whose relative standard error
   exceeds :data:`MAX_RELATIVE_SE` is not identified. Correlations above 0.95 are reported.
6. Model errors surface twice. The residual check: with the right model, each segment's residual
   is the gyro's white noise, so its RMS over the spec's gyro noise is about 1; above
   :data:`MAX_RESIDUAL_RATIO` the model (rotor range, friction) or the declared noise is wrong.
   The held-out check: the first 70 % of every log is fitted and the last 30 % of each predicted,
   with MATLAB ``compare``'s fit %, ``100 (1 - ‖y - ŷ‖ / ‖y - ȳ‖)``.
"""

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from codegen.model import RigModel
from codegen.spec import RHO_NAMES

from .logs import IdentificationError
from .regressors import CHANNEL_PARAMS, channel_regressors

__all__ = ["EXPERIMENT_FOR", "MAX_RELATIVE_SE", "Fit", "identify", "predict"]

MAX_RELATIVE_SE = 0.10  #: above this relative standard error a parameter counts as not identified
MAX_CORRELATION = 0.95
SETTLE_TAUS = 5.0  #: each log's first 5 τ are skipped: the rotor speeds there rest on a guess
ESTIMATION_SHARE = 0.7  #: the held-out check fits this share of each log and predicts the rest
EXCITED_NOISE_RATIO = 20.0  #: an axis counts as excited in a log when its rate's spread is 20 gyro noise sigmas
MAX_RESIDUAL_RATIO = 1.25  #: residual RMS over the declared gyro noise above which the model does not fit
HELD_OUT_DROP = 5.0  #: fit % points the held-out prediction may lose against the full fit
CHANNELS = ("roll", "pitch", "yaw")
#: the experiment of docs/identification.md's plan that excites each parameter best
EXPERIMENT_FOR = {"alpha3": 1, "beta3": 2, "gamma2": 3, "alpha1": 4, "beta1": 4, "gamma1": 4, "alpha2": 4, "beta2": 4}
SEGMENT_SECONDS = 1.0  #: output error restarts (a free initial rate) every this many seconds
SE_METHOD = f"cluster-robust sandwich over {SEGMENT_SECONDS:g} s segments"


@dataclass
class Fit:
    """The result of :func:`identify`."""

    rho: dict  #: name -> value (start value where not identified)
    stderr: dict  #: name -> standard error (cluster-robust, SE_METHOD)
    tau: float  #: rotor time constant, s
    tau_stderr: float
    identified: dict  #: name -> bool
    correlation: np.ndarray  #: over RHO_NAMES, then τ, then each log's three gyro biases
    fit_percent: dict  #: (log path, channel) -> estimation fit %
    validation_percent: dict  #: (log path, channel) -> fit % of its last 30 %, predicted from the first 70 % of all
    residual_ratio: dict  #: (log path, channel) -> residual RMS / the spec's gyro noise (about 1 if the model fits)
    warnings: list
    start: dict
    gyro_bias: np.ndarray  #: (logs, 3) rad/s, estimated
    validation: dict = None  #: (validation log path, channel) -> fit % predicted by this fit, never fitted

    @property
    def not_identified(self):
        return [n for n in RHO_NAMES if not self.identified[n]]


def _check_rates(spec, logs):
    Ts = spec.control.Ts
    for lg in logs:
        h = lg.period
        if abs(h - Ts) > 1e-3 * Ts:
            raise IdentificationError(
                f"{lg.path}: sampled at {1 / h:.4g} Hz, the control rate is {1 / Ts:.4g} Hz: "
                "the fit integrates between samples, so log at the control rate (lqigdg gcs "
                "--stream HIGHRES_IMU=RATE --stream ACTUATOR_OUTPUT_STATUS=RATE)"
            )


class _Problem:
    """The stacked regression of every log and channel at one τ and one gyro bias per log."""

    def __init__(self, model, logs, tau, biases=None, skip=None):
        self.model, self.logs, self.tau = model, logs, tau
        self.biases = np.zeros((len(logs), 3)) if biases is None else np.asarray(biases, dtype=float)
        self.rows = []  # per log: per channel (y, Φ cumulative, nuisance columns)
        self.skip = skip = skip or max(1, math.ceil(SETTLE_TAUS * tau / logs[0].period))
        for lg, b in zip(logs, self.biases, strict=True):
            lg = replace(lg, rates=lg.rates - b)  # the true rates, if b is the gyro's bias
            regs = channel_regressors(lg, model.omega_min, model.omega_max, tau)
            k0 = min(skip, len(lg.t) // 2)
            per = []
            for ch in range(3):
                phi = np.vstack([np.zeros((1, regs[ch].shape[1])), np.cumsum(regs[ch][k0:], axis=0)])
                t = lg.t[k0:] - lg.t[k0]
                per.append((lg.rates[k0:, ch], phi, np.column_stack([np.ones_like(t), t])))
            self.rows.append(per)

    def design(self, ch):
        """``(y, X, segment)`` of channel ``ch``, every log stacked; ``y`` and ``X`` (the ρ columns)
        less their mean over each segment, the segment's free initial rate; ``segment`` numbers them."""
        ys, xs, gs = [], [], []
        g0 = 0
        for per in self.rows:
            y, phi, nuis = per[ch]
            seg = (nuis[:, 1] // SEGMENT_SECONDS).astype(int)
            n_seg = seg[-1] + 1
            count = np.bincount(seg, minlength=n_seg)[:, None]
            ym = np.bincount(seg, weights=y, minlength=n_seg) / count[:, 0]
            pm = np.column_stack([np.bincount(seg, weights=c, minlength=n_seg) for c in phi.T]) / count
            ys.append(y - ym[seg])
            xs.append(phi - pm[seg])
            gs.append(seg + g0)
            g0 += n_seg
        return np.concatenate(ys), np.vstack(xs), np.concatenate(gs)

    def solve(self):
        """Per channel: ``(θ, residuals, X, segment)``; θ the channel's ρ."""
        out = []
        for ch in range(3):
            y, X, seg = self.design(ch)
            scale = np.linalg.norm(X, axis=0)
            scale[scale == 0] = 1.0
            th, *_ = np.linalg.lstsq(X / scale, y, rcond=None)
            th = th / scale
            out.append((th, y - X @ th, X, seg))
        return out

    def residuals(self):
        return np.concatenate([e for _, e, _, _ in self.solve()])


def _nonlinear(model, logs, eta, skip):
    """The problem at the non-linear parameters ``eta`` = (log τ, the gyro biases of each log)."""
    return _Problem(model, logs, math.exp(eta[0]), np.reshape(eta[1:], (len(logs), 3)), skip)


def _covariance(problem, sols, eta, skip):
    """Joint covariance of (ρ in RHO_NAMES order, τ, the biases), cluster-robust.

    The Jacobian's linear columns are the regressors; the non-linear parameters' (τ, the biases)
    are central differences of the prediction at fixed θ. The sandwich ``B⁻¹ S B⁻¹`` takes ``S``
    over segments (``S = G/(G-1) Σ_g s_g s_gᵀ``, ``s_g`` the segment's summed score), which is right
    whatever the correlation of the residuals inside a segment: the sensor noise that the
    regressors integrate makes them a random walk there, and it restarts with each segment's
    free initial rate."""
    model, logs = problem.model, problem.logs
    names = [n for ch in range(3) for n in CHANNEL_PARAMS[ch]]
    p_rho, n_eta = len(names), len(eta)
    n_par = p_rho + n_eta
    steps = np.r_[1e-4, np.full(n_eta - 1, 1e-5)]
    shifted = []
    for j in range(n_eta):
        d = np.zeros(n_eta)
        d[j] = steps[j]
        shifted.append((_nonlinear(model, logs, eta - d, skip), _nonlinear(model, logs, eta + d, skip)))
    B = np.zeros((n_par, n_par))
    n_seg = max(int(sol[3].max()) + 1 for sol in sols)
    seg_scores = np.zeros((n_seg, n_par))
    col0 = 0
    for ch in range(3):
        th, e, X, seg = sols[ch]
        k = len(CHANNEL_PARAMS[ch])
        J = np.zeros((len(e), n_par))
        J[:, col0 : col0 + k] = X
        for j, (lo, hi) in enumerate(shifted):
            J[:, p_rho + j] = (hi.design(ch)[1] - lo.design(ch)[1]) @ th / (2 * steps[j])
        B += J.T @ J
        np.add.at(seg_scores, seg, J * e[:, None])
        col0 += k
    S = n_seg / max(n_seg - 1, 1) * seg_scores.T @ seg_scores
    try:
        Binv = np.linalg.inv(B)
    except np.linalg.LinAlgError:
        Binv = np.full_like(B, np.inf)
    cov = Binv @ S @ Binv
    order = [names.index(n) for n in RHO_NAMES] + list(range(p_rho, n_par))
    cov = cov[np.ix_(order, order)]
    tau = math.exp(eta[0])  # τ is searched on a log scale: its standard error in seconds
    cov[p_rho, :] *= tau
    cov[:, p_rho] *= tau
    return cov


def _split(lg, share):
    """``lg`` cut in two at ``share`` of its samples."""
    n = int(len(lg.t) * share)
    return (
        replace(lg, t=lg.t[:n], cmd=lg.cmd[:n], rates=lg.rates[:n]),
        replace(lg, t=lg.t[n:], cmd=lg.cmd[n:], rates=lg.rates[n:]),
    )


def _fit_percent(y, yhat):
    den = np.linalg.norm(y - y.mean())
    return float(100 * (1 - np.linalg.norm(y - yhat) / den)) if den > 0 else float("nan")


def predict(model, log, rho, tau, bias=(0.0, 0.0, 0.0)):
    """Each channel's rate simulated over ``log`` with ``rho``, ``tau`` and the gyro ``bias``
    (others from the log), its initial rate and drift fitted as MATLAB's ``compare`` estimates
    initial conditions; ``(t, y, ŷ)`` with ``y`` and ``ŷ`` of shape (n, 3), from the first sample after
    the rotor transient."""
    pr = _Problem(model, [log], tau, [bias])
    ys, yh = [], []
    for ch in range(3):
        y, phi, nuis = pr.rows[0][ch]
        sim = phi @ np.array([rho[n] for n in CHANNEL_PARAMS[ch]])
        c, *_ = np.linalg.lstsq(nuis, y - sim, rcond=None)  # the initial rate and the gyro's drift
        ys.append(y)
        yh.append(sim + nuis @ c)
    k0 = len(log.t) - len(ys[0])
    return log.t[k0:], np.column_stack(ys), np.column_stack(yh)


# size: the identification's stages in the order docs/identify.md gives them, sharing the logs' arrays
def identify(spec, logs, start=None, *, estimate_tau=True, validation=()):
    """Identify ρ (and τ) from ``logs``; returns a :class:`Fit`.

    ``start`` only supplies the values kept for parameters the logs do not identify (default:
    the spec's ``[rho]``, else its inertia form): the fit itself needs no starting point.
    ``validation`` logs are never fitted: the result predicts them (:attr:`Fit.validation`), with
    the gyro bias of the fitted logs (their mean) and each axis's initial rate and drift fitted,
    as MATLAB's ``compare`` does.

    Raises
    ------
    IdentificationError
        No logs, or a log not at the control rate.
    """
    if not logs:
        raise IdentificationError("no logs given")
    _check_rates(spec, [*logs, *validation])
    model = RigModel.from_spec(spec)
    rho0 = dict(start or spec.rho or model.rho)
    tau0 = model.time_constant
    skip = max(1, math.ceil(SETTLE_TAUS * tau0 / logs[0].period))
    eta0 = np.r_[math.log(tau0), np.zeros(3 * len(logs))]
    if estimate_tau:
        sol = least_squares(
            lambda eta: _nonlinear(model, logs, eta, skip).residuals(),
            eta0,
            method="trf",
            x_scale=np.r_[0.1, np.full(3 * len(logs), 0.01)],
            bounds=(
                np.r_[math.log(0.2 * tau0), np.full(3 * len(logs), -0.5)],
                np.r_[math.log(5 * tau0), np.full(3 * len(logs), 0.5)],
            ),
        )
        eta = sol.x
    else:
        eta = eta0
    tau = math.exp(eta[0])
    problem = _nonlinear(model, logs, eta, skip)
    sols = problem.solve()
    est = {n: float(v) for ch in range(3) for n, v in zip(CHANNEL_PARAMS[ch], sols[ch][0], strict=False)}
    # the residual check: with the right model, the segments' residual is the gyro's white noise
    sigma = spec.sensors.gyro.noise_density / math.sqrt(logs[0].period)
    edges = np.cumsum([0, *(len(per[0][0]) for per in problem.rows)])
    ratio = {}
    for lg, a, b in zip(logs, edges[:-1], edges[1:], strict=True):
        for ch, c in enumerate(CHANNELS):
            ratio[(lg.path, c)] = float(np.sqrt(np.mean(sols[ch][1][a:b] ** 2)) / sigma)
    model_warnings = [
        f"{Path(p).name} {c}: residual RMS {r:.2f}x the declared gyro noise: the model does not "
        "describe this rig (rotor range, friction, an unmodelled torque?), or the gyro is noisier than "
        "the spec says"
        for (p, c), r in ratio.items()
        if r > MAX_RESIDUAL_RATIO
    ]
    cov = _covariance(problem, sols, eta, skip)
    se = np.sqrt(np.abs(np.diag(cov)))
    names = [*RHO_NAMES, "tau", *(f"gyro bias {c} of log {i + 1}" for i in range(len(logs)) for c in "pqr")]
    d = np.where(se > 0, se, np.inf)
    corr = cov / np.outer(d, d)
    warnings = [note for lg in logs for note in lg.notes] + model_warnings
    identified = {}
    for i, n in enumerate(RHO_NAMES):
        rel = se[i] / max(abs(est[n]), 1e-300)
        identified[n] = bool(np.isfinite(rel) and rel <= MAX_RELATIVE_SE)
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > MAX_CORRELATION:
                warnings.append(f"{n} and {names[j]} are correlated ({corr[i, j]:+.3f}) in these logs")
    i_tau = len(RHO_NAMES)
    if not estimate_tau:
        se[i_tau:] = 0.0
    if estimate_tau and se[i_tau] > 0.1 * tau:
        warnings.append(
            f"the rotor time constant is poorly determined (τ = {tau * 1e3:.1f} ± {se[i_tau] * 1e3:.1f} ms)"
        )
    rho = {n: (est[n] if identified[n] else float(rho0[n])) for n in RHO_NAMES}
    fit_pct, val_pct = {}, {}
    biases = np.reshape(eta[1:], (len(logs), 3))
    for lg, b in zip(logs, biases, strict=True):
        _, y, yh = predict(model, lg, est, tau, b)
        for ch, c in enumerate(CHANNELS):
            fit_pct[(lg.path, c)] = _fit_percent(y[:, ch], yh[:, ch])
    # held-out check: fit the first 70 % of every log, predict the last 30 % of each
    parts = [_split(lg, ESTIMATION_SHARE) for lg in logs]
    early = _Problem(model, [a for a, _ in parts], tau, biases, skip).solve()
    held = {n: float(v) for ch in range(3) for n, v in zip(CHANNEL_PARAMS[ch], early[ch][0], strict=False)}
    for (_, late), lg, b in zip(parts, logs, biases, strict=True):
        _, y, yh = predict(model, late, held, tau, b)
        _, _, yfull = predict(model, late, est, tau, b)
        noise = spec.sensors.gyro.noise_density / math.sqrt(lg.period)
        for ch, c in enumerate(CHANNELS):
            key = (lg.path, c)
            val_pct[key] = _fit_percent(y[:, ch], yh[:, ch])
            same = _fit_percent(y[:, ch], yfull[:, ch])
            if np.std(y[:, ch]) < EXCITED_NOISE_RATIO * noise:
                continue  # this log barely moves this axis: its fit % says nothing
            name = Path(lg.path).name
            if val_pct[key] < same - HELD_OUT_DROP:
                warnings.append(
                    f"{name} {c}: predicted {val_pct[key]:.1f} % from the first 70 % of the logs, "
                    f"{same:.1f} % from all: the estimate depends on which data it saw"
                )
    checked = {}
    for lg in validation:
        _, y, yh = predict(model, lg, est, tau, biases.mean(axis=0))
        for ch, c in enumerate(CHANNELS):
            checked[(lg.path, c)] = _fit_percent(y[:, ch], yh[:, ch])
    return Fit(
        rho,
        {n: float(se[i]) for i, n in enumerate(RHO_NAMES)},
        float(tau),
        float(se[i_tau]),
        identified,
        corr,
        fit_pct,
        val_pct,
        ratio,
        warnings,
        rho0,
        biases,
        checked,
    )
