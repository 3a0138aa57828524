"""Double-precision reference of the generated core's pipeline (same steps, float64).

Convert counts to SI, align on the first call, then predict and update the reference EKF
(:class:`codegen.estimator.Ekf`), apply ``u = -K x_a``, clamp, mix with the shared model's mixer
(:meth:`codegen.model.RigModel.mix`) and integrate with the same anti-windup rule. The
fixed-point and float builds are measured against this.
"""

import numpy as np

from ..estimator import Ekf, wrap_pi

__all__ = ["ReferenceCore"]


class ReferenceCore:
    """Reference pipeline; inputs in raw counts and rad, outputs in SI units.

    Parameters
    ----------
    design : Design
        A feasible design.
    ekf : EkfDesign
    """

    def __init__(self, design, ekf):
        self.design, self.model, self.spec = design, design.model, design.spec
        self.K = np.vstack([design.channels[ch].K for ch in ("roll", "pitch", "yaw")])
        self.ekf = Ekf(ekf)
        self.u_lim = self.model.moment_limits
        self.i_max = self.u_lim / np.abs(self.K[:, 2])
        self.reset()

    def reset(self):
        self.ekf.reset()
        self.aligned = False
        self.integ = np.zeros(3)
        self.u_ach = np.zeros(3)
        self.omega_r = 0.0

    def measurement(self, gyro, accel, heading):
        s = self.spec.sensors
        z = [np.asarray(gyro) * s.gyro.resolution, np.asarray(accel) * s.accel.resolution]
        if self.ekf.d.heading == "magnetometer":
            z.append(np.asarray(heading) * s.mag.resolution)
        else:
            z.append(wrap_pi(np.asarray(heading, dtype=float) * s.yaw_encoder.resolution))
        return np.concatenate(z)

    def control(self, ref):
        x = self.ekf.x
        e = x[3:6] - np.asarray(ref, dtype=float)
        e[2] = wrap_pi(e[2])
        xa = np.column_stack([x[:3], e, self.integ])
        u_raw = -np.sum(self.K * xa, axis=1)
        return u_raw, np.clip(u_raw, -self.u_lim, self.u_lim), e

    def integrate(self, e, u_raw, u, mix_sat):
        inc = e * self.spec.control.Ts
        for i in range(3):
            sat = np.sign(u_raw[i] - u[i]) or mix_sat[i]
            push = -np.sign(self.K[i, 2]) * inc[i]
            if (sat > 0 and push > 0) or (sat < 0 and push < 0):
                continue
            self.integ[i] = np.clip(self.integ[i] + inc[i], -self.i_max[i], self.i_max[i])

    def step(self, gyro, accel, heading, ref, armed):
        """One period; ``ref`` in rad. Returns cmd (0..65535 as float), u, u_ach, x, integ."""
        z = self.measurement(gyro, accel, heading)
        if not self.aligned:
            self.ekf.align(z[3:6], z[6:])
            self.aligned = True
        else:
            self.ekf.predict(self.u_ach, self.omega_r)
        self.ekf.update(z)
        u_raw, u, e = self.control(ref)
        omega, ach, mix_sat = self.model.mix(u)
        m = self.model
        cmd = (omega - m.omega_min) / (m.omega_max - m.omega_min) * 65535.0
        if armed:
            self.integrate(e, u_raw, u, mix_sat)
        else:
            cmd, ach = np.zeros(4), np.zeros(3)
            self.integ = np.zeros(3)
        self.u_ach = ach
        self.omega_r = m.residual_speed(omega) if armed else 0.0
        return {"cmd": cmd, "u": u, "u_ach": ach, "x": self.ekf.x.copy(), "integ": self.integ.copy()}
