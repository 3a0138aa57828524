"""Double-precision reference EKF: the filter the generated core's estimator is measured against."""

import numpy as np

from ..model import rotation_nb
from .ekf import NX, steady_state, wrap_pi

__all__ = ["Ekf"]


class Ekf:
    """Double-precision reference EKF (full covariance or constant gain).

    Parameters
    ----------
    design : EkfDesign
    x0 : array_like, optional
        Initial state (default zeros).
    """

    def __init__(self, design, x0=None):
        self.d = design
        self.K_ss = steady_state(design).K if design.kind == "steady_state" else None
        self.reset(x0)

    def reset(self, x0=None):
        self.x = np.zeros(NX) if x0 is None else np.array(x0, dtype=float)
        self.P = np.diag(self.d.p0_diag)
        self.rejected = 0

    def align(self, accel, heading):
        """Initialise the attitude from one accelerometer and heading sample.

        ``φ = atan2(-f_y, -f_z)``, ``θ = atan2(f_x, √(f_y² + f_z²))``; with a magnetometer,
        ψ is the field's heading after de-rotating by φ and θ, relative to the local field's
        own declination ``atan2(m_E, m_N)``. Rates and biases are left at zero.
        """
        fx, fy, fz = accel
        phi = np.arctan2(-fy, -fz)
        th = np.arctan2(fx, np.hypot(fy, fz))
        if self.d.heading == "magnetometer":
            m = rotation_nb([phi, th, 0.0]) @ np.asarray(heading, dtype=float)  # level frame
            mn = self.d.field_ned
            psi = np.arctan2(mn[1], mn[0]) - np.arctan2(m[1], m[0])
        else:
            psi = heading[0]
        self.x[3:6] = [phi, th, wrap_pi(psi)]

    def predict(self, moments, omega_r=0.0):
        """Propagate state and covariance one period with the commanded moments (N·m)."""
        F = self.d.F(self.x, omega_r)
        self.x = self.d.f(self.x, moments, omega_r)
        if self.K_ss is None:
            self.P = F @ self.P @ F.T + np.diag(self.d.q_diag)
            self.P = 0.5 * (self.P + self.P.T)

    def update(self, z):
        """Fuse one stacked measurement ``[gyro, accel, heading]`` (its scalars as
        :meth:`~codegen.estimator.ekf.EkfDesign.fused` forms them); returns its innovations."""
        z = np.asarray(z, dtype=float)
        nu = z - self.d.h(self.x)
        if self.d.heading == "yaw_encoder":
            nu[-1] = wrap_pi(nu[-1])
        if self.K_ss is not None:
            self.x = self.x + self.K_ss @ nu
        else:
            H, nu_f, r = self.d.fused(self.x, nu)
            nu_u, r_u = self.d.unexplained(self.x, nu)
            self.rejected += int(np.sum(nu_u * nu_u > self.d.gate**2 * r_u))
            x_pred = self.x.copy()
            for i in range(len(r)):
                h = H[i]
                s = h @ self.P @ h + r[i]
                innov = nu_f[i] - h @ (self.x - x_pred)
                if innov * innov > self.d.gate**2 * s:
                    self.rejected += 1
                    continue
                k = self.P @ h / s
                self.x = self.x + k * innov
                IKH = np.eye(NX) - np.outer(k, h)
                self.P = IKH @ self.P @ IKH.T + r[i] * np.outer(k, k)
            self.P = 0.5 * (self.P + self.P.T)
        self.x[5] = wrap_pi(self.x[5])
        return nu

    def step(self, moments, omega_r, z):
        """One control period: predict with the last commanded moments, then update."""
        self.predict(moments, omega_r)
        return self.update(z)
