"""EKF: Jacobians against finite differences, covariances from the spec, convergence."""

from dataclasses import replace

import numpy as np
import pytest
from simdata import rk4_step

from codegen.estimator import NX, Ekf, design_ekf, steady_state
from codegen.estimator.structure import measurement_pattern
from codegen.model import gravity_body, mag_body

from conftest import modified
from test_model import fd_jacobian


@pytest.fixture(scope="module")
def ekf_design(default_spec):
    return design_ekf(default_spec)


def encoder_spec():
    def edit(d):
        d["sensors"]["yaw_encoder"] = {"resolution": 0.0015, "noise": 0.001}
        d["estimator"]["heading"] = "yaw_encoder"

    return modified("default", edit)


def test_covariances_from_sensor_spec(default_spec, ekf_design):
    s, Ts = default_spec.sensors, default_spec.control.Ts
    np.testing.assert_allclose(ekf_design.r_gyro, s.gyro.noise_density**2 / Ts + s.gyro.resolution**2 / 12)
    np.testing.assert_allclose(ekf_design.r_accel, s.accel.noise_density**2 / Ts + s.accel.resolution**2 / 12)
    np.testing.assert_allclose(ekf_design.q_diag[6:], s.gyro.bias_random_walk**2 * Ts)
    np.testing.assert_allclose(ekf_design.q_diag[:3], default_spec.estimator.rate_process_noise**2 * Ts)


@pytest.mark.parametrize("heading", ["magnetometer", "yaw_encoder"])
@pytest.mark.parametrize("seed", range(3))
def test_ekf_jacobians_against_finite_differences(default_spec, heading, seed):
    d = design_ekf(default_spec if heading == "magnetometer" else encoder_spec())
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, NX) * [2, 2, 2, 0.7, 0.7, 2.5, 0.05, 0.05, 0.05]
    u = rng.uniform(-0.3, 0.3, 3)
    om_r = rng.uniform(-30, 30)
    np.testing.assert_allclose(d.F(x, om_r), fd_jacobian(lambda v: d.f(v, u, om_r), x), atol=1e-7)
    np.testing.assert_allclose(d.H(x), fd_jacobian(d.h, x), atol=1e-6)


def simulate(d, bias, n, seed, x0_true, outlier_at=None, align=False):
    """Truth by RK4 of the shared model, sensors by the shared measurement functions."""
    rng = np.random.default_rng(seed)
    m, Ts = d.model, d.Ts
    x = np.array(x0_true, dtype=float)
    ekf = Ekf(d)
    errs, Ps = [], []
    for k in range(n):
        t = k * Ts
        u = 0.03 * np.array([np.sin(t), np.cos(0.7 * t), np.sin(0.3 * t)]) - 0.3 * x[:3] - 0.2 * np.r_[x[3:5], 0]
        x = rk4_step(m, x, u, Ts)
        head = mag_body(x[3:], d.field_ned) if d.heading == "magnetometer" else x[5:6]
        z = np.concatenate([x[:3] + bias, gravity_body(x[3:], d.gravity), head])
        z = z + rng.normal(0, np.sqrt(d.r_diag))
        if align and k == 0:
            ekf.align(z[3:6], z[6:])
        if outlier_at == k:
            z[3] += 50.0  # accelerometer spike, 5 g
        ekf.step(u, 0.0, z)
        e = ekf.x - np.concatenate([x, bias])
        e[5] = (e[5] + np.pi) % (2 * np.pi) - np.pi
        errs.append(e)
        Ps.append(ekf.P.copy())
    return np.array(errs), Ps, ekf


@pytest.mark.parametrize("heading, align", [("magnetometer", True), ("yaw_encoder", True), ("magnetometer", False)])
def test_ekf_converges_from_wrong_initial_attitude(default_spec, paper_spec, heading, align):
    """Aligned from the first sample (default rig), or cold with the paper's 0.2 rad std."""
    spec = (default_spec if heading == "magnetometer" else encoder_spec()) if align else paper_spec
    d = design_ekf(spec)
    bias = np.array(spec.sensors.gyro.bias)
    e, Ps, _ = simulate(d, bias, 5000, seed=3, x0_true=[0, 0, 0, 0.3, -0.2, 1.0], align=align)
    late = e[2500:]
    rms_deg = np.rad2deg(np.sqrt((late[:, 3:6] ** 2).mean(axis=0)))
    assert np.all(rms_deg[:2] < 0.1), rms_deg
    assert rms_deg[2] < (1.0 if heading == "magnetometer" else 0.2), rms_deg
    bias_err = np.abs(late[-500:, 6:9].mean(axis=0))  # gyro bias learnt
    assert np.all(bias_err[:2] < 1e-3) and bias_err[2] < 3e-3, bias_err  # z: slow, via heading
    # errors consistent with the filter's own covariance (normalised error ~ chi²(3))
    nees = [ei[3:6] @ np.linalg.solve(P[3:6, 3:6], ei[3:6]) for ei, P in zip(late, Ps[2500:], strict=True)]
    assert np.mean(nees) < 3 * 3
    for P in Ps[::250]:
        np.testing.assert_allclose(P, P.T, atol=0)
        assert np.linalg.eigvalsh(P).min() > 0


def test_innovation_gate_rejects_an_outlier_without_corrupting_the_state(default_spec):
    d = design_ekf(default_spec)
    bias = np.array(default_spec.sensors.gyro.bias)
    e_clean, _, ekf_clean = simulate(d, bias, 1200, seed=5, x0_true=np.zeros(6))
    e_spike, _, ekf_spike = simulate(d, bias, 1200, seed=5, x0_true=np.zeros(6), outlier_at=1000)
    # the spike fails the gate of the level-frame pitch scalar; the part of it the small tilt leaves
    # along the specific force may fail its gate too: the accelerometer's three gated scalars at most
    assert 1 <= ekf_spike.rejected - ekf_clean.rejected <= 3
    # a 5 g spike accepted would tilt the estimate by degrees; rejected, it leaves the run as it was
    assert np.abs(e_spike[1000:, 3:6] - e_clean[1000:, 3:6]).max() < 1e-4  # rad


def test_alignment_from_accelerometer_and_magnetometer(default_spec):
    d = design_ekf(default_spec)
    ang = np.array([0.3, -0.4, 2.5])
    ekf = Ekf(d)
    ekf.align(gravity_body(ang, d.gravity), mag_body(ang, d.field_ned))
    np.testing.assert_allclose(ekf.x[3:6], ang, atol=1e-12)
    ekf_e = Ekf(design_ekf(encoder_spec()))
    ekf_e.align(gravity_body(ang, d.gravity), np.array([2.5]))
    np.testing.assert_allclose(ekf_e.x[3:6], ang, atol=1e-12)


@pytest.mark.parametrize("heading", ["magnetometer", "yaw_encoder"])
def test_the_fixed_alignment_finds_a_known_attitude(default_spec, heading):
    """The alignment's statement lists (:mod:`codegen.fixedpoint.alignment`), run by the integer
    model on the sensors' raw counts of an attitude, give that attitude to within the counts'
    resolution (the tilt's resolution over |g|, the heading's over the horizontal field)."""
    from codegen.design import design
    from codegen.fixedpoint.bitexact import FixedCore
    from codegen.fixedpoint.quantize import quantize

    spec = default_spec if heading == "magnetometer" else encoder_spec()
    s = spec.sensors
    core = FixedCore(quantize(design(spec).require_feasible(), design_ekf(spec)))
    fx = core.p.f["X"]
    rng = np.random.default_rng(3)
    for ang in [np.zeros(3), *(rng.uniform(-1, 1, 3) * [0.6, 0.6, 3.1] for _ in range(40))]:
        accel = np.round(gravity_body(ang, s.gravity) / s.accel.resolution).astype(int)
        if heading == "magnetometer":
            counts = np.round(mag_body(ang, s.mag.field_ned) / s.mag.resolution).astype(int)
            tol = 3 * s.mag.resolution / np.hypot(*s.mag.field_ned[:2])
        else:
            counts = [round(ang[2] / s.yaw_encoder.resolution)]
            tol = s.yaw_encoder.resolution
        core.reset()
        core.align(core.convert([0, 0, 0], list(accel), list(counts)))
        got = np.array(core.x[3:6]) * 2.0**-fx
        assert np.abs(got[:2] - ang[:2]).max() < 3 * s.accel.resolution / s.gravity
        assert abs((got[2] - ang[2] + np.pi) % (2 * np.pi) - np.pi) < tol


def test_the_fixed_conditioning_clamps_the_variances_and_clips_what_breaks_cauchy_schwarz(default_spec):
    """The conditioning's statements (:mod:`codegen.fixedpoint.conditioning`) run by the integer
    model: every variance into [P_FLOOR, P_MAX]; a covariance within sqrt(d_j d_k) of its clamped
    variances kept, one beyond it set to floor(sqrt(d_j d_k)) with its sign; one square root a
    clipped entry and two products an entry, as the C counts them."""
    from math import isqrt

    from codegen.design import design
    from codegen.fixedpoint.bitexact import FixedCore, count_operations
    from codegen.fixedpoint.quantize import quantize

    core = FixedCore(quantize(design(default_spec).require_feasible(), design_ekf(default_spec)))
    floor, top = core.C["P_FLOOR"], core.C["P_MAX"]
    rng = np.random.default_rng(5)
    kept = clipped_all = 0
    for _ in range(20):
        d = [int(v) for v in rng.integers(-(2**31), 2**31, 9)]  # below the floor (negative too) and beyond P_MAX
        d[:3] = [floor - 1, top + 1, (floor + top) // 2]
        P = [[d[j] if j == k else 0 for k in range(9)] for j in range(9)]
        for j in range(9):
            for k in range(j + 1, 9):
                P[j][k] = P[k][j] = int(rng.integers(-(2**31), 2**31))
        core.P = [row[:] for row in P]
        with count_operations() as ops:
            core._condition()
        dc = [min(max(v, floor), top) for v in d]
        clipped = 0
        for j in range(9):
            assert core.P[j][j] == dc[j]
            for k in range(j + 1, 9):
                bound = isqrt(dc[j] * dc[k])
                inside = P[j][k] ** 2 <= dc[j] * dc[k]
                clipped += not inside
                assert core.P[j][k] == core.P[k][j] == (P[j][k] if inside else (bound if P[j][k] > 0 else -bound))
        assert ops == {"mul": 72, "sqrt": clipped}
        kept, clipped_all = kept + 36 - clipped, clipped_all + clipped
    assert kept > 50 and clipped_all > 50  # both sides of the bound are drawn


def test_steady_state_gain_is_the_limit_of_the_ekf_at_rest(default_spec):
    def edit(d):
        d["estimator"]["kind"] = "steady_state"

    d = design_ekf(modified("default", edit))
    K = steady_state(d).K
    # independent: iterate the filter's covariance recursion at level until it stops moving
    x0 = np.zeros(NX)
    F, H, R, Q = d.F(x0, 0.0), d.H(x0), np.diag(d.r_diag), np.diag(d.q_diag)
    P = np.diag(d.p0_diag)
    for _ in range(200000):
        S = H @ P @ H.T + R
        Kk = P @ H.T @ np.linalg.inv(S)
        Pn = F @ (P - Kk @ H @ P) @ F.T + Q
        if np.abs(Pn - P).max() < 1e-16:
            break
        P = Pn
    np.testing.assert_allclose(K, P @ H.T @ np.linalg.inv(H @ P @ H.T + R), rtol=1e-4, atol=1e-9)
    bias = np.array(default_spec.sensors.gyro.bias)
    # the constant gain learns gyro biases slowly (~30 s); judge its steady state over the last 12 s of 48 s
    e, _, _ = simulate(d, bias, 12000, seed=4, x0_true=[0, 0, 0, 0.2, -0.1, 0.5], align=True)
    assert np.rad2deg(np.sqrt((e[9000:, 3:5] ** 2).mean())) < 0.05


def _sequential(P, rows, nus, r):
    """Scalars fused in turn against one linearisation (Joseph form), as the reference runs them."""
    P, dx = P.copy(), np.zeros(NX)
    for h, nu, ri in zip(rows, nus, r, strict=True):
        s = h @ P @ h + ri
        k = P @ h / s
        dx = dx + k * (nu - h @ dx)
        ikh = np.eye(NX) - np.outer(k, h)
        P = ikh @ P @ ikh.T + ri * np.outer(k, k)
    return dx, P


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("sensor", ["accelerometer", "magnetometer"])
def test_a_vector_sensor_as_two_turned_scalars_is_the_batch_update_of_its_three_axes(ekf_design, sensor, seed):
    """Against the batch EKF of the three raw axes, ``K = P Hᵀ (H P Hᵀ + r I)⁻¹`` by a matrix
    inverse: the two turned residuals give the same correction and covariance, at any attitude
    and for any prior; the third, along the predicted vector, is weighted by zero, and is what
    ``unexplained`` gates."""
    d, rng = ekf_design, np.random.default_rng(seed)
    x = np.concatenate([rng.normal(0, 1, 3), rng.uniform(-1.2, 1.2, 2), rng.uniform(-3, 3, 1), rng.normal(0, 0.01, 3)])
    A = rng.normal(0, 1, (NX, NX))
    P = A @ A.T * 10.0 ** rng.uniform(-4, -1) + 1e-6 * np.eye(NX)
    nu = rng.normal(0, 0.3, 9)
    axes, fused, r = (
        (slice(3, 6), slice(3, 5), d.r_accel[0])
        if sensor == "accelerometer"
        else (slice(6, 9), slice(5, 7), d.r_heading[0])
    )
    Hs = d.H(x)[axes]
    K = P @ Hs.T @ np.linalg.inv(Hs @ P @ Hs.T + r * np.eye(3))
    rows, nus, rs = d.fused(x, nu)
    assert len(rows) == 7
    dx, P_seq = _sequential(P, rows[fused], nus[fused], rs[fused])
    np.testing.assert_allclose(dx, K @ nu[axes], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(P_seq, P - K @ Hs @ P, rtol=1e-8, atol=1e-14)
    if sensor == "accelerometer":  # the predicted vector's direction: no gain
        along = gravity_body(x[3:6], 1.0)
    else:
        along = mag_body(x[3:6], d.field_ned) / np.linalg.norm(d.field_ned)
    np.testing.assert_allclose(K @ along, 0.0, atol=1e-10)
    nu_u, r_u = d.unexplained(x, nu)
    k = 0 if sensor == "accelerometer" else 1
    np.testing.assert_allclose(nu_u[k], along @ nu[axes], rtol=1e-12)
    assert r_u[k] == r


@pytest.mark.parametrize(
    "heading, field",
    [
        ("magnetometer", None),
        ("magnetometer", (24.0, -3.0, 0.0)),
        ("magnetometer", (0.5, 0.0, 48.0)),
        ("yaw_encoder", None),
    ],
)
def test_the_fused_rows_touch_exactly_the_states_the_structure_names(default_spec, heading, field):
    """The structural non-zeros the generator reads off the model are the fused rows' non-zeros at
    random states: the turned rows' cross terms cancel, every other entry is non-zero. A field
    with no down part (at the magnetic equator) loses the horizontal axis' pitch entry too."""
    d = design_ekf(default_spec if heading == "magnetometer" else encoder_spec())
    if field is not None:
        d = replace(d, field_ned=np.array(field))
    pattern = measurement_pattern(heading, d.field_ned)
    if field == (24.0, -3.0, 0.0):
        assert pattern[5] == (3, 5)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = np.concatenate([rng.normal(0, 1, 3), rng.uniform(-1.2, 1.2, 3), rng.normal(0, 0.01, 3)])
        rows, _, r = d.fused(x, np.zeros(len(d.r_diag)))
        assert len(rows) == len(r) == len(pattern)
        assert [tuple(np.flatnonzero(np.abs(h) > 1e-12)) for h in rows] == pattern


@pytest.mark.parametrize("heading", ["magnetometer", "yaw_encoder"])
def test_the_jacobian_the_core_computes_is_the_models_scaled_row_by_row(default_spec, heading):
    """The one table of H's entries that the integer model evaluates and the C prints
    (:mod:`codegen.fixedpoint.jacobian`), evaluated in real arithmetic with the plan's constants,
    is the design's fused rows (the model's Jacobian, held to finite differences above) times
    each state's scale S_j, in the group's unit (g for the accelerometer, |m_n| for the
    magnetometer); and it has an entry exactly where the model's structure has a non-zero."""
    from codegen.design import design
    from codegen.fixedpoint import jacobian
    from codegen.fixedpoint.expressions import Kernels
    from codegen.fixedpoint.quantize import quantize

    spec = default_spec if heading == "magnetometer" else encoder_spec()
    ekf = design_ekf(spec)
    plan = quantize(design(spec).require_feasible(), ekf)
    scale = np.array([c.real for c in plan.arrays["S"]])
    consts = {n: c.real for n, c in plan.c.items()}
    unit = {"GYRO": 1.0, "ACC": spec.sensors.gravity, "MAG": np.linalg.norm(spec.sensors.mag.field_ned), "ENC": 1.0}
    units = np.concatenate([[unit[g.name]] * g.scalars for g in plan.groups])
    entries = [
        {
            (scalar + axis, state + axis)
            for axis in range(g.scalars if g.name in jacobian.PER_AXIS else 1)
            for scalar, state, _ in jacobian.ROWS[g.name]
        }
        for g in plan.groups
    ]
    table = [tuple(sorted(c for r, c in e if r == i)) for e in entries for i in range(max(r for r, _ in e) + 1)]
    assert table == measurement_pattern(heading, ekf.field_ned)
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = np.concatenate([rng.normal(0, 1, 3), rng.uniform(-1.2, 1.2, 3), rng.normal(0, 0.01, 3)])
        decl = consts.get("PSI_DECL", 0.0)
        quantities = {
            "t.sth": np.sin(x[4]),
            "t.cth": np.cos(x[4]),
            "smag": np.sin(x[5] - decl),
            "cmag": np.cos(x[5] - decl),
        }
        real = Kernels(mul=lambda a, b, n: a * b)
        got = np.vstack([jacobian.group_rows(g.name, g.scalars, quantities, consts, real) for g in plan.groups])
        rows, _, _ = ekf.fused(x, np.zeros(len(ekf.r_diag)))
        np.testing.assert_allclose(got / scale, rows / units[:, None], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("config", ["default", "microbit"])
def test_the_process_model_the_core_computes_is_the_models(config):
    """The one statement list of the predict's derivatives and Jacobian that the integer model
    runs and the C prints (:mod:`codegen.fixedpoint.process`), run in real arithmetic on the plan's
    formats and constants, is the model's ẋ and ∂ẋ/∂x (held to finite differences in
    test_model.py) at random states; and it sets every entry of J the model's structure reads."""
    from codegen.design import design
    from codegen.estimator.structure import jacobian_pattern
    from codegen.fixedpoint import expressions, process
    from codegen.fixedpoint.quantize import quantize
    from codegen.spec import load_spec

    from conftest import CONFIGS

    spec = load_spec(CONFIGS / f"{config}.toml")
    ekf = design_ekf(spec)
    plan = quantize(design(spec).require_feasible(), ekf)
    f, consts = plan.f, {n: c.value for n, c in plan.c.items()}
    set_by_table = {target for target, *_ in process.JACOBIAN}
    read = {f"J[{6 * i + j}]" for i, row in enumerate(jacobian_pattern(ekf.model)) for j in row}
    assert read and read <= set_by_table
    real = expressions.Kernels(mul=lambda a, b, n: a * b * 2.0**-n, sh=lambda x, n: x * 2.0**-n)
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = rng.uniform(-1, 1, 6) * [2, 2, 2, 0.8, 0.8, 3]
        u, om_r = rng.uniform(-0.05, 0.05, 3), rng.uniform(-50, 50)
        phi, th = x[3], x[4]
        values = {
            **{name: x[i] * 2.0 ** f["X"] for i, name in enumerate("pqr")},
            **{f"u[{i}]": u[i] * 2.0 ** f["U"] for i in range(3)},
            "omega_r": om_r * 2.0 ** f["W"],
            **{"t.sphi": np.sin(phi) * 2.0**30, "t.cphi": np.cos(phi) * 2.0**30, "t.sth": np.sin(th) * 2.0**30},
            **{"t.sec": 2.0 ** f["SEC"] / np.cos(th), "t.tan": np.tan(th) * 2.0 ** f["SEC"]},
        }
        expressions.run(process.DERIVATIVES + process.JACOBIAN, values, consts, plan.sh, real)
        xd = np.array([values[f"xd[{i}]"] for i in range(6)]) * 2.0 ** -f["XD"]
        J = np.array([values.get(f"J[{k}]", 0.0) for k in range(36)]).reshape(6, 6) * 2.0 ** -f["J"]
        np.testing.assert_allclose(xd, ekf.model.state_derivative(x, u, om_r), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(J, ekf.model.state_jacobian(x, om_r), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("field", ["r_accel", "r_heading"])
def test_a_vector_sensor_whose_axes_differ_in_noise_is_refused(ekf_design, field):
    """The turned scalars need the same variance on the three axes; a design without it is refused."""
    with pytest.raises(ValueError, match="the same on its three axes"):
        replace(ekf_design, **{field: getattr(ekf_design, field) * [1.0, 1.0, 2.0]})


def test_the_constant_gain_learns_an_unknown_gyro_bias_within_its_stated_time_constant(default_spec):
    """``estimator.bias_time_constant`` (2 s by default): the steady-state filter's slowest mode is
    that fast, and, independently, the reference filter at rest learns the rig's true gyro bias
    as fast; with the sensor's random walk alone as the bias's process noise it takes 10 s."""
    from codegen.estimator.ekf import slowest_time_constant

    def edit(d):
        d["estimator"]["kind"] = "steady_state"

    d = design_ekf(modified("default", edit))
    assert slowest_time_constant(d) == pytest.approx(2.0, rel=1e-3)
    q = d.q_diag.copy()
    q[6:9] = default_spec.sensors.gyro.bias_random_walk**2 * d.Ts
    slow = replace(d, q_diag=q)
    assert slowest_time_constant(slow) > 8.0
    bias = np.array(default_spec.sensors.gyro.bias)
    x0 = np.zeros(NX)
    z = np.concatenate([bias, gravity_body(x0[3:6], d.gravity), mag_body(x0[3:6], d.field_ned)])  # at rest, level
    left = {}
    for name, design in (("stated", d), ("random walk", slow)):
        ekf = Ekf(design)
        for _ in range(round(6.0 / d.Ts)):  # three stated time constants
            ekf.step(np.zeros(3), 0.0, z)
        left[name] = np.linalg.norm(ekf.x[6:9] - bias) / np.linalg.norm(bias)
    assert left["stated"] < 0.08 and left["random walk"] > 0.3, left  # e⁻³ ≈ 0.05


def test_the_fixed_scalar_update_is_the_kalman_update_of_its_quantised_inputs(default_spec):
    """One gyro scalar through the integer model's row and update (:mod:`~codegen.fixedpoint.scalar_row`,
    :mod:`~codegen.fixedpoint.scalar_gain`), against the Kalman update in double arithmetic of the
    same integers read in their formats: ``v = P h``, ``s = hᵀ v + r``, ``k = v / s``,
    ``δ = k ν`` and ``P - k vᵀ``, each within a few units of the least significant bit the
    formats carry. An innovation beyond the gate leaves both untouched and is counted."""
    from codegen.design import design
    from codegen.fixedpoint.bitexact import FixedCore
    from codegen.fixedpoint.quantize import quantize

    plan = quantize(design(default_spec).require_feasible(), design_ekf(default_spec))
    gyro, first = next((g, f) for g, f in plan.scalar_starts() if g.name == "GYRO")
    f, kk = plan.f, gyro.keys
    rng = np.random.default_rng(11)
    for trial in range(10):
        core = FixedCore(plan)
        A = rng.normal(size=(9, 9)) * 0.3
        P_real = A @ A.T + 0.05 * np.eye(9)  # SPD, within P_MAX
        P = [[round(float(x) * 2.0 ** f["P"]) for x in row] for row in P_real]
        P = [[P[min(j, k)][max(j, k)] for k in range(9)] for j in range(9)]
        core.P = [row[:] for row in P]
        i = first + trial % gyro.scalars
        h = [0] * 9
        for n, c in enumerate(plan.h_nz[i]):
            h[c] = plan.c[("S_RATE_H", "S_BIAS_H")[n]].value
        nu = int(rng.normal() * 0.01 * 2.0 ** f[kk.m])
        delta = [0] * 9
        core._scalar_update(i, h, nu, gyro, delta)

        Pr = np.array(P, dtype=float) * 2.0 ** -f["P"]
        hr = np.array(h, dtype=float) * 2.0 ** -f[kk.h]
        v = Pr @ hr
        s = hr @ v + plan.c[kk.r].value * 2.0 ** -f[kk.s]
        k = v / s
        lsb_k = 2.0 ** -f[kk.k] + np.abs(k) * (2.0 ** -f[kk.inv] * s + 2.0 ** -f[kk.v] / np.abs(v).max())
        got_delta, nu_r = np.array(delta) * 2.0 ** -f["D"], nu * 2.0 ** -f[kk.m]
        assert np.all(np.abs(got_delta - k * nu_r) <= lsb_k * abs(nu_r) + 2 * 2.0 ** -f["D"])
        got_P = np.array(core.P) * 2.0 ** -f["P"]
        bound = np.outer(lsb_k, np.abs(v)) + 4 * 2.0 ** -f["P"]
        assert np.all(np.abs(got_P - (Pr - np.outer(k, v))) <= bound + bound.T)
        assert np.abs(got_P - Pr).max() > 100 * bound.max()  # the update moved P~ beyond its tolerance
        assert core.rejected == 0

    core = FixedCore(plan)
    before = [row[:] for row in core.P]
    delta = [0] * 9
    core._scalar_update(first, h, 2**31 - 1, gyro, delta)  # far beyond the gate
    assert (delta, core.P, core.rejected) == ([0] * 9, before, 1)
