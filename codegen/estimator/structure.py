"""Which entries of the EKF's Jacobians can be non-zero, read off the shared model's equations.

The model's scalar cores (:mod:`codegen.model`) are evaluated on sympy symbols, with sympy's
functions in place of :mod:`math`'s: the same code, not a transcription. An entry whose
derivative is identically zero for this rig (structurally, or because a coefficient is 0, as
``γ1`` of a rig with ``Ixx = Iyy``) is never computed by the generated filter, and the filter's
sums skip it; any other entry is kept. Integer sums without their zero terms are the same
integers, so the sparse filter is bit-exact with the dense one.

State ``[p, q, r, φ, θ, ψ, b_p, b_q, b_r]``; the process Jacobian is over the six dynamic states
(the biases are constant), the measurement rows are those the filter fuses
(:meth:`~codegen.estimator.ekf.EkfDesign.fused`): gyro (3), the accelerometer turned into the level
frame (2), and magnetometer (3) or yaw encoder (1). An entry counts as zero where its derivative
simplifies to zero (the level-frame rows' cross terms cancel that way).
"""

import types

from .. import model

__all__ = ["jacobian_pattern", "measurement_pattern"]


def _symbolic(f, sympy):
    """``f`` with sympy in place of :mod:`math`: the same code object, evaluated on symbols."""
    return types.FunctionType(f.__code__, {**f.__globals__, "math": sympy}, f.__name__, f.__defaults__)


def _states(sympy):
    return sympy.symbols("p q r phi theta psi b_p b_q b_r", real=True)


def jacobian_pattern(rig):
    """Per dynamic state i (0..5), the dynamic states j with ∂ẋ_i/∂x_j not identically zero."""
    import sympy

    x = _states(sympy)
    mx, my, mz, wr = sympy.symbols("m_x m_y m_z Omega_r", real=True)
    rates = rig._rates_dot(*x[:3], mx, my, mz, wr)  # eqs (21)-(23) are arithmetic only: symbols go in as they are
    kin = _symbolic(model.euler_kinematics, sympy)(*x[:5])
    f = [*rates, *kin]
    return [tuple(j for j in range(6) if sympy.diff(fi, x[j]) != 0) for fi in f]


def measurement_pattern(heading, field_ned=(1.0, 1.0, 1.0)):
    """Per scalar the filter fuses, in update order, the states its Jacobian row touches."""
    import sympy

    x = _states(sympy)
    gyro = [x[i] + x[6 + i] for i in range(3)]
    accel = _symbolic(model.specific_force, sympy)(x[3], x[4], sympy.Symbol("g", positive=True))
    if heading == "magnetometer":
        head = list(_symbolic(model.ned_to_body, sympy)(x[3], x[4], x[5], *field_ned))
    else:
        head = [x[5]]
    rows = [[sympy.diff(h, xj) for xj in x] for h in gyro]
    for u in _symbolic(model.tilt_axes, sympy)(x[3], x[4]):  # the level-frame axes, held at the prior
        rows.append([sympy.simplify(sum(uk * sympy.diff(fk, xj) for uk, fk in zip(u, accel, strict=True))) for xj in x])
    rows += [[sympy.diff(h, xj) for xj in x] for h in head]
    return [tuple(j for j in range(9) if row[j] != 0) for row in rows]
