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
frame (2), and the magnetometer turned into the field's axes (2) or yaw encoder (1). An entry counts
as zero where its derivative is identically zero (the turned rows' cross terms cancel that way).
"""

import types

from .. import model

__all__ = ["jacobian_pattern", "measurement_pattern"]


def _symbolic(f, sympy):
    """``f`` with sympy in place of :mod:`math`: the same code object, evaluated on symbols."""
    return types.FunctionType(f.__code__, {**f.__globals__, "math": sympy}, f.__name__, f.__defaults__)


def _vanishes(expr, angles, sympy):
    """Whether ``expr``, polynomial in the angles' sines and cosines, is identically zero: its
    normal form modulo ``sin² + cos² - 1`` (a Gröbner basis: the leading terms share no variable)."""
    subs, ideal, gens = {}, [], []
    for a in angles:
        s, c = sympy.Dummy("s"), sympy.Dummy("c")
        subs.update({sympy.sin(a): s, sympy.cos(a): c})
        ideal.append(s**2 + c**2 - 1)
        gens += [s, c]
    poly = sympy.expand(sympy.expand(sympy.expand_trig(expr)).subs(subs))
    if poly.free_symbols & set(angles):  # not polynomial in sin and cos: decided by simplify
        return sympy.simplify(expr) == 0
    return sympy.reduced(poly, ideal, *gens)[1] == 0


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
    vectors = [
        (
            _symbolic(model.specific_force, sympy)(x[3], x[4], sympy.Symbol("g", positive=True)),
            _symbolic(model.tilt_axes, sympy)(x[3], x[4]),
        )
    ]
    if heading == "magnetometer":
        field = [sympy.nsimplify(v) for v in field_ned]
        vectors.append(
            (
                _symbolic(model.ned_to_body, sympy)(x[3], x[4], x[5], *field),
                _symbolic(model.field_axes, sympy)(x[3], x[4], x[5], *field)[:2],
            )
        )
    rows = [[sympy.diff(h, xj) for xj in x] for h in gyro]
    for f, axes in vectors:  # the turned rows u·∂f/∂x, u held at the prior
        for u in axes:
            rows.append([sum(uk * sympy.diff(fk, xj) for uk, fk in zip(u, f, strict=True)) for xj in x])
    if heading != "magnetometer":
        rows.append([sympy.diff(x[5], xj) for xj in x])
    return [tuple(j for j in range(9) if not _vanishes(row[j], x[3:6], sympy)) for row in rows]
