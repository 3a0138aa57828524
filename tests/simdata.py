"""Truth trajectories and raw sensor counts from the shared model, for estimator tests."""

import numpy as np

from codegen.model import RigModel, gravity_body, mag_body


def counts(value, lsb):
    return np.clip(np.round(np.asarray(value) / lsb), -32768, 32767).astype(int)


def rk4_step(model, x, u, h):
    """One RK4 step of the shared model's six-state equations under constant moments ``u``."""
    k1 = model.state_derivative(x, u)
    k2 = model.state_derivative(x + h / 2 * k1, u)
    k3 = model.state_derivative(x + h / 2 * k2, u)
    k4 = model.state_derivative(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def sensor_run(spec, n, *, seed=0, x0=(0, 0, 0, 0.1, -0.05, 0.4), excite=1.0):
    """Yield ``(truth6, gyro, accel, heading)`` counts for ``n`` periods of a gently excited rig.

    The truth is RK4 of :class:`RigModel` under a smooth torque; sensors add the spec's white
    noise and bias and are quantised to their LSBs.
    """
    m = RigModel.from_spec(spec)
    s, Ts = spec.sensors, spec.control.Ts
    rng = np.random.default_rng(seed)
    x = np.array(x0, dtype=float)
    bias = np.array(s.gyro.bias)
    for k in range(n):
        t = k * Ts
        u = excite * np.array([0.05 * np.sin(t), 0.04 * np.cos(0.7 * t), 0.03 * np.sin(0.3 * t)])
        u = u - 0.3 * x[:3] - 0.3 * np.r_[x[3:5], 0.0]
        x = rk4_step(m, x, u, Ts)
        gy = x[:3] + bias + rng.normal(0, s.gyro.noise_density / np.sqrt(Ts), 3)
        ac = gravity_body(x[3:], s.gravity) + rng.normal(0, s.accel.noise_density / np.sqrt(Ts), 3)
        if spec.estimator.heading == "magnetometer":
            mg = mag_body(x[3:], s.mag.field_ned) + rng.normal(0, s.mag.noise_density / np.sqrt(Ts), 3)
            head = counts(mg, s.mag.resolution)
        else:
            psi = (x[5] + np.pi) % (2 * np.pi) - np.pi + rng.normal(0, s.yaw_encoder.noise)
            head = np.array([int(np.round(psi / s.yaw_encoder.resolution))])
        yield x.copy(), counts(gy, s.gyro.resolution), counts(ac, s.accel.resolution), head
