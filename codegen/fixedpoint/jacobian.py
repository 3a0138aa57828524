"""The scaled measurement Jacobian rows h̃ that the EKF's update fuses, written once.

Each entry is an expression (:mod:`codegen.fixedpoint.expressions`) over the prior's
trigonometry and the plan's constants: the integer model evaluates it (:func:`group_rows`) and
the render context prints it as C. Which entries exist is the model's answer,
:func:`codegen.estimator.structure.measurement_pattern`; a test holds the two equal, and the
entries to the model's rows.

The entries read ``t.sth``, ``t.cth`` (the prior's sin θ and cos θ) and, for the magnetometer,
``smag``, ``cmag`` (sin and cos of ψ less the declination), all Q1.30.
"""

import functools

from . import expressions

__all__ = ["PER_AXIS", "ROWS", "group_rows"]

#: per group, its rows' entries: (scalar within the group, state, expression)
ROWS = {
    "GYRO": ((0, 0, "C.S_RATE_H"), (0, 6, "C.S_BIAS_H")),  # ω + b, per axis
    "ACC": (  # the residual along u_φ and u_θ (the level frame's tilt axes)
        (0, 3, ("mul", "t.cth", "C.S_TILT_H", 30)),
        (1, 4, "C.S_TILT_H"),
    ),
    "MAG": (  # the reading along u1 = (-s, -c, 0) and u2 = (m_v c, -m_v s, -m_h) at ψ less the declination
        (
            0,
            3,
            (
                "sat",
                ("neg", ("mul", "t.sth", "C.MH_H", 30)),
                ("neg", ("mul", ("mul", "t.cth", "cmag", 30), "C.MV_H", 30)),
            ),
        ),
        (0, 4, ("mul", "smag", "C.MV_H", 30)),
        (0, 5, "C.MH_H"),
        (1, 3, ("neg", ("mul", ("mul", "t.cth", "smag", 30), "C.S_FIELD_H", 30))),
        (1, 4, ("neg", ("mul", "cmag", "C.S_FIELD_H", 30))),
    ),
    "ENC": ((0, 5, "C.S_ANGLE_H"),),  # ψ
}

#: the groups whose entries repeat along their three axes: scalar i, state + i
PER_AXIS = frozenset({"GYRO"})


def group_rows(name, scalars, values, consts, k=expressions.INTEGER):
    """The ``scalars`` rows of group ``name``, evaluated: one list of the nine states' entries each.

    ``values`` holds the quantities the entries read; ``k`` the kernels
    (:class:`~codegen.fixedpoint.expressions.Kernels`).
    """
    statements, places = _statements(name, scalars)
    expressions.run(statements, values, consts, {}, k)
    rows = [[0] * 9 for _ in range(scalars)]
    for (target, _), (row, state) in zip(statements, places, strict=True):
        rows[row][state] = values[target]
    return rows


@functools.cache
def _statements(name, scalars):
    """Group ``name``'s entries as statements (one a target ``h~ROW_STATE``) and their places."""
    entries = [
        ((scalar + axis, state + axis), expr)
        for axis in range(scalars if name in PER_AXIS else 1)
        for scalar, state, expr in ROWS[name]
    ]
    return tuple((f"h~{r}_{c}", e) for (r, c), e in entries), tuple(place for place, _ in entries)
