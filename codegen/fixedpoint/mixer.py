"""The mixer, eqs (11)-(14), written once: statements (:mod:`codegen.fixedpoint.expressions`) that
the integer model runs and the core's ``<p>_mix`` prints.

It works on normalised squared speeds σ = ω²/ω_max² (Q1.30). It reads the clamped demand
``u[0..2]`` (U); roll and pitch, which act on disjoint rotor pairs, are limited to the headroom
``HEAD`` around the mean first, and yaw gets what the four rotors still allow. It sets the rotor
commands ``out->cmd[i]`` (0..65535 over [Ω_min, Ω_max]), the achieved moments ``out->u_ach``
(U), the residual rotor speed ``out->omega_r`` (W) and the sign of each channel's cut
``out->sat`` (1 where the mixer lowered the demand, -1 where it raised it).
"""

from functools import cache

__all__ = ["HEAD", "OUTPUT", "ROTOR", "YAW", "room"]

#: the roll and pitch moments within their headroom, and each rotor's σ without yaw
HEAD = (
    ("raw[0]", ("pmul", "u[0]", "C.C_RP", "C_RP")),
    ("raw[1]", ("pmul", "u[1]", "C.C_RP", "C_RP")),
    ("raw[2]", ("pmul", "u[2]", "C.C_Y", "C_Y")),
    ("hr", ("clamp", "raw[0]", ("neg", "C.HEAD"), "C.HEAD")),
    ("hp", ("clamp", "raw[1]", ("neg", "C.HEAD"), "C.HEAD")),
    ("yw", "raw[2]"),
    ("s[0]", ("add", "C.M2", "hp")),
    ("s[1]", ("add", "C.M2", "hr")),
    ("s[2]", ("add", "C.M2", ("neg", "hp"))),
    ("s[3]", ("add", "C.M2", ("neg", "hr"))),
    ("up", "C.ONE_Q30"),
    ("down", "C.ONE_Q30"),
)


@cache
def room(i, yaw_sign):
    """Rotor ``i``'s limits on the yaw moment's room: a rotor whose yaw sign is + limits ``up`` by
    its headroom to 1 and ``down`` by its margin above ``LO2``, a rotor of sign - the other way round
    (built once for each rotor and sign, so that every core reuses its compiled function)."""
    first, second = ("up", "down") if yaw_sign > 0 else ("down", "up")
    return (
        ("q_t to_hi", ("add", "C.ONE_Q30", ("neg", f"s[{i}]"))),
        ("q_t to_lo", ("add", f"s[{i}]", ("neg", "C.LO2"))),
        (first, ("min", "to_hi", first), f"rotor {i + 1}, yaw sign {yaw_sign:+d}"),
        (second, ("min", "to_lo", second)),
    )


#: the yaw moment within the room the four rotors leave
YAW = (("yw", ("clamp", "yw", ("neg", "down"), "up")),)

#: rotor ``i`` (the C's loop): its σ with yaw, within [LO2, 1]; its speed; its command
ROTOR = (
    ("q_t si", ("clamp", ("add", "s[i]", ("imul", "yaw_sign[i]", "yw")), "C.LO2", "C.ONE_Q30")),
    ("om[i]", ("sqrt_unit", "si")),
    ("out->cmd[i]", ("to_cmd", ("prod", ("add", "om[i]", ("neg", "C.W_LO")), "C.CMD_SCALE"), "CMD_SCALE")),
)

#: the moments achieved, the residual rotor speed and where the mixer cut the demand
OUTPUT = (
    ("out->u_ach[0]", ("pmul", "hr", "C.C_RP_INV", "C_RP_INV")),
    ("out->u_ach[1]", ("pmul", "hp", "C.C_RP_INV", "C_RP_INV")),
    ("out->u_ach[2]", ("pmul", "yw", "C.C_Y_INV", "C_Y_INV")),
    (
        "out->omega_r",
        ("pmul", ("add", ("neg", "om[0]"), "om[1]", ("neg", "om[2]"), "om[3]"), "C.OMEGA_MAX", "OMEGA_MAX"),
    ),
    ("out->sat[0]", ("sign", "raw[0]", "hr")),
    ("out->sat[1]", ("sign", "raw[1]", "hp")),
    ("out->sat[2]", ("sign", "raw[2]", "yw")),
)
