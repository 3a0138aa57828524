"""The names of the fixed-point plan, declared once: formats, constants, shifts and tables.

:class:`~codegen.fixedpoint.plan.FixedPlan` refuses any other name, when it is set and when it
is read, and the templates reach the plan's macros only through maps built from the plan, so a
misspelt name fails at generation with a message that names it. A measurement group's names are
written out in full in :data:`GROUP_KEYS` (``KV_GYRO``, ``GATE_L_MAG``, ...), and code reaches
them as a group's :class:`GroupKeys` fields, so each use of one is found by its name. A control
axis's names (roll, pitch, yaw) are written out the same way, in :data:`AXIS_KEYS`.
"""

from dataclasses import dataclass

__all__ = [
    "ARRAYS",
    "AXIS_KEYS",
    "CONSTANTS",
    "FORMATS",
    "GROUPS",
    "GROUP_KEYS",
    "SHIFTS",
    "AxisKeys",
    "GroupKeys",
    "declared",
]

GROUPS = ("GYRO", "ACC", "MAG", "ENC")  #: measurement groups, in update order (MAG or ENC)


@dataclass(frozen=True)
class GroupKeys:
    """The plan's names of one measurement group: formats, its constant, shifts and tables."""

    m: str  #: format: measurement
    h: str  #: format: scaled measurement Jacobian row
    v: str  #: format: v = P h
    s: str  #: format: innovation variance s = hᵀ v + r
    k: str  #: format: gain k = v / s
    inv: str  #: format 1/s, and the shift 2^30 / s -> that format
    ks: str  #: format: steady-state gain
    r: str  #: constant: measurement variance
    hd: str  #: shift: h · δ -> M
    ph: str  #: shift: P h -> V
    hv: str  #: shift: hᵀ v -> S
    vinv: str  #: shift: v × 1/s -> K
    km: str  #: shift: k × innovation -> D
    kv: str  #: shift: k vᵀ products -> P
    gate_l: str  #: shift: innovation² side of the gate
    gate_r: str  #: shift: gate² s side of the gate
    x_m: str  #: shift: state -> M (gyro, encoder)
    t_m: str  #: shift: unit vector -> M (accelerometer, magnetometer)
    ksm: str  #: shift: steady-state gain × innovation -> D
    kss: str  #: table: steady-state gain
    sss: str  #: table: steady-state innovation variance


@dataclass(frozen=True)
class AxisKeys:
    """The plan's names of one control axis: its constants and shifts."""

    kappa: str  #: constant: input effectiveness, per N·m
    kappa_xd: str  #: shift: κ × moment -> XD
    u_lim: str  #: constant: moment limit
    i_max: str  #: constant: integrator limit
    acc_u: str  #: shift: the control law's accumulator -> U


#: the control axes' plan names, roll, pitch and yaw, each written out
AXIS_KEYS = (
    AxisKeys(kappa="KAPPA_X", kappa_xd="KAPPA_X_XD", u_lim="U_LIM_0", i_max="I_MAX_0", acc_u="ACC_U_0"),
    AxisKeys(kappa="KAPPA_Y", kappa_xd="KAPPA_Y_XD", u_lim="U_LIM_1", i_max="I_MAX_1", acc_u="ACC_U_1"),
    AxisKeys(kappa="KAPPA_Z", kappa_xd="KAPPA_Z_XD", u_lim="U_LIM_2", i_max="I_MAX_2", acc_u="ACC_U_2"),
)

#: every measurement group's plan names, each written out
GROUP_KEYS = {
    "GYRO": GroupKeys(
        m="M_GYRO",
        h="H_GYRO",
        v="V_GYRO",
        s="S_GYRO",
        k="K_GYRO",
        inv="INV_GYRO",
        ks="KS_GYRO",
        r="R_GYRO",
        hd="HD_GYRO",
        ph="PH_GYRO",
        hv="HV_GYRO",
        vinv="VINV_GYRO",
        km="KM_GYRO",
        kv="KV_GYRO",
        gate_l="GATE_L_GYRO",
        gate_r="GATE_R_GYRO",
        x_m="X_M_GYRO",
        t_m="T_M_GYRO",
        ksm="KSM_GYRO",
        kss="KSS_GYRO",
        sss="SSS_GYRO",
    ),
    "ACC": GroupKeys(
        m="M_ACC",
        h="H_ACC",
        v="V_ACC",
        s="S_ACC",
        k="K_ACC",
        inv="INV_ACC",
        ks="KS_ACC",
        r="R_ACC",
        hd="HD_ACC",
        ph="PH_ACC",
        hv="HV_ACC",
        vinv="VINV_ACC",
        km="KM_ACC",
        kv="KV_ACC",
        gate_l="GATE_L_ACC",
        gate_r="GATE_R_ACC",
        x_m="X_M_ACC",
        t_m="T_M_ACC",
        ksm="KSM_ACC",
        kss="KSS_ACC",
        sss="SSS_ACC",
    ),
    "MAG": GroupKeys(
        m="M_MAG",
        h="H_MAG",
        v="V_MAG",
        s="S_MAG",
        k="K_MAG",
        inv="INV_MAG",
        ks="KS_MAG",
        r="R_MAG",
        hd="HD_MAG",
        ph="PH_MAG",
        hv="HV_MAG",
        vinv="VINV_MAG",
        km="KM_MAG",
        kv="KV_MAG",
        gate_l="GATE_L_MAG",
        gate_r="GATE_R_MAG",
        x_m="X_M_MAG",
        t_m="T_M_MAG",
        ksm="KSM_MAG",
        kss="KSS_MAG",
        sss="SSS_MAG",
    ),
    "ENC": GroupKeys(
        m="M_ENC",
        h="H_ENC",
        v="V_ENC",
        s="S_ENC",
        k="K_ENC",
        inv="INV_ENC",
        ks="KS_ENC",
        r="R_ENC",
        hd="HD_ENC",
        ph="PH_ENC",
        hv="HV_ENC",
        vinv="VINV_ENC",
        km="KM_ENC",
        kv="KV_ENC",
        gate_l="GATE_L_ENC",
        gate_r="GATE_R_ENC",
        x_m="X_M_ENC",
        t_m="T_M_ENC",
        ksm="KSM_ENC",
        kss="KSS_ENC",
        sss="SSS_ENC",
    ),
}

#: signal formats (fractional bits): name -> what the format holds
FORMATS = {
    "X": "state: rates rad/s, angles rad, biases rad/s",
    "T": "sin, cos, unit vectors",
    "A": "angles into sin/cos and out of atan2, rad",
    "REF": "attitude references, rad",
    "SEC": "1/cos(theta), tan(theta), 1/cos^2",
    "U": "moments, N·m",
    "W": "rotor speeds and residual speed, rad/s",
    "RR": "product of two rates, rad²/s²",
    "RW": "rate times residual speed, rad²/s²",
    "XD": "state derivatives",
    "J": "process Jacobian",
    "P": "scaled covariance S⁻¹ P S⁻¹",
    "CE": "Ts s_k / s_j",
    "E": "Ts S⁻¹ J S",
    "D": "scaled state correction",
    "I": "integral of the angle error, rad·s",
}
GROUP_FORMATS = {  # by GroupKeys field
    "m": "measurement",
    "h": "scaled measurement Jacobian row",
    "v": "v = P h",
    "s": "innovation variance s = hᵀ v + r",
    "k": "gain k = v / s",
    "inv": "1/s",
    "ks": "steady-state gain",
}

#: integer constants: name -> what it is (its value and format are printed beside it)
CONSTANTS = {
    **{n: "model coefficient of eqs (15)-(17)" for n in ("ALPHA1", "ALPHA2", "BETA1", "BETA2", "GAMMA1")},
    "TS": "control period, s",
    "TILT": "roll and pitch limit of the stand, rad",
    "PI": "π in the state format",
    "TWO_PI": "2π in the state format",
    "ERR_LIM": "the largest angle error the control law admits (π + 8 rad: a wrapped angle minus any reference)",
    "P_MAX": "scaled covariance ceiling",
    "P_FLOOR": "scaled covariance floor (LSB)",
    "P_ONE": "1 in the covariance format",
    "GATE2": "innovation gate², σ²",
    "S_RATE_H": "gyro row entry of the rate (its scale)",
    "S_BIAS_H": "gyro row entry of the bias (its scale)",
    "S_ANGLE_H": "encoder row entry of the yaw angle (its scale)",
    "S_TILT_H": "level-frame accelerometer row entry of pitch (its scale; roll's is cos θ times it)",
    "PSI_DECL": "declination of the local field, rad",
    "MAG_H": "horizontal part of the local field / |field|",
    "MAG_V": "down part of the local field / |field|",
    "S_FIELD_H": "field-axes magnetometer row scale (the angles' scale)",
    "MH_H": "field-axes magnetometer row entry of yaw (MAG_H times the angles' scale)",
    "MV_H": "MAG_V times the angles' scale, in the field-axes magnetometer rows",
    "GYRO_LSB": "gyro LSB, rad/s",
    "ACC_LSB": "accelerometer LSB, g",
    "MAG_LSB": "magnetometer LSB, |field|",
    "ENC_LSB": "yaw encoder count, rad",
    "PI_ENC": "π in the encoder's measurement format",
    "TS_I": "control period for the integrators, s",
    "M2": "(Ω_mean / Ω_max)²",
    "LO2": "(Ω_min / Ω_max)²",
    "ONE_Q30": "largest Q1.30 value below 1",
    "HEAD": "headroom of σ around the mean speed",
    "C_RP": "1 / (2 b d_cg Ω_max²)",
    "C_Y": "1 / (4 d Ω_max²)",
    "C_RP_INV": "2 b d_cg Ω_max²",
    "C_Y_INV": "4 d Ω_max²",
    "W_LO": "Ω_min / Ω_max",
    "CMD_SCALE": "65535 / (1 - Ω_min / Ω_max)",
    "OMEGA_MAX": "Ω_max, rad/s",
}
GROUP_CONSTANTS = {"r": "measurement variance"}  # by GroupKeys field
AXIS_CONSTANTS = {  # by AxisKeys field
    "kappa": "input effectiveness, per N·m",
    "u_lim": "moment limit, N·m",
    "i_max": "integrator limit, rad·s",
}

#: shifts (signed bit counts, negative = left): name -> the conversion it makes
SHIFTS = {
    "RR": "rate × rate -> RR",
    "RW": "rate × residual speed -> RW",
    **{f"{n}_XD": f"{n} × product -> XD" for n in ("ALPHA1", "ALPHA2", "BETA1", "BETA2", "GAMMA1")},
    **{f"{n}_J": f"{n} × state -> J" for n in ("ALPHA1", "ALPHA2", "BETA1", "BETA2", "GAMMA1")},
    "X_XD": "rate × trig -> XD",
    "X_TO_XD": "X -> XD",
    "TS_X": "XD × Ts -> X",
    "X_TO_A": "X -> A",
    "A_TO_X": "A -> X",
    "REF_TO_X": "REF -> X",
    "SEC_DIV": "1 / cos -> SEC",
    "T_SEC_J": "trig × SEC -> J",
    "XD_SEC_J": "XD × SEC -> J",
    "T_J": "trig -> J",
    "XD_J": "XD -> J",
    "XD_T_XD": "XD × trig -> XD",
    "SEC_SEC": "× SEC, keeping the format",
    "CE_E": "J × CE -> E",
    "SD_X": "S × D -> X",
    "GYRO_LSB": "counts × LSB -> M_GYRO",
    "ACC_LSB": "counts × LSB -> M_ACC",
    "MAG_LSB": "counts × LSB -> M_MAG",
    "ENC_LSB": "counts × LSB -> M_ENC",
    "ENC_X": "M_ENC -> X",
    "TS_I": "angle error × Ts -> I",
    "C_RP": "moment -> σ (roll, pitch)",
    "C_Y": "moment -> σ (yaw)",
    "C_RP_INV": "σ -> moment (roll, pitch)",
    "C_Y_INV": "σ -> moment (yaw)",
    "CMD_SCALE": "speed -> rotor command",
    "OMEGA_MAX": "speed ratio -> W",
}
GROUP_SHIFTS = {  # by GroupKeys field
    "hd": "h · δ -> M",
    "ph": "P h -> V",
    "hv": "hᵀ v -> S",
    "inv": "2^30 / s -> INV",
    "vinv": "v × 1/s -> K",
    "km": "k × innovation -> D",
    "kv": "k vᵀ products -> P",
    "gate_l": "innovation² side of the gate",
    "gate_r": "gate² s side of the gate",
    "x_m": "state -> M (gyro, encoder)",
    "t_m": "unit vector -> M (accelerometer, magnetometer)",
    "ksm": "steady-state gain × innovation -> D",
}
AXIS_SHIFTS = {"kappa_xd": "κ × moment -> XD", "acc_u": "controller accumulator -> U"}  # by AxisKeys field

#: tables: name -> what they hold
ARRAYS = {
    "CE": "Ts s_k / s_j",
    "Q_DIAG": "scaled process noise",
    "S": "state scaling S (initial std)",
    "MAG_N": "local field / |field|",
    "K": "controller gains, rows roll, pitch, yaw",
    "K_LIM": "largest magnitude of each gain a gain set may carry (the proofs hold up to it)",
    "K_LS": "left shift aligning each gain product to its accumulator",
    "KI_SIGN": "sign of each integral gain",
    "YAW_SIGN": "rotor signs of the yaw moment",
}
GROUP_ARRAYS = {"kss": "steady-state gain", "sss": "steady-state innovation variance"}  # by GroupKeys field


def _expand(plain, per_group, per_axis=None):
    names = dict(plain)
    names.update({getattr(GROUP_KEYS[g], k): f"{v} ({g})" for k, v in per_group.items() for g in GROUPS})
    names.update({getattr(a, k): v for k, v in (per_axis or {}).items() for a in AXIS_KEYS})
    return names


_DECLARED = {
    "format": _expand(FORMATS, GROUP_FORMATS),
    "constant": _expand(CONSTANTS, GROUP_CONSTANTS, AXIS_CONSTANTS),
    "shift": _expand(SHIFTS, GROUP_SHIFTS, AXIS_SHIFTS),
    "table": _expand(ARRAYS, GROUP_ARRAYS),
}


def declared(kind):
    """``{name: description}`` of every declared name of ``kind`` (format, constant, shift, table)."""
    return _DECLARED[kind]
