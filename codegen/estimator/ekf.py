"""Attitude EKF: its design from the spec, and its steady state.

State ``x = [p, q, r, φ, θ, ψ, b_x, b_y, b_z]`` (rates rad/s, ZYX Euler angles rad, gyro
biases rad/s). Process model: eqs (15)-(20) from :mod:`codegen.model`, driven by the
commanded moments and Ω_r, Euler-integrated over Ts; biases are random walks.
Measurements, all through their nonlinear functions:

* gyro ``ω + b`` (3),
* accelerometer ``f_b(φ, θ) = g [sin θ, -sin φ cos θ, -cos φ cos θ]`` (3) — the gravity
  direction itself, not angles computed beforehand,
* heading: magnetometer ``Rᵀ m_n`` (3), or a yaw encoder ``ψ`` (1, wrapped innovation).

The update processes scalar measurements one at a time with the Joseph form,
``P ← (I - k h) P (I - k h)ᵀ + k r kᵀ``, linearised once at the predicted state, which is
algebraically the batch EKF for a diagonal R. The accelerometer and the magnetometer each fuse as
two scalars (:meth:`EkfDesign.fused`): the residual's components along two orthonormal directions
orthogonal to the predicted vector, :func:`~codegen.model.tilt_axes` (the level frame's, rows
``g cos θ`` on φ and ``g`` on θ) and :func:`~codegen.model.field_axes` (rows on φ, θ, ψ and on φ, θ).
Each sensor's noise is isotropic, so the turned residuals keep its variance and stay independent.
The third component, along the predicted vector, is the vector's magnitude error: no state
explains it (its row is zero), and the batch update gives it no weight. The two scalars are
therefore the batch update of the three, exactly, with one rank-one update fewer. The third is
still gated, with ``s = r`` (:meth:`EkfDesign.unexplained`): it counts as rejected as the batch
filter's would, and moves nothing. The fixed-point core runs the
same sequence, each scalar as ``P ← P - k vᵀ`` (``v = P h``) on its symmetric storage, which is
the same update for the optimal ``k = v/s`` (``docs/fixed-point.md``).
A scalar whose innovation exceeds ``innovation_gate`` σ is rejected and counted.

Covariances at Ts from the sensor spec: a white noise of density N sampled at 1/Ts has
variance ``N²/Ts``; quantisation adds ``LSB²/12``; a random walk of density N adds ``N² Ts``.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from ..model import (
    RigModel,
    field_axes,
    gravity_body,
    gravity_body_jacobian,
    mag_body,
    mag_body_jacobian,
    specific_force,
    tilt_axes,
)

__all__ = ["NX", "EkfDesign", "SteadyState", "design_ekf", "steady_state", "wrap_pi"]

NX = 9


def wrap_pi(a):
    """Wrap an angle to [-π, π)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class EkfDesign:
    """Everything the EKF (reference and generated) needs, at the control period Ts."""

    Ts: float
    model: RigModel
    gravity: float
    field_ned: np.ndarray
    heading: str  #: "magnetometer" or "yaw_encoder"
    q_diag: np.ndarray  #: discrete process noise variances (9)
    r_gyro: np.ndarray  #: measurement variances (3), (rad/s)²
    r_accel: np.ndarray  #: (m/s²)²
    r_heading: np.ndarray  #: (µT)² ×3 or rad² ×1
    p0_diag: np.ndarray  #: initial covariance (9)
    gate: float  #: innovation gate, σ
    kind: str  #: "ekf" or "steady_state"

    def __post_init__(self):
        if np.ptp(self.r_accel) != 0.0:  # fused() turns the residual: only isotropic noise keeps its variance
            raise ValueError("the accelerometer's variance must be the same on its three axes")
        if self.heading == "magnetometer" and np.ptp(self.r_heading) != 0.0:
            raise ValueError("the magnetometer's variance must be the same on its three axes")

    # ---- models -----------------------------------------------------------------------
    def f(self, x, moments, omega_r):
        """Discrete process model: one Euler step of eqs (15)-(20); biases held."""
        xn = x.copy()
        xn[:6] = x[:6] + self.Ts * self.model.state_derivative(x[:6], moments, omega_r)
        xn[5] = wrap_pi(xn[5])
        return xn

    def F(self, x, omega_r):
        """∂f/∂x (9×9)."""
        F = np.eye(NX)
        F[:6, :6] += self.Ts * self.model.state_jacobian(x[:6], omega_r)
        return F

    def h(self, x):
        """Stacked measurement prediction ``[gyro(3), accel(3), heading(3 or 1)]``."""
        ang = x[3:6]
        head = mag_body(ang, self.field_ned) if self.heading == "magnetometer" else x[5:6]
        return np.concatenate([x[:3] + x[6:9], gravity_body(ang, self.gravity), head])

    def H(self, x):
        """∂h/∂x."""
        ang = x[3:6]
        nh = 3 if self.heading == "magnetometer" else 1
        H = np.zeros((6 + nh, NX))
        H[:3, :3] = np.eye(3)
        H[:3, 6:9] = np.eye(3)
        H[3:6, 3:6] = gravity_body_jacobian(ang, self.gravity)
        if self.heading == "magnetometer":
            H[6:9, 3:6] = mag_body_jacobian(ang, self.field_ned)
        else:
            H[6, 5] = 1.0
        return H

    @property
    def r_diag(self):
        return np.concatenate([self.r_gyro, self.r_accel, self.r_heading])

    def _vectors(self, x):
        """Per vector sensor: its measurements' place in ``z``, its two fused directions and the
        predicted vector's own (body axes), and its variance on each axis."""
        phi, th, psi = (float(v) for v in x[3:6])
        out = [(slice(3, 6), (*tilt_axes(phi, th), specific_force(phi, th, 1.0)), self.r_accel[0])]
        if self.heading == "magnetometer":
            field = field_axes(phi, th, psi, *(float(v) for v in self.field_ned))
            out.append((slice(6, 9), field, self.r_heading[0]))
        return out

    def fused(self, x, nu):
        """The scalars the full filter fuses, in order: rows, innovations and variances.

        Gyro (3); the accelerometer's residual ``ν_a`` along the level frame's axes (2:
        ``u_φ·ν_a``, ``u_θ·ν_a``, their rows ``u·∂f_b/∂x``); the magnetometer's along the field's
        (2, :func:`~codegen.model.field_axes`) or the yaw encoder (1).
        """
        H = self.H(x)
        rows, nus, rs = [H[:3]], [nu[:3]], [self.r_gyro]
        for sl, axes, r in self._vectors(x):
            u = np.array(axes[:2])
            rows.append(u @ H[sl])
            nus.append(u @ nu[sl])
            rs.append([r, r])
        if self.heading != "magnetometer":
            rows.append(H[6:])
            nus.append(nu[6:])
            rs.append(self.r_heading)
        return np.vstack(rows), np.concatenate(nus), np.concatenate(rs)

    def unexplained(self, x, nu):
        """Each vector sensor's residual along its predicted vector, and its variance.

        No state moves it (its row is zero), so it is gated with ``s = r`` and fuses nothing:
        the accelerometer's along the specific force, then the magnetometer's along the field.
        """
        vectors = self._vectors(x)
        return np.array([np.dot(axes[2], nu[sl]) for sl, axes, _ in vectors]), np.array([r for *_, r in vectors])


@dataclass(frozen=True)
class SteadyState:
    """The filter's steady state at level and at rest."""

    P_prior: np.ndarray  #: a-priori covariance, the DARE's solution
    P_post: np.ndarray  #: a-posteriori covariance, ``P - K H P``
    K: np.ndarray  #: gain ``P Hᵀ S⁻¹`` (9 × m)
    S: np.ndarray  #: innovation covariance ``H P Hᵀ + R`` (m × m)


def steady_state(ekf):
    """Solve the filter DARE of ``ekf`` linearised at level, at rest.

    .. math:: P = F P F^T + Q - F P H^T (H P H^T + R)^{-1} H P F^T

    The process noise is floored at 1e-12 of its largest entry so that the DARE is well posed
    where a state (a bias) has no noise of its own.
    """
    x0 = np.zeros(NX)
    F, H, R = ekf.F(x0, 0.0), ekf.H(x0), np.diag(ekf.r_diag)
    Q = np.diag(np.maximum(ekf.q_diag, 1e-12 * ekf.q_diag.max()))
    P = solve_discrete_are(F.T, H.T, Q, R)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return SteadyState(P, P - K @ H @ P, K, S)


def design_ekf(spec):
    """:class:`EkfDesign` of a spec's estimator at its control period."""
    s, e, Ts = spec.sensors, spec.estimator, spec.control.Ts

    def white(noise_density, lsb):
        return noise_density**2 / Ts + lsb**2 / 12.0

    q = np.zeros(NX)
    q[:3] = e.rate_process_noise**2 * Ts
    q[6:9] = s.gyro.bias_random_walk**2 * Ts
    if e.heading == "magnetometer":
        r_head = np.full(3, white(s.mag.noise_density, s.mag.resolution))
    else:
        enc = s.yaw_encoder
        r_head = np.array([enc.noise**2 + enc.resolution**2 / 12.0])
    p0 = np.concatenate(
        [
            np.full(3, e.initial_std_rate**2),
            np.full(3, e.initial_std_angle**2),
            np.full(3, e.initial_std_bias**2),
        ]
    )
    d = EkfDesign(
        Ts=Ts,
        model=RigModel.from_spec(spec),
        gravity=s.gravity,
        field_ned=np.array(s.mag.field_ned),
        heading=e.heading,
        q_diag=q,
        r_gyro=np.full(3, white(s.gyro.noise_density, s.gyro.resolution)),
        r_accel=np.full(3, white(s.accel.noise_density, s.accel.resolution)),
        r_heading=r_head,
        p0_diag=p0,
        gate=e.innovation_gate,
        kind=e.kind,
    )
    return _bias_learnt_within(d, e.bias_time_constant) if e.kind == "steady_state" else d


def slowest_time_constant(ekf):
    """The slowest time constant (s) of the constant-gain filter at level: of ``(I - K H) F``."""
    x0 = np.zeros(NX)
    A = (np.eye(NX) - steady_state(ekf).K @ ekf.H(x0)) @ ekf.F(x0, 0.0)
    rho = float(np.abs(np.linalg.eigvals(A)).max())
    return -ekf.Ts / np.log(rho) if rho < 1.0 else np.inf


def _bias_learnt_within(ekf, seconds):
    """``ekf`` with its gyro-bias process noise raised, by bisection on its logarithm, until the
    constant-gain filter's slowest mode is at most ``seconds``.

    The sensor's bias random walk alone gives the constant gain almost no bias gain: with the
    default rig's, an unknown bias of 0.01 rad/s (uncalibrated) is learnt with a 10 s time
    constant, and the attitude is off meanwhile. The EKF learns it from its initial covariance.
    """
    from dataclasses import replace

    def tc(q_bias):
        q = ekf.q_diag.copy()
        q[6:9] = q_bias
        return slowest_time_constant(replace(ekf, q_diag=q)), replace(ekf, q_diag=q)

    lo = max(float(ekf.q_diag[6]), 1e-12 * float(ekf.q_diag.max()))
    t, d = tc(lo)
    if t <= seconds:
        return d
    hi = lo
    for _ in range(40):  # up by decades to one that is fast enough
        hi *= 10.0
        if tc(hi)[0] <= seconds:
            break
    else:
        return tc(hi)[1]  # the fastest reachable
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        if tc(mid)[0] <= seconds:
            hi = mid
        else:
            lo = mid
    return tc(hi)[1]
