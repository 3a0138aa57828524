"""The rig model: closed forms, the mixer's inverse, and Jacobians against finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codegen.model import (
    RigModel,
    euler_rates,
    gravity_body,
    gravity_body_jacobian,
    mag_body,
    mag_body_jacobian,
    rotation_nb,
)


def fd_jacobian(f, x, h=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.column_stack(cols)


@pytest.fixture(scope="module")
def model(default_spec):
    return RigModel.from_spec(default_spec)


def test_rho_from_inertia_is_euler_with_eq16_corrected(default_spec, model):
    i, r = default_spec.inertia, default_spec.rotor
    assert model.alpha1 == pytest.approx((i.Iyy - i.Izz) / i.Ixx)
    assert model.beta1 == pytest.approx((i.Izz - i.Ixx) / i.Iyy)
    assert model.gamma1 == pytest.approx((i.Ixx - i.Iyy) / i.Izz)
    assert model.beta2 == pytest.approx(i.Irotor / i.Iyy)  # paper's eq (16) prints /Ixx
    np.testing.assert_allclose(model.kappa, [1 / i.Ixx, 1 / i.Iyy, 1 / i.Izz])
    assert model.alpha3 == pytest.approx(r.b * r.d_cg / i.Ixx)


def test_identified_form_uses_rho(identified_spec):
    m = RigModel.from_spec(identified_spec)
    assert m.alpha3 == 5.47e-5
    assert m.kappa[0] == pytest.approx(5.47e-5 / (3.13e-5 * 0.2))


def test_euler_equation_conserves_kinetic_energy_and_momentum(default_spec, model):
    """Torque-free rigid body (no rotor gyro term): energy and |L| are invariants."""
    i = default_spec.inertia
    inertia = np.array([i.Ixx, i.Iyy, i.Izz])
    w = np.array([0.7, -0.4, 1.1])
    E0, L0 = 0.5 * inertia @ w**2, np.linalg.norm(inertia * w)
    dt = 1e-4
    for _ in range(20000):  # RK4
        f = lambda v: model.rate_derivatives(v, np.zeros(3))  # noqa: E731
        k1 = f(w)
        k2 = f(w + dt / 2 * k1)
        k3 = f(w + dt / 2 * k2)
        k4 = f(w + dt * k3)
        w = w + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert 0.5 * inertia @ w**2 == pytest.approx(E0, rel=1e-9)
    assert np.linalg.norm(inertia * w) == pytest.approx(L0, rel=1e-9)


def test_residual_speed_eq7():
    assert RigModel.residual_speed([1.0, 2.0, 3.0, 4.0]) == -1 + 2 - 3 + 4


def test_moments_eqs_8_to_10(model):
    om = np.array([300.0, 310.0, 290.0, 305.0])
    u = model.moments(om)
    bd = model.b * model.d_cg
    assert u[0] == pytest.approx(bd * (om[1] ** 2 - om[3] ** 2))
    assert u[1] == pytest.approx(bd * (om[0] ** 2 - om[2] ** 2))
    assert u[2] == pytest.approx(model.d * (om[0] ** 2 - om[1] ** 2 + om[2] ** 2 - om[3] ** 2))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
def test_mixer_inverts_moments_inside_limits(frac):
    from codegen.spec import load_spec

    from conftest import CONFIGS

    m = RigModel.from_spec(load_spec(CONFIGS / "default.toml"))
    lim = m.moment_limits
    # inside the jointly feasible set: roll/pitch at most half, yaw what remains
    u = np.array(frac) * np.array([0.5 * lim[0], 0.5 * lim[1], 0.25 * lim[2]])
    omega, achieved, sat = m.mix(u)
    np.testing.assert_array_equal(sat, 0)
    np.testing.assert_allclose(achieved, u, atol=1e-12 * lim.max())
    assert np.all(omega >= m.omega_min - 1e-9) and np.all(omega <= m.omega_max + 1e-9)


def test_mixer_mean_speed_at_zero_moment(model):
    omega, achieved, _ = model.mix([0.0, 0.0, 0.0])
    np.testing.assert_allclose(omega, model.omega_mean)
    np.testing.assert_allclose(achieved, 0.0, atol=1e-15)


def test_mixer_priority_keeps_roll_pitch_and_gives_up_yaw(model):
    lim = model.moment_limits
    u = np.array([0.9 * lim[0], -0.9 * lim[1], lim[2]])
    omega, achieved, sat = model.mix(u)
    np.testing.assert_array_equal(sat, [0, 0, 1])  # yaw given up, from above
    np.testing.assert_allclose(achieved[:2], u[:2], rtol=1e-12)
    assert 0 <= achieved[2] < u[2]
    assert np.all(omega >= model.omega_min - 1e-9) and np.all(omega <= model.omega_max + 1e-9)
    # saturating roll beyond its limit clamps it to exactly the limit
    _, ach, sat = model.mix([3 * lim[0], 0.0, 0.0])
    assert sat[0] == 1
    assert ach[0] == pytest.approx(lim[0])


@pytest.mark.parametrize("seed", range(5))
def test_state_jacobian_against_finite_differences(model, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, 6) * [2, 2, 2, 0.8, 0.8, 3]
    u = rng.uniform(-0.3, 0.3, 3)
    om_r = rng.uniform(-50, 50)
    J = model.state_jacobian(x, om_r)
    Jfd = fd_jacobian(lambda v: model.state_derivative(v, u, om_r), x)
    np.testing.assert_allclose(J, Jfd, atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_sensor_jacobians_against_finite_differences(seed):
    rng = np.random.default_rng(seed)
    ang = rng.uniform(-1, 1, 3) * [1.0, 1.0, 3.0]
    field = np.array([21.0, 1.5, 43.0])
    np.testing.assert_allclose(
        gravity_body_jacobian(ang, 9.81),
        fd_jacobian(lambda a: gravity_body(a, 9.81), ang),
        atol=1e-7,
    )
    np.testing.assert_allclose(mag_body_jacobian(ang, field), fd_jacobian(lambda a: mag_body(a, field), ang), atol=1e-6)


def test_sensor_models_are_rotations():
    rng = np.random.default_rng(7)
    for _ in range(20):
        ang = rng.uniform(-1.2, 1.2, 3)
        R = rotation_nb(ang)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.norm(gravity_body(ang, 9.81)) == pytest.approx(9.81)
        np.testing.assert_allclose(gravity_body(ang, 9.81), -R.T @ [0, 0, 9.81], atol=1e-12)
    np.testing.assert_allclose(euler_rates([0.1, 0.2, 0.3], [0, 0, 0.5]), [0.1, 0.2, 0.3])


@pytest.mark.parametrize("channel, i", [("roll", 0), ("pitch", 1), ("yaw", 2)])
def test_linearisation_matches_jacobian_at_level(model, channel, i):
    """Eqs (27)-(29) are the full model's Jacobian at level, channel by channel."""
    A, B = model.linearize(channel)
    J = model.state_jacobian(np.zeros(6))
    np.testing.assert_allclose(J[np.ix_([i, i + 3], [i, i + 3])], A, atol=1e-15)
    Bfd = fd_jacobian(lambda u: model.state_derivative(np.zeros(6), u), np.zeros(3))
    np.testing.assert_allclose(Bfd[[i, i + 3], i], B[:, 0], rtol=1e-8)
    off = np.delete(np.arange(6), [i, i + 3])
    np.testing.assert_allclose(J[np.ix_([i, i + 3], off)], 0.0, atol=1e-15)


def test_hand_written_jacobians_against_sympy(model):
    """The Jacobians written out by hand, against sympy's derivatives: of the model's own rate
    equations (the scalar core, fed symbols), and of the paper's kinematics (eqs 18-20) and the
    ZYX sensor models written here from their definitions."""
    import sympy as sp

    p, q, r, phi, th, psi, wr = sp.symbols("p q r phi theta psi Omega_r", real=True)
    rates = sp.Matrix(model._rates_dot(p, q, r, 0.0, 0.0, 0.0, wr))
    w = q * sp.sin(phi) + r * sp.cos(phi)
    kinematics = sp.Matrix([p + w * sp.tan(th), q * sp.cos(phi) - r * sp.sin(phi), w / sp.cos(th)])
    f = rates.col_join(kinematics)
    state = sp.Matrix([p, q, r, phi, th, psi])
    J = sp.lambdify((state, wr), f.jacobian(state), "numpy")

    def rot(axis, a):
        return {"x": sp.rot_axis1, "y": sp.rot_axis2, "z": sp.rot_axis3}[axis](a)  # passive: Rᵀ of each turn

    r_bn = rot("x", phi) * rot("y", th) * rot("z", psi)  # Rᵀ = Rx(φ)ᵀ Ry(θ)ᵀ Rz(ψ)ᵀ
    g, mn = 9.81, sp.Matrix([21.0, 1.5, 43.0])
    angles = sp.Matrix([phi, th, psi])
    accel = sp.lambdify((angles,), (-r_bn * sp.Matrix([0, 0, g])).jacobian(angles), "numpy")
    mag = sp.lambdify((angles,), (r_bn * mn).jacobian(angles), "numpy")
    rng = np.random.default_rng(7)
    for _ in range(25):
        x = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(-1.2, 1.2, 3)])
        omega_r = rng.uniform(-200, 200)
        np.testing.assert_allclose(model.state_jacobian(x, omega_r), J(x, omega_r), rtol=1e-12, atol=1e-12)
        a = x[3:6]
        np.testing.assert_allclose(gravity_body_jacobian(a, g), accel(a), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(mag_body_jacobian(a, np.array([21.0, 1.5, 43.0])), mag(a), rtol=1e-12, atol=1e-11)
