"""The EKF's process model in the plan's formats, written once: the derivatives of eqs (15)-(20)
and their Jacobian's analytic non-zeros, as statements (:mod:`codegen.fixedpoint.expressions`)
that the integer model runs and the core's predict prints.

They read the state's rates ``p``, ``q``, ``r`` (the X format), the achieved moments ``u[0..2]``
(U), the residual rotor speed ``omega_r`` (W) and the trigonometry of φ and θ (``t.sphi``,
``t.cphi``, ``t.sth``, ``t.tan``, ``t.sec``: Q1.30, the secant and tangent in SEC). The
derivatives ``xd[0..5]`` are in XD, the Jacobian ``J`` (6×6, row-major) in J. Which entries of
J the covariance predict reads is the model's answer
(:func:`codegen.estimator.structure.jacobian_pattern`); every one of those is set here.
"""

__all__ = ["DERIVATIVES", "EULER", "E_ENTRY", "JACOBIAN"]

#: ẋ: the rigid body with the rotors' gyroscopic term, then the ZYX kinematics (w = q sφ + r cφ)
DERIVATIVES = (
    ("qr", ("mul", "q", "r", "RR")),
    ("pr", ("mul", "p", "r", "RR")),
    ("pq", ("mul", "p", "q", "RR")),
    ("qw", ("mul", "q", "omega_r", "RW")),
    ("pw", ("mul", "p", "omega_r", "RW")),
    (
        "xd[0]",
        (
            "sat",
            ("pmul", "C.ALPHA1", "qr", "ALPHA1_XD"),
            ("pmul", "C.ALPHA2", "qw", "ALPHA2_XD"),
            ("pmul", "C.KAPPA_X", "u[0]", "KAPPA_X_XD"),
        ),
    ),
    (
        "xd[1]",
        (
            "sat",
            ("pmul", "C.BETA1", "pr", "BETA1_XD"),
            ("neg", ("pmul", "C.BETA2", "pw", "BETA2_XD")),
            ("pmul", "C.KAPPA_Y", "u[1]", "KAPPA_Y_XD"),
        ),
    ),
    ("xd[2]", ("sat", ("pmul", "C.GAMMA1", "pq", "GAMMA1_XD"), ("pmul", "C.KAPPA_Z", "u[2]", "KAPPA_Z_XD"))),
    ("w", ("sat", ("mul", "q", "t.sphi", "X_XD"), ("mul", "r", "t.cphi", "X_XD"))),
    ("dw", ("sat", ("mul", "q", "t.cphi", "X_XD"), ("neg", ("mul", "r", "t.sphi", "X_XD")))),
    ("xd[3]", ("sat", ("sh", "p", "X_TO_XD"), ("mul", "w", "t.tan", "SEC_SEC"))),
    ("xd[4]", "dw"),
    ("xd[5]", ("mul", "w", "t.sec", "SEC_SEC")),
)

#: ∂ẋ/∂x at its analytic non-zeros, J[6 i + j] = ∂ẋ_i/∂x_j (sec² = 1 + tan²)
JACOBIAN = (
    ("sec2", ("mul", "t.sec", "t.sec", "SEC_SEC")),
    ("J[1]", ("sat", ("pmul", "C.ALPHA1", "r", "ALPHA1_J"), ("pmul", "C.ALPHA2", "omega_r", "ALPHA2_J"))),
    ("J[2]", ("pmul", "C.ALPHA1", "q", "ALPHA1_J")),
    ("J[6]", ("sat", ("pmul", "C.BETA1", "r", "BETA1_J"), ("neg", ("pmul", "C.BETA2", "omega_r", "BETA2_J")))),
    ("J[8]", ("pmul", "C.BETA1", "p", "BETA1_J")),
    ("J[12]", ("pmul", "C.GAMMA1", "q", "GAMMA1_J")),
    ("J[13]", ("pmul", "C.GAMMA1", "p", "GAMMA1_J")),
    ("J[18]", ("sat", ("sh", "ONE_T", "T_J"))),
    ("J[19]", ("mul", "t.sphi", "t.tan", "T_SEC_J")),
    ("J[20]", ("mul", "t.cphi", "t.tan", "T_SEC_J")),
    ("J[21]", ("mul", "dw", "t.tan", "XD_SEC_J")),
    ("J[22]", ("mul", "w", "sec2", "XD_SEC_J")),
    ("J[25]", ("sat", ("sh", "t.cphi", "T_J"))),
    (
        "J[26]",
        ("sat", ("neg", ("sh", "t.sphi", "T_J"))),
        "negated before the saturation: -INT32_MIN is not an int32",
    ),
    ("J[27]", ("sat", ("neg", ("sh", "w", "XD_J")))),
    ("J[31]", ("mul", "t.sphi", "t.sec", "T_SEC_J")),
    ("J[32]", ("mul", "t.cphi", "t.sec", "T_SEC_J")),
    ("J[33]", ("mul", "dw", "t.sec", "XD_SEC_J")),
    ("wsth", ("mul", "w", "t.sth", "XD_T_XD")),
    ("J[34]", ("mul", "wsth", "sec2", "XD_SEC_J")),
)

#: the Euler step of the dynamic states, for i = 0..5: x <- x + Ts ẋ
EULER = (("x[i]", ("sat", "x[i]", ("pmul", "xd[i]", "C.TS", "TS_X"))),)

#: E = Ts S⁻¹ J S at each non-zero k of J, with the table ce[k] of Ts s_j / s_i (E's format)
E_ENTRY = (("E[k]", ("pmul", "J[k]", "ce[k]", "CE_E")),)
