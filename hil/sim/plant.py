"""Nonlinear plant of the 3-DoF rig for SITL/HIL, built on the shared model (no second copy).

Rigid-body and kinematic equations come from :class:`codegen.model.RigModel`; this module
adds what a simulator needs around them: first-order rotor dynamics with speed limits, a
disturbance torque, added masses (inertia and gravity torque), scaled parameters, and the
sensors (gyro, accelerometer, magnetometer, yaw encoder) with noise, bias, quantisation and
the spec's mounting rotation, and the stand's friction. Fixed-step RK4 at ``substeps`` per
control period, compiled (:mod:`hil.sim.kernel`); deterministic for a given seed.
"""

import math
from dataclasses import dataclass, field, replace

import numpy as np

from codegen.model import RigModel, rho_from_inertia, rotation_nb

from . import kernel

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


@dataclass(frozen=True)
class Disturbance:
    """A torque (N·m, body axes) applied from ``t_on`` to ``t_off`` (s)."""

    torque: tuple
    t_on: float
    t_off: float


@dataclass(frozen=True)
class PlantOptions:
    """Model error and sensor options of one run."""

    added_masses: tuple = ()
    disturbances: tuple = ()
    rho_scale: dict = field(default_factory=dict)  #: e.g. {"alpha3": 0.9}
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
            m = replace(
                m,
                alpha1=m.alpha1 * f[0],
                alpha2=m.alpha2 * f[0],
                alpha3=m.alpha3 * f[0],
                beta1=m.beta1 * f[1],
                beta2=m.beta2 * f[1],
                beta3=m.beta3 * f[1],
                gamma1=m.gamma1 * f[2],
                gamma2=m.gamma2 * f[2],
            )
    if opts.rho_scale:
        m = replace(m, **{k: getattr(m, k) * v for k, v in opts.rho_scale.items()})
    return m


class Plant:
    """The simulated rig: state, rotor speeds and sensors, stepped by :mod:`hil.sim.kernel`.

    Parameters
    ----------
    spec : RigSpec
        Its model, friction and sensors (with their biases and mounting rotation) are the truth.
    opts : PlantOptions
    x0 : array_like, shape (6,)
        Initial ``[p, q, r, φ, θ, ψ]``.
    """

    def __init__(self, spec, opts=PlantOptions(), x0=(0, 0, 0, 0, 0, 0)):
        self.spec, self.opts = spec, opts
        self.model = plant_model(spec, opts)
        self.Ts = spec.control.Ts
        substeps = opts.substeps or max(1, math.ceil(self.Ts / 0.002 - 1e-9))
        self.y = np.concatenate([np.array(x0, dtype=float), np.full(4, self.model.omega_min)])
        self.t = 0.0
        self.rng = np.random.default_rng(opts.seed)
        s, f = spec.sensors, spec.friction
        self.dynamics = kernel.Dynamics(
            prm=self.model.parameters,
            fr=np.concatenate([f.viscous, f.coulomb, [f.coulomb_width]]),
            dist=np.array([[*d.torque, d.t_on, d.t_off] for d in opts.disturbances], dtype=float).reshape(-1, 5),
            masses=np.array([[m.mass, *m.position] for m in opts.added_masses], dtype=float).reshape(-1, 4),
            g=float(s.gravity),
            h=self.Ts / substeps,
            substeps=int(substeps),
        )
        sd = 1.0 / math.sqrt(self.Ts) if opts.noise else 0.0
        e = s.yaw_encoder
        self.sensing = kernel.Sensing(
            mis=np.ascontiguousarray(rotation_nb(s.misalignment).T),
            bias=np.concatenate([s.gyro.bias, s.accel.bias, s.mag.bias]),
            sigma=np.repeat([s.gyro.noise_density * sd, s.accel.noise_density * sd, s.mag.noise_density * sd], 3),
            full=np.repeat([s.gyro.range, s.accel.range, s.mag.range], 3).astype(float),
            lsb=np.repeat([s.gyro.resolution, s.accel.resolution, s.mag.resolution], 3).astype(float),
            field=np.array(s.mag.field_ned, dtype=float),
            g=float(s.gravity),
            enc=np.array([e.resolution, e.noise if opts.noise else 0.0] if e is not None else [1.0, 0.0]),
            encoder=e is not None,
        )
        self._counts = np.empty(9, dtype=np.int64)

    @property
    def x(self):
        """``[p, q, r, φ, θ, ψ]`` now: a view of the state, which each step updates in place."""
        return self.y[:6]

    @property
    def omega(self):
        """Rotor speeds now, rad/s: a view of the state, which each step updates in place."""
        return self.y[6:]

    # ---- dynamics -----------------------------------------------------------------------
    def disturbance(self, t):
        """The disturbance torque acting at time ``t`` (sum of the active windows), N·m."""
        return np.array(kernel.disturbance(self.dynamics.dist, float(t)))

    def disturbances(self, t):
        """The disturbance torque at each of the times ``t`` (n,), as an (n, 3) array, N·m."""
        return kernel.disturbances(self.dynamics.dist, np.asarray(t, dtype=float))

    def step(self, rotor_cmd):
        """Advance one control period with rotor commands normalised to [0, 1] (RK4)."""
        self.t = kernel.step(self.y, np.asarray(rotor_cmd, dtype=float), self.t, self.dynamics)

    # ---- sensors ------------------------------------------------------------------------
    def draw_noise(self, n=None):
        """Standard normal draws for one reading (10: nine IMU channels, the encoder), or ``n`` rows."""
        return self.rng.standard_normal(10 if n is None else (n, 10))

    def sensors(self):
        """Raw counts ``(gyro int16×3, accel int16×3, mag int16×3, encoder int32)`` now.

        Each reading: misaligned truth + bias + white noise, clipped to the range, quantised to
        the LSB (round half to even), saturated to int16.
        """
        noise = self.draw_noise()
        c = self._counts
        kernel.sensor_counts(self.y, noise, self.sensing, c)
        enc = kernel.encoder_count(self.y[5], noise[9], self.sensing.enc) if self.sensing.encoder else 0
        return c[:3].copy(), c[3:6].copy(), c[6:9].copy(), enc
