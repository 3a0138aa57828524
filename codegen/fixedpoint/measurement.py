"""The EKF's measurement model in each group's format, written once: the predicted measurements
and the innovations ``nu``, as statements (:mod:`codegen.fixedpoint.expressions`) that the
integer model runs and the core's update prints.

They read the measurement ``z`` (each group's M format), the state ``x`` (X), the trigonometry
of the prior (``t.sphi``, ``t.cphi``, ``t.sth``, ``t.cth``: Q1.30) and, for the magnetometer,
the sine and cosine of the heading the update computes (``smag``, ``cmag`` less the
declination; ``spsi``, ``cpsi`` for the steady-state filter) and the field ``mag_n`` (Q1.30, in
units of its norm). A list marked per axis runs for ``i`` = 0, 1, 2 (a loop in C); ``hb`` is
where the heading's innovations start in ``nu``. What the C does between the lists (the
heading's sine and cosine, the gates of the components no state explains, the encoder's wrap)
is not arithmetic of this model.
"""

__all__ = [
    "ACCEL",
    "ACCEL_AXIS",
    "ACCEL_TURNED",
    "CORRECTION",
    "ENCODER",
    "GYRO_AXIS",
    "MAG_AXIS",
    "MAG_BODY",
    "MAG_FIELD_AXES",
    "MAG_LEVEL",
]

#: per axis: the rate gyro reads ω + b
GYRO_AXIS = (("nu[i]", ("sat", "z[i]", ("neg", ("sat", ("sh", "x[i]", "X_M_GYRO"), ("sh", "x[6 + i]", "X_M_GYRO"))))),)

#: the accelerometer, in g: the specific force [sin θ, -sin φ cos θ, -cos φ cos θ]
ACCEL = (
    ("sphi_cth", ("mul", "t.sphi", "t.cth", 30)),
    ("cphi_cth", ("mul", "t.cphi", "t.cth", 30)),
    ("pred[0]", "t.sth"),
    ("pred[1]", ("neg", "sphi_cth")),
    ("pred[2]", ("neg", "cphi_cth")),
)
#: per axis: its residual
ACCEL_AXIS = (("nu[3 + i]", ("sat", "z[3 + i]", ("neg", ("sh", "pred[i]", "T_M_ACC")))),)

#: the full filter's: the residual turned into the level frame, u_φ = [0, -cos φ, sin φ] and
#: u_θ = [cos θ, sin φ sin θ, cos φ sin θ]; ``nu_f`` along the specific force is gated, not fused
ACCEL_TURNED = (
    ("q_t nu_phi", ("sat", ("sh", ("add", ("prod", "t.sphi", "nu[5]"), ("neg", ("prod", "t.cphi", "nu[4]"))), 30))),
    (
        "q_t nu_f",
        (
            "sat",
            (
                "sh",
                (
                    "add",
                    ("prod", "t.sth", "nu[3]"),
                    ("neg", ("prod", "sphi_cth", "nu[4]")),
                    ("neg", ("prod", "cphi_cth", "nu[5]")),
                ),
                30,
            ),
        ),
    ),
    ("sphi_sth", ("mul", "t.sphi", "t.sth", 30)),
    ("cphi_sth", ("mul", "t.cphi", "t.sth", 30)),
    (
        "nu[4]",
        (
            "sat",
            (
                "sh",
                ("add", ("prod", "t.cth", "nu[3]"), ("prod", "sphi_sth", "nu[4]"), ("prod", "cphi_sth", "nu[5]")),
                30,
            ),
        ),
    ),
    ("nu[3]", "nu_phi"),
)

#: the full filter's magnetometer, in units of |m_n|: z turned into the level frame, t = Ry(θ) Rx(φ) z
MAG_LEVEL = (
    (
        "t0",
        (
            "sat",
            ("sh", ("add", ("prod", "t.cth", "z[6]"), ("prod", "sphi_sth", "z[7]"), ("prod", "cphi_sth", "z[8]")), 30),
        ),
    ),
    ("t1", ("sat", ("sh", ("add", ("prod", "t.cphi", "z[7]"), ("neg", ("prod", "t.sphi", "z[8]"))), 30))),
    (
        "t2",
        (
            "sat",
            (
                "sh",
                ("add", ("prod", "sphi_cth", "z[7]"), ("prod", "cphi_cth", "z[8]"), ("neg", ("prod", "t.sth", "z[6]"))),
                30,
            ),
        ),
    ),
)
#: then along the field's axes at ψ less the declination, (c, s): u1 = (-s, -c, 0) and
#: u2 = (MAG_V c, -MAG_V s, -MAG_H); ``nu_f`` along the field is gated, not fused
MAG_FIELD_AXES = (
    (
        "w",
        ("sat", ("sh", ("add", ("prod", "cmag", "t0"), ("neg", ("prod", "smag", "t1"))), 30)),
        "the horizontal reading along the field",
    ),
    ("nu[hb]", ("sat", ("sh", ("add", ("neg", ("prod", "smag", "t0")), ("neg", ("prod", "cmag", "t1"))), 30))),
    ("nu[hb + 1]", ("sat", ("sh", ("add", ("prod", "C.MAG_V", "w"), ("neg", ("prod", "C.MAG_H", "t2"))), 30))),
    (
        "nu_f",
        (
            "sat",
            ("sh", ("add", ("prod", "C.MAG_H", "w"), ("prod", "C.MAG_V", "t2")), 30),
            ("neg", ("sh", "ONE_T", "T_M_MAG")),
        ),
    ),
)

#: the steady-state filter's magnetometer, in units of |m_n|: the field in the body frame, R' m_n
MAG_BODY = (
    ("a0", ("sat", ("mul", "cpsi", "mag_n[0]", 30), ("mul", "spsi", "mag_n[1]", 30))),
    ("a1", ("sat", ("mul", "cpsi", "mag_n[1]", 30), ("neg", ("mul", "spsi", "mag_n[0]", 30)))),
    ("a2", "mag_n[2]"),
    ("b0", ("sat", ("mul", "t.cth", "a0", 30), ("neg", ("mul", "t.sth", "a2", 30)))),
    ("b2", ("sat", ("mul", "t.sth", "a0", 30), ("mul", "t.cth", "a2", 30))),
    ("c1", ("sat", ("mul", "t.cphi", "a1", 30), ("mul", "t.sphi", "b2", 30))),
    ("c2", ("sat", ("mul", "t.cphi", "b2", 30), ("neg", ("mul", "t.sphi", "a1", 30)))),
    ("pred[0]", "b0"),
    ("pred[1]", "c1"),
    ("pred[2]", "c2"),
)
#: per axis: its residual
MAG_AXIS = (("nu[hb + i]", ("sat", "z[6 + i]", ("neg", ("sh", "pred[i]", "T_M_MAG")))),)

#: the yaw encoder reads ψ (its innovation is then wrapped to [-π, π))
ENCODER = (("nu[hb]", ("sat", "z[6]", ("neg", ("sh", "x[5]", "X_M_ENC")))),)

#: the fixed filter's state correction, for i = 0..8: x <- x + S δ̃ (s_tab: the scales S)
CORRECTION = (("x[i]", ("sat", "x[i]", ("pmul", "s_tab[i]", "delta[i]", "SD_X"))),)
