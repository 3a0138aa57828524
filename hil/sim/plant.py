"""Nonlinear plant of the 3-DoF rig for SITL/HIL, built on the shared model (no second copy).

Rigid-body and kinematic equations come from :class:`codegen.model.RigModel`; this module
adds what a simulator needs around them: first-order rotor dynamics with speed limits, a
disturbance torque, added masses (inertia and gravity torque), scaled parameters, and the
sensors (gyro, accelerometer, magnetometer, yaw encoder) with noise, bias, quantisation and
optional misalignment. Fixed-step RK4 at ``substeps`` per control period; deterministic
for a given seed.
"""

import math
from dataclasses import dataclass, field, replace

import numpy as np

from codegen.model import RigModel, gravity_body, mag_body, rho_from_inertia, rotation_nb

__all__ = ["AddedMass", "Disturbance", "Plant", "PlantOptions", "plant_model"]


@dataclass(frozen=True)
class AddedMass:
    """A point mass fixed to the airframe at ``position`` (body frame, m; z down)."""

    mass: float  #: kg
    position: tuple  #: (x, y, z) m

    def inertia(self):
        """Added principal inertia ``m(|p|² - p_i²)`` about x, y, z (kg·m²)."""
        p = np.asarray(self.position, dtype=float)
        return self.mass * (p @ p - p**2)

    def gravity_torque(self, angles, g):
        """``p × (m g_b)`` with the gravity force in body axes, N·m."""
        f_b = -self.mass * gravity_body(angles, g)  # gravity force = -m × specific force at rest
        return np.cross(np.asarray(self.position, dtype=float), f_b)


@dataclass(frozen=True)
class Disturbance:
    """A torque (N·m, body axes) applied from ``t_on`` to ``t_off`` (s)."""

    torque: tuple
    t_on: float
    t_off: float

    def at(self, t):
        return np.asarray(self.torque, dtype=float) if self.t_on <= t < self.t_off else np.zeros(3)


@dataclass(frozen=True)
class PlantOptions:
    """Model error and sensor options of one run."""

    added_masses: tuple = ()
    disturbances: tuple = ()
    rho_scale: dict = field(default_factory=dict)  #: e.g. {"alpha3": 0.9}
    misalignment: tuple = (0.0, 0.0, 0.0)  #: IMU mounting error (roll, pitch, yaw), rad
    substeps: int | None = None  #: RK4 steps per control period; None: the fewest with h <= 2 ms
    seed: int = 0
    noise: bool = True


def plant_model(spec, opts=PlantOptions()):
    """The rig's :class:`RigModel` with added masses and scaled parameters applied.

    Inertia form: masses add to the inertias and ρ is recomputed. Identified form: each
    input gain and gyroscopic gain is scaled by ``I/(I + ΔI)`` of its axis, using the spec's
    inertias as the reference (an approximation stated in docs/sitl.md).
    """
    m = RigModel.from_spec(spec)
    dI = sum((am.inertia() for am in opts.added_masses), np.zeros(3))
    if np.any(dI):
        i = spec.inertia
        if spec.model_form == "inertia":
            new = replace(i, Ixx=i.Ixx + dI[0], Iyy=i.Iyy + dI[1], Izz=i.Izz + dI[2])
            m = replace(m, **rho_from_inertia(new, spec.rotor))
        else:
            f = np.array([i.Ixx, i.Iyy, i.Izz]) / (np.array([i.Ixx, i.Iyy, i.Izz]) + dI)
            m = replace(m, alpha1=m.alpha1 * f[0], alpha2=m.alpha2 * f[0], alpha3=m.alpha3 * f[0],
                        beta1=m.beta1 * f[1], beta2=m.beta2 * f[1], beta3=m.beta3 * f[1],
                        gamma1=m.gamma1 * f[2], gamma2=m.gamma2 * f[2])  # fmt: skip
    if opts.rho_scale:
        m = replace(m, **{k: getattr(m, k) * v for k, v in opts.rho_scale.items()})
    return m


class Plant:
    """The simulated rig: state, rotor speeds and sensors.

    Parameters
    ----------
    spec : RigSpec
    opts : PlantOptions
    x0 : array_like, shape (6,)
        Initial ``[p, q, r, φ, θ, ψ]``.
    """

    def __init__(self, spec, opts=PlantOptions(), x0=(0, 0, 0, 0, 0, 0)):
        self.spec, self.opts = spec, opts
        self.model = plant_model(spec, opts)
        self.Ts = spec.control.Ts
        self.substeps = opts.substeps or max(1, math.ceil(self.Ts / 0.002 - 1e-9))
        self.x = np.array(x0, dtype=float)
        self.omega = np.full(4, self.model.omega_min)
        self.t = 0.0
        self.rng = np.random.default_rng(opts.seed)
        s = spec.sensors
        self.gyro_bias = np.array(s.gyro.bias, dtype=float)
        self.R_mis = rotation_nb(opts.misalignment).T
        self.g = s.gravity
        # the nine IMU channels (gyro, accel, mag) as vectors, for one noise draw and one quantisation
        self._field = np.array(s.mag.field_ned, dtype=float)
        self._R9 = np.kron(np.eye(3), self.R_mis)
        self._bias9 = np.concatenate([self.gyro_bias, np.asarray(s.accel.bias), np.asarray(s.mag.bias)])
        sd = 1.0 / math.sqrt(self.Ts)
        self._sigma9 = np.repeat([s.gyro.noise_density * sd, s.accel.noise_density * sd, s.mag.noise_density * sd], 3)
        self._full9 = np.repeat([s.gyro.range, s.accel.range, s.mag.range], 3)
        self._lsb9 = np.repeat([s.gyro.resolution, s.accel.resolution, s.mag.resolution], 3)

    # ---- dynamics -----------------------------------------------------------------------
    def disturbance(self, t):
        """The disturbance torque acting at time ``t`` (sum of the active windows), N·m."""
        return sum((d.at(t) for d in self.opts.disturbances), np.zeros(3))

    def _torque(self, x, t):
        tau = self.disturbance(t)
        for am in self.opts.added_masses:
            tau = tau + am.gravity_torque(x[3:6], self.g)
        return tau

    def _deriv(self, y, omega_cmd, t, torque):
        m = self.model
        if torque is None:  # added masses: the gravity torque depends on the attitude
            tq = self._torque(np.array(y[:6]), t)
            torque = (float(tq[0]), float(tq[1]), float(tq[2]))
        tc = m.time_constant
        return m.rotor_driven_derivative(y, y[6:], torque) + tuple(
            (c - o) / tc for c, o in zip(omega_cmd, y[6:], strict=True)
        )

    def step(self, rotor_cmd):
        """Advance one control period with rotor commands normalised to [0, 1] (RK4 on floats)."""
        m = self.model
        lo, hi = m.omega_min, m.omega_max
        omega_cmd = [lo + min(max(float(c), 0.0), 1.0) * (hi - lo) for c in rotor_cmd]
        h = self.Ts / self.substeps
        y = [float(v) for v in self.x] + [float(v) for v in self.omega]
        t = self.t
        for _ in range(self.substeps):
            # disturbance windows are constant over a step unless one starts or ends inside it
            torque = None
            if not self.opts.added_masses:
                tq = self.disturbance(t)
                torque = (float(tq[0]), float(tq[1]), float(tq[2]))
            k1 = self._deriv(y, omega_cmd, t, torque)
            k2 = self._deriv([a + h / 2 * b for a, b in zip(y, k1, strict=True)], omega_cmd, t + h / 2, torque)
            k3 = self._deriv([a + h / 2 * b for a, b in zip(y, k2, strict=True)], omega_cmd, t + h / 2, torque)
            k4 = self._deriv([a + h * b for a, b in zip(y, k3, strict=True)], omega_cmd, t + h, torque)
            y = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)]
            y[6:] = [min(max(o, lo), hi) for o in y[6:]]
            t += h
        self.x, self.omega, self.t = np.array(y[:6]), np.array(y[6:]), t
        self.x[5] = (self.x[5] + math.pi) % (2 * math.pi) - math.pi

    # ---- sensors ------------------------------------------------------------------------
    def sensors(self):
        """Raw counts ``(gyro int16×3, accel int16×3, mag int16×3, encoder int32)`` now.

        Each reading: misaligned truth + bias + white noise, clipped to the range, quantised to
        the LSB (round half to even), saturated to int16.
        """
        x = self.x
        truth = np.concatenate([x[:3], gravity_body(x[3:6], self.g), mag_body(x[3:6], self._field)])
        v = (self._R9 @ truth) + self._bias9
        if self.opts.noise:
            v = v + self.rng.normal(0.0, 1.0, 9) * self._sigma9
        counts = np.clip(np.round(np.clip(v, -self._full9, self._full9) / self._lsb9), -32768, 32767).astype(int)
        enc = 0
        e = self.spec.sensors.yaw_encoder
        if e is not None:
            noise = self.rng.normal(0.0, e.noise) if self.opts.noise else 0.0
            enc = int(np.round((x[5] + noise) / e.resolution))
        return counts[:3], counts[3:6], counts[6:9], enc
