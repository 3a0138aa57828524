"""The estimator's alignment, written once: the attitude from one accelerometer sample (and one
magnetometer sample), as statements (:mod:`codegen.fixedpoint.expressions`) that the integer
model runs and the core's ``<p>_ekf_align`` prints.

They read the measurement ``z`` (the measurement formats: specific force ``z[3..5]``, the field
``z[6..8]`` in units of the local field or the encoder's angle ``z[6]``) and set ``phi`` and
``th`` (the angle format, A), the heading ``psi`` (X) and the state's roll and pitch
``ekf->x[3]``, ``ekf->x[4]`` (X). Between the lists lie the sines and cosines of φ and θ
(``angle_sincos``, two results a call) and the heading's wrap into [-π, π), written beside them
in the template and the model.
"""

__all__ = ["HEADING_ENCODER", "HEADING_MAGNETOMETER", "LEVEL", "STATE"]

#: roll and pitch from the specific force's direction (the rig at rest: -g in the body frame)
LEVEL = (
    ("q_t phi", ("atan2", ("neg", "z[4]"), ("neg", "z[5]"))),
    ("q_t th", ("atan2", "z[3]", ("hypot", "z[4]", "z[5]"))),
)

#: the heading from the field turned into the level frame, against the declination
HEADING_MAGNETOMETER = (
    ("v1", ("sat", ("mul", "cphi", "z[7]", 30), ("neg", ("mul", "sphi", "z[8]", 30)))),
    ("v2", ("sat", ("mul", "sphi", "z[7]", 30), ("mul", "cphi", "z[8]", 30))),
    ("l0", ("sat", ("mul", "cth", "z[6]", 30), ("mul", "sth", "v2", 30))),
    ("psi", ("sat", "C.PSI_DECL", ("neg", ("atan2", "v1", "l0")))),
    ("psi", ("sat", ("sh", "psi", "A_TO_X"))),
)

#: the heading the encoder measures
HEADING_ENCODER = (("psi", ("sat", ("sh", "z[6]", "ENC_X"))),)

#: roll and pitch into the state's format
STATE = (
    ("ekf->x[3]", ("sat", ("sh", "phi", "A_TO_X"))),
    ("ekf->x[4]", ("sat", ("sh", "th", "A_TO_X"))),
)
