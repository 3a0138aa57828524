"""The 3-DoF rig model: the single source of truth for the plant's equations.

Everything that needs the plant imports it from here: the design's linearisation, the
EKF's process and measurement models, the simulator in ``hil/``, and identification.

State ``x = [p, q, r, φ, θ, ψ]`` (body rates rad/s, ZYX Euler angles rad). The model is
held in the paper's ρ form, eqs (21)-(23), written with body moments:

.. math::

    \\dot p = α_1 q r + α_2 q Ω_r + κ_x (u_{roll} + d_{roll})

    \\dot q = β_1 p r - β_2 p Ω_r + κ_y (u_{pitch} + d_{pitch})

    \\dot r = γ_1 p q + κ_z (u_{yaw} + d_{yaw})

with ``κ_x = α_3 / (b d_cg)``, ``κ_y = β_3 / (b d_cg)``, ``κ_z = γ_2 / d``. So ρ's input
gains α3, β3, γ2 act on squared-speed differentials (rad²/s²): α3 multiplies
``Ω_2² - Ω_4²``, β3 ``Ω_1² - Ω_3²``, γ2 ``Ω_1² - Ω_2² + Ω_3² - Ω_4²``; moments and
disturbances are in N·m. From the inertia form, eqs (15)-(17):
``α1 = (Iyy-Izz)/Ixx, α2 = Ir/Ixx, α3 = b d_cg/Ixx, β1 = (Izz-Ixx)/Iyy, β2 = Ir/Iyy,
β3 = b d_cg/Iyy, γ1 = (Ixx-Iyy)/Izz, γ2 = d/Izz``.

Deviations from the paper's text (see docs/paper-notes.md):

* eq (2) prints ``(I_zz - I_zz)``; the Euler equation has ``(I_zz - I_xx)`` as eq (16).
* eq (16) divides the gyroscopic term by ``I_xx``; it is ``I_rotor / I_yy``.
"""

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PARAMETERS",
    "RigModel",
    "body_rates_dot",
    "euler_kinematics",
    "euler_rates",
    "field_axes",
    "friction_moment",
    "gravity_body",
    "gravity_body_jacobian",
    "mag_body",
    "mag_body_jacobian",
    "ned_to_body",
    "residual_rotor_speed",
    "rotation_nb",
    "rotor_moments",
    "specific_force",
    "tilt_axes",
]

# Mixer signs (eqs 8-14): rotor i contributes sign * Ω_i² to each squared-speed differential.
ROLL_SIGN = np.array([0.0, 1.0, 0.0, -1.0])
PITCH_SIGN = np.array([1.0, 0.0, -1.0, 0.0])
YAW_SIGN = np.array([1.0, -1.0, 1.0, -1.0])


@dataclass(frozen=True)
class RigModel:
    """Nonlinear rigid-body model of the rig in ρ form.

    Build it with :meth:`from_spec`; the constructor takes the numbers directly.
    """

    alpha1: float
    alpha2: float
    alpha3: float
    beta1: float
    beta2: float
    beta3: float
    gamma1: float
    gamma2: float
    b: float
    d: float
    d_cg: float
    omega_mean: float
    omega_min: float
    omega_max: float
    time_constant: float

    @classmethod
    def from_spec(cls, spec, *, form=None):
        """Model of ``spec``: its ρ if ``form == "identified"``, else from its inertias."""
        form = form or spec.model_form
        r = spec.rotor
        rho = spec.rho if form == "identified" else rho_from_inertia(spec.inertia, r)
        return cls(
            **rho,
            b=r.b,
            d=r.d,
            d_cg=r.d_cg,
            omega_mean=r.omega_mean,
            omega_min=r.omega_min,
            omega_max=r.omega_max,
            time_constant=r.time_constant,
        )

    # ---- input effectiveness -------------------------------------------------------
    @property
    def kappa(self):
        """Moment effectiveness ``[κ_x, κ_y, κ_z]``, rad/s² per N·m (= 1/I in inertia form)."""
        bd = self.b * self.d_cg
        return np.array([self.alpha3 / bd, self.beta3 / bd, self.gamma2 / self.d])

    @property
    def rho(self):
        """ρ = (α1, α2, α3, β1, β2, β3, γ1, γ2) as a dict."""
        names = ("alpha1", "alpha2", "alpha3", "beta1", "beta2", "beta3", "gamma1", "gamma2")
        return {k: getattr(self, k) for k in names}

    # ---- rotors: eqs (7)-(14) --------------------------------------------------------
    def moments(self, omega):
        """Body moments ``[u_roll, u_pitch, u_yaw]`` (N·m) from rotor speeds (rad/s), eqs 8-10."""
        return np.array(self._moments(*(float(v) for v in omega)))

    def _moments(self, o1, o2, o3, o4):
        return rotor_moments(self.b * self.d_cg, self.d, o1, o2, o3, o4)

    @staticmethod
    def residual_speed(omega):
        """Ω_r = -Ω1 + Ω2 - Ω3 + Ω4 (rad/s), eq (7)."""
        return residual_rotor_speed(*(float(v) for v in omega))

    @property
    def moment_limits(self):
        """Largest moment magnitudes ``[roll, pitch, yaw]`` the mixer can produce around Ω_mean."""
        hi, lo = self.omega_max**2, self.omega_min**2
        head = min(hi - self.omega_mean**2, self.omega_mean**2 - lo)
        bd = self.b * self.d_cg
        return np.array([2 * bd * head, 2 * bd * head, 4 * self.d * head])

    def mix(self, moments):
        """Rotor speeds (rad/s) for demanded moments, eqs (11)-(14), clamped with priority.

        Roll and pitch act on disjoint rotor pairs (2-4 and 1-3); each is limited to the
        squared-speed headroom around Ω_mean first. Yaw then gets what the four rotors
        still allow, so roll and pitch are never given up for yaw.

        Returns
        -------
        omega : ndarray, shape (4,)
            Rotor speed commands, rad/s, within [Ω_min, Ω_max].
        achieved : ndarray, shape (3,)
            The moments those speeds produce, N·m.
        saturated : ndarray, shape (3,)
            +1 / -1 where a channel was clamped from above / below, else 0 (for anti-windup).
        """
        u = np.asarray(moments, dtype=float)
        m2, lo, hi = self.omega_mean**2, self.omega_min**2, self.omega_max**2
        head = min(hi - m2, m2 - lo)
        bd = self.b * self.d_cg
        raw = np.array([u[0] / (2 * bd), u[1] / (2 * bd), 0.0])
        half_roll = np.clip(raw[0], -head, head)
        half_pitch = np.clip(raw[1], -head, head)
        s = m2 + ROLL_SIGN * half_roll + PITCH_SIGN * half_pitch
        raw[2] = u[2] / (4 * self.d)
        # per rotor: lo <= s_i + sign_i*yaw <= hi
        up = np.where(YAW_SIGN > 0, hi - s, s - lo)
        down = np.where(YAW_SIGN > 0, s - lo, hi - s)
        yaw = float(np.clip(raw[2], -down.min(), up.min()))
        clamped = np.array([half_roll, half_pitch, yaw])
        s = np.clip(s + YAW_SIGN * yaw, lo, hi)
        omega = np.sqrt(s)
        return omega, self.moments(omega), np.sign(raw - clamped)

    # ---- rigid body: eqs (15)-(23) --------------------------------------------------
    def rate_derivatives(self, rates, moments, omega_r=0.0, disturbance=(0.0, 0.0, 0.0)):
        """``[ṗ, q̇, ṙ]`` (rad/s²), eqs (21)-(23) with moments in N·m."""
        p, q, r = (float(v) for v in rates)
        mx, my, mz = (float(a) + float(b) for a, b in zip(moments, disturbance, strict=True))
        return np.array(self._rates_dot(p, q, r, mx, my, mz, float(omega_r)))

    def _rates_dot(self, p, q, r, mx, my, mz, omega_r):
        return body_rates_dot(
            self.alpha1,
            self.alpha2,
            self.alpha3,
            self.beta1,
            self.beta2,
            self.beta3,
            self.gamma1,
            self.gamma2,
            self.b * self.d_cg,
            self.d,
            p,
            q,
            r,
            mx,
            my,
            mz,
            omega_r,
        )

    @property
    def parameters(self):
        """The numbers the scalar cores take, in :data:`PARAMETERS` order (for compiled simulators)."""
        return np.array([getattr(self, k) for k in PARAMETERS], dtype=float)

    def state_derivative(self, x, moments, omega_r=0.0, disturbance=(0.0, 0.0, 0.0)):
        """ẋ of the six-state model, eqs (15)-(20)."""
        x = np.asarray(x, dtype=float)
        return np.concatenate(
            [
                self.rate_derivatives(x[:3], moments, omega_r, disturbance),
                euler_rates(x[:3], x[3:6]),
            ]
        )

    def state_jacobian(self, x, omega_r=0.0):
        """∂ẋ/∂x (6×6) of :meth:`state_derivative` (moments enter linearly)."""
        p, q, r, phi, th, _ = np.asarray(x, dtype=float)
        J = np.zeros((6, 6))
        J[0, 1] = self.alpha1 * r + self.alpha2 * omega_r
        J[0, 2] = self.alpha1 * q
        J[1, 0] = self.beta1 * r - self.beta2 * omega_r
        J[1, 2] = self.beta1 * p
        J[2, 0] = self.gamma1 * q
        J[2, 1] = self.gamma1 * p
        J[3:6, :] = _euler_rates_jacobian(np.array([p, q, r]), phi, th)
        return J

    def linearize(self, channel):
        """Per-channel linear model about level, eqs (27)-(29): x = [rate, angle].

        Returns
        -------
        A : ndarray, shape (2, 2)
        B : ndarray, shape (2, 1)
            Input (and, eq 27, disturbance) matrix; u in N·m.
        """
        i = ("roll", "pitch", "yaw").index(channel)
        A = np.array([[0.0, 0.0], [1.0, 0.0]])
        B = np.array([[self.kappa[i]], [0.0]])
        return A, B


def rho_from_inertia(inertia, rotor):
    """ρ of the inertia form (eqs 15-17 mapped onto eqs 21-23), with the corrected eq (16)."""
    ixx, iyy, izz, ir = inertia.Ixx, inertia.Iyy, inertia.Izz, inertia.Irotor
    bd = rotor.b * rotor.d_cg
    return {
        "alpha1": (iyy - izz) / ixx,
        "alpha2": ir / ixx,
        "alpha3": bd / ixx,
        "beta1": (izz - ixx) / iyy,
        "beta2": ir / iyy,  # paper eq (16): I_rotor / I_xx (typo)
        "beta3": bd / iyy,
        "gamma1": (ixx - iyy) / izz,
        "gamma2": rotor.d / izz,
    }


def euler_rates(rates, angles):
    """``[φ̇, θ̇, ψ̇]`` from body rates, eqs (18)-(20) (singular at θ = ±90°)."""
    p, q, r = (float(v) for v in rates)
    return np.array(euler_kinematics(p, q, r, float(angles[0]), float(angles[1])))


# ---- scalar cores --------------------------------------------------------------------------
# The one copy of each equation, on plain floats and ``math`` only, so that the simulator can
# run them compiled (numba) as well as interpreted. The methods and array functions call them.

#: the RigModel fields a compiled simulator receives, in this order
PARAMETERS = (
    "alpha1",
    "alpha2",
    "alpha3",
    "beta1",
    "beta2",
    "beta3",
    "gamma1",
    "gamma2",
    "b",
    "d",
    "d_cg",
    "omega_min",
    "omega_max",
    "time_constant",
)


def rotor_moments(bd, d, o1, o2, o3, o4):
    """Eqs (8)-(10): body moments (N·m) of rotor speeds (rad/s), ``bd = b d_cg``."""
    s1, s2, s3, s4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    return bd * (s2 - s4), bd * (s1 - s3), d * (s1 - s2 + s3 - s4)


def residual_rotor_speed(o1, o2, o3, o4):
    """Eq (7): the residual rotor speed Ω_r = -Ω1 + Ω2 - Ω3 + Ω4 (rad/s)."""
    return -o1 + o2 - o3 + o4


def body_rates_dot(a1, a2, a3, b1, b2, b3, g1, g2, bd, d, p, q, r, mx, my, mz, omega_r):
    """Eqs (21)-(23): ``(ṗ, q̇, ṙ)`` (rad/s²) of ρ, moments in N·m and Ω_r (rad/s)."""
    return (
        a1 * q * r + a2 * q * omega_r + a3 / bd * mx,
        b1 * p * r - b2 * p * omega_r + b3 / bd * my,
        g1 * p * q + g2 / d * mz,
    )


def euler_kinematics(p, q, r, phi, th):
    """Eqs (18)-(20): ``(φ̇, θ̇, ψ̇)`` of body rates (singular at θ = ±90°)."""
    sp, cp, ct = math.sin(phi), math.cos(phi), math.cos(th)
    w = q * sp + r * cp
    return (p + w * math.tan(th), q * cp - r * sp, w / ct)


def friction_moment(rate, viscous, coulomb, width):
    """Bearing friction about one axis (N·m): viscous ``-c_v ω`` and Coulomb ``-c_c tanh(ω / w)``.

    The Coulomb term's sign function is smoothed over ``width`` rad/s so that a fixed-step
    integrator does not chatter at rest; the paper's model has neither term (both 0).
    """
    return -viscous * rate - coulomb * math.tanh(rate / width)


def specific_force(phi, th, g):
    """The accelerometer's ideal reading at the pivot, ``-Rᵀ [0, 0, g]`` in body axes (m/s²)."""
    ct = math.cos(th)
    return g * math.sin(th), -g * math.sin(phi) * ct, -g * math.cos(phi) * ct


def tilt_axes(phi, th):
    """The level frame's horizontal axes in body axes, ``u_φ`` and ``u_θ``: the unit directions in which
    the accelerometer's reading moves with roll and with pitch.

    ``∂f_b/∂φ = g cos θ u_φ`` and ``∂f_b/∂θ = g u_θ``, with ``u_φ = -Rx(φ)ᵀ e_y`` and
    ``u_θ = Rx(φ)ᵀ Ry(θ)ᵀ e_x``; both are orthogonal to each other and to the specific force.
    """
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
    return (0.0, -cf, sf), (ct, sf * st, cf * st)


def field_axes(phi, th, psi, n, e, d):
    """Three orthonormal directions in body axes: the two in which the magnetometer's reading moves
    with the attitude, and the predicted field's own, ``(u_1, u_2, û)``, of the field ``(n, e, d)``.

    In the level frame turned by ψ, with ``m_h`` and ``m_v`` the field's horizontal and down parts
    over its norm and ``(c, s)`` the cosine and sine of ψ less the declination, the field is
    ``û = (m_h c, -m_h s, m_v)``, ``u_1 = (-s, -c, 0)`` is horizontal and ``u_2 = û × u_1``. Their
    rows: ``u_1`` on φ, θ and ψ (``m_h`` on ψ), ``u_2`` on φ and θ only. A residual along ``û`` is a
    change of the field's magnitude, which no attitude explains. Each vector is turned into body
    axes by ``Rx(φ)ᵀ Ry(θ)ᵀ``.
    """
    norm = math.sqrt(n * n + e * e + d * d)
    mh, mv = math.sqrt(n * n + e * e) / norm, d / norm
    heading = psi - math.atan2(e, n)
    c, s = math.cos(heading), math.sin(heading)
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)

    def to_body(v0, v1, v2):
        x, z = ct * v0 - st * v2, st * v0 + ct * v2
        return x, cf * v1 + sf * z, -sf * v1 + cf * z

    return to_body(-s, -c, 0.0), to_body(mv * c, -mv * s, -mh), to_body(mh * c, -mh * s, mv)


def ned_to_body(phi, th, psi, n, e, d):
    """``Rᵀ v`` of a NED vector ``v = (n, e, d)`` with ``R = Rz(ψ) Ry(θ) Rx(φ)`` (ZYX)."""
    sf, cf, st, ct, ss, cs = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi), math.cos(psi)
    h = cs * n + ss * e  # the vector turned by -ψ about down: its north component in the heading frame
    y = -ss * n + cs * e
    x = ct * h - st * d  # then by -θ about the heading frame's east axis
    z = st * h + ct * d
    return x, cf * y + sf * z, -sf * y + cf * z  # then by -φ about body x


def _euler_rates_jacobian(rates, phi, th):
    _, q, r = rates
    sp, cp, tt, ct = np.sin(phi), np.cos(phi), np.tan(th), np.cos(th)
    w = q * sp + r * cp
    dw = q * cp - r * sp  # ∂w/∂φ
    sec2 = 1.0 / ct**2
    return np.array(
        [
            [1.0, sp * tt, cp * tt, dw * tt, w * sec2, 0.0],
            [0.0, cp, -sp, -q * sp - r * cp, 0.0, 0.0],
            [0.0, sp / ct, cp / ct, dw / ct, w * np.sin(th) * sec2, 0.0],
        ]
    )


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _drx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[0, 0, 0], [0, -s, -c], [0, c, -s]])


def _dry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[-s, 0, c], [0, 0, 0], [-c, 0, -s]])


def _drz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[-s, -c, 0], [c, -s, 0], [0, 0, 0]])


def rotation_nb(angles):
    """Body-to-NED rotation ``R = Rz(ψ) Ry(θ) Rx(φ)`` (ZYX Euler)."""
    phi, th, psi = angles
    return _rz(psi) @ _ry(th) @ _rx(phi)


def gravity_body(angles, g):
    """Accelerometer's ideal reading at the pivot: specific force in body axes, m/s².

    ``f_b = -Rᵀ [0, 0, g] = g [sin θ, -sin φ cos θ, -cos φ cos θ]``.
    """
    return np.array(specific_force(float(angles[0]), float(angles[1]), g))


def gravity_body_jacobian(angles, g):
    """∂f_b/∂[φ, θ, ψ] (3×3)."""
    phi, th = angles[0], angles[1]
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
    return g * np.array([[0.0, ct, 0.0], [-cp * ct, sp * st, 0.0], [sp * ct, cp * st, 0.0]])


def mag_body(angles, field_ned):
    """Magnetometer's ideal reading: ``m_b = Rᵀ m_n`` (same unit as ``field_ned``)."""
    n, e, d = (float(v) for v in field_ned)
    return np.array(ned_to_body(float(angles[0]), float(angles[1]), float(angles[2]), n, e, d))


def mag_body_jacobian(angles, field_ned):
    """∂m_b/∂[φ, θ, ψ] (3×3)."""
    phi, th, psi = angles
    m = np.asarray(field_ned, dtype=float)
    rx, ry, rz = _rx(phi), _ry(th), _rz(psi)
    cols = [
        (rz @ ry @ _drx(phi)).T @ m,
        (rz @ _dry(th) @ rx).T @ m,
        (_drz(psi) @ ry @ rx).T @ m,
    ]
    return np.column_stack(cols)
