"""The scaled measurement Jacobian rows h̃ that the EKF's update fuses, written once.

Each entry is an expression over the prior's trigonometry and the plan's constants. The integer
model evaluates it (:func:`evaluate`) and the render context prints it as C (:func:`to_c`), so
the model and the flight code compute each entry by the same operations. Which entries exist is
the model's answer, :func:`codegen.estimator.structure.measurement_pattern`; a test holds the
two equal.

Expressions
-----------
``"C.NAME"``
    The plan's constant ``NAME`` (``<P>_C_NAME`` in C).
``"name"``
    A quantity of the update, one of :data:`QUANTITIES`.
``("mul", a, b)``
    ``round(a b 2^-30)``, saturated: ``<p>_mul(a, b, 30)``.
``("neg", a)``
    ``-a``.
``("sat", a, b, ...)``
    The terms summed in 64 bits, then saturated to 32: ``<p>_sat((<p>_acc_t)a + b ...)``.
"""

from .kernels import rmul, sat32

__all__ = ["PER_AXIS", "QUANTITIES", "ROWS", "evaluate", "group_rows", "to_c"]

#: the update's quantities an entry reads, and their C spelling (all Q1.30)
QUANTITIES = {
    "sth": "t.sth",  # sin θ of the prior
    "cth": "t.cth",  # cos θ of the prior
    "smag": "smag",  # sin and cos of ψ less the declination
    "cmag": "cmag",
}

#: per group, its rows' entries: (scalar within the group, state, expression)
ROWS = {
    "GYRO": ((0, 0, "C.S_RATE_H"), (0, 6, "C.S_BIAS_H")),  # ω + b, per axis
    "ACC": (  # the residual along u_φ and u_θ (the level frame's tilt axes)
        (0, 3, ("mul", "cth", "C.S_TILT_H")),
        (1, 4, "C.S_TILT_H"),
    ),
    "MAG": (  # the reading along u1 = (-s, -c, 0) and u2 = (m_v c, -m_v s, -m_h) at ψ less the declination
        (0, 3, ("sat", ("neg", ("mul", "sth", "C.MH_H")), ("neg", ("mul", ("mul", "cth", "cmag"), "C.MV_H")))),
        (0, 4, ("mul", "smag", "C.MV_H")),
        (0, 5, "C.MH_H"),
        (1, 3, ("neg", ("mul", ("mul", "cth", "smag"), "C.S_FIELD_H"))),
        (1, 4, ("neg", ("mul", "cmag", "C.S_FIELD_H"))),
    ),
    "ENC": ((0, 5, "C.S_ANGLE_H"),),  # ψ
}

#: the groups whose entries repeat along their three axes: scalar i, state + i
PER_AXIS = frozenset({"GYRO"})


def evaluate(expr, quantities, consts, mul=rmul):
    """The integer value of ``expr``, with the update's ``quantities`` and the plan's ``consts``.

    ``mul(a, b, n)`` is the product kernel (the integer model passes its counted one).
    """
    if isinstance(expr, str):
        return consts[expr[2:]] if expr.startswith("C.") else quantities[expr]
    op, *args = expr
    vals = [evaluate(a, quantities, consts, mul) for a in args]
    if op == "mul":
        return mul(vals[0], vals[1], 30)
    if op == "neg":
        return -vals[0]
    if op == "sat":
        return sat32(sum(vals))
    raise ValueError(f"unknown Jacobian operation {op!r}")


def group_rows(name, scalars, quantities, consts, mul=rmul):
    """The ``scalars`` rows of group ``name``, evaluated: one list of the nine states' entries each."""
    rows = [[0] * 9 for _ in range(scalars)]
    for axis in range(scalars if name in PER_AXIS else 1):
        for scalar, state, expr in ROWS[name]:
            rows[scalar + axis][state + axis] = evaluate(expr, quantities, consts, mul)
    return rows


def to_c(expr, p):
    """``expr`` as a C expression of the core with prefix ``p``."""
    if isinstance(expr, str):
        return f"{p.upper()}_C_{expr[2:]}" if expr.startswith("C.") else QUANTITIES[expr]
    op, *args = expr
    if op == "mul":
        return f"{p}_mul({to_c(args[0], p)}, {to_c(args[1], p)}, 30)"
    if op == "neg":
        return f"-{to_c(args[0], p)}"
    if op == "sat":
        text = ""
        for k, a in enumerate(args):
            neg = not isinstance(a, str) and a[0] == "neg"
            term = to_c(a[1] if neg else a, p)
            if k == 0:
                text = f"{'-' if neg else ''}({p}_acc_t){term}"
            else:
                text += f" {'-' if neg else '+'} {term}"
        return f"{p}_sat({text})"
    raise ValueError(f"unknown Jacobian operation {op!r}")
