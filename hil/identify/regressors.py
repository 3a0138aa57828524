"""The rate equations (21)-(23) as a linear regression in ρ, integrated exactly between samples.

With the other two channels' rates taken from the log, each channel's rate is its initial value
plus the integral of terms linear in ρ (:meth:`codegen.model.RigModel._rates_dot`):

- roll: ṗ = α1 qr + α2 q Ω_r + α3 (Ω2² − Ω4²)
- pitch: q̇ = β1 pr − β2 p Ω_r + β3 (Ω1² − Ω3²)
- yaw: ṙ = γ1 pq + γ2 (Ω1² − Ω2² + Ω3² − Ω4²)

so output-error identification is linear least squares. Rotor speeds follow the first-order
lag of the commands, which are held over each period: between samples
Ω(s) = w + (Ω_k − w) e^(−s/τ), integrated in closed form. The logged rates are taken as linear
between samples (the only approximation: O(h²) of the rates' curvature).
"""

import math

import numpy as np
from scipy.signal import lfilter

__all__ = ["CHANNEL_PARAMS", "channel_regressors", "rotor_speeds"]

#: per channel: its parameters, in the order of :func:`channel_regressors`'s columns
CHANNEL_PARAMS = (("alpha1", "alpha2", "alpha3"), ("beta1", "beta2", "beta3"), ("gamma1", "gamma2"))
_OMEGA_R = np.array([-1.0, 1.0, -1.0, 1.0])  # eq (7)


def rotor_speeds(cmd, omega_min, omega_max, tau, h):
    """Rotor speeds at the samples and the commanded speeds ``w`` held over each period.

    The first sample's speed is taken as its command (a rig at rest or in steady flight); the
    fit skips the first ``5 τ`` so the guess does not matter.
    """
    w = omega_min + np.asarray(cmd, dtype=float) * (omega_max - omega_min)
    e = math.exp(-h / tau)
    om = np.empty_like(w)
    om[0] = w[0]
    # Ω[k+1] = e Ω[k] + (1 - e) w[k]
    om[1:], _ = lfilter([1.0 - e], [1.0, -e], w[:-1], axis=0, zi=(e * w[0])[None, :])
    return om, w


def _interval_integrals(om, w, tau, h):
    """Per period and rotor: ∫Ω, ∫Ω², ∫s·Ω over [0, h] (closed form for the lag's exponential)."""
    e = math.exp(-h / tau)
    a = om[:-1] - w[:-1]
    ww = w[:-1]
    i1 = ww * h + a * tau * (1 - e)
    i2 = ww * ww * h + 2 * ww * a * tau * (1 - e) + a * a * tau / 2 * (1 - e * e)
    i_s = ww * h * h / 2 + a * (tau * tau * (1 - e) - tau * h * e)
    return i1, i2, i_s


def _product(x, y, h):
    """∫ x y over each period, both linear between samples."""
    dx, dy = np.diff(x), np.diff(y)
    return h * (x[:-1] * y[:-1] + (x[:-1] * dy + y[:-1] * dx) / 2 + dx * dy / 3)


def channel_regressors(log, omega_min, omega_max, tau):
    """``[roll, pitch, yaw]``: each an ``(n - 1, k)`` array of the period integrals of that
    channel's regressors, in :data:`CHANNEL_PARAMS` order."""
    h = log.period
    om, w = rotor_speeds(log.cmd, omega_min, omega_max, tau, h)
    i1, i2, i_s = _interval_integrals(om, w, tau, h)
    wr, swr = i1 @ _OMEGA_R, i_s @ _OMEGA_R  # ∫Ω_r and ∫s·Ω_r
    p, q, r = log.rates.T

    def with_omega_r(x):  # ∫ x Ω_r, x linear between samples
        return x[:-1] * wr + np.diff(x) / h * swr

    roll = np.column_stack([_product(q, r, h), with_omega_r(q), i2[:, 1] - i2[:, 3]])
    pitch = np.column_stack([_product(p, r, h), -with_omega_r(p), i2[:, 0] - i2[:, 2]])
    yaw = np.column_stack([_product(p, q, h), i2[:, 0] - i2[:, 1] + i2[:, 2] - i2[:, 3]])
    return [roll, pitch, yaw]
