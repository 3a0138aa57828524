"""Quantise: Q formats, integer constants and shifts of the fixed-point core, with proofs.

Every signal gets a Q format chosen from its declared or derived range times the spec's
margin (``frac = 30 - floor(log2(bound * margin))``, so ``|value| < 2^(31-frac)``); every
constant gets the most fractional bits that fit int32. Every product, accumulation and
narrowing of the core is listed in :attr:`FixedPlan.bounds` with its worst case from
interval analysis and the bits to spare; a negative margin raises
:class:`QuantizationError`. The same plan drives the C templates and the bit-exact model
(:mod:`codegen.fixedpoint.bitexact`), so the two cannot disagree on a format.

:func:`quantize` is these steps, in order: ranges, process model, covariance scaling,
measurement groups, sensor boundary, then the steady-state gain (if chosen), the controller
and the mixer. All angles in rad, rates rad/s, moments N·m.
"""

import math
from dataclasses import dataclass

import numpy as np

from ..estimator import steady_state
from ..estimator.structure import jacobian_pattern, measurement_pattern
from ..model import YAW_SIGN
from . import keys
from .kernels import q
from .plan import Const, FixedPlan, MeasurementGroup, QuantizationError, const_frac, frac_for

__all__ = ["FixedPlan", "QuantizationError", "frac_for", "quantize"]

P_MAX = 2.0  # scaled covariance ceiling: no state more uncertain than 2x its initial variance
P_FLOOR_LSB = 16
MIN_P_RESOLUTION_BITS = 8
REF_FRAC = 28  # interface: attitude references and estimates in Q3.28 rad
TRIG_FRAC = 30
ANGLE_FRAC = 28  # input of sin/cos and output of atan2


@dataclass(frozen=True)
class _Ranges:
    """The worst cases the later steps choose their formats from."""

    jacobian: float  #: largest entry of the process Jacobian
    margin: float  #: the spec's range margin


def quantize(design, ekf, controller="game"):
    """Build the :class:`FixedPlan` of a feasible ``design`` and its ``ekf`` design.

    Raises
    ------
    QuantizationError
        Where a range cannot be represented or a resolution would be too coarse.
    """
    spec = design.spec
    cg = spec.codegen
    if cg is None:
        raise QuantizationError(f"{spec.path}: codegen: missing key: generating C needs a [codegen] table")
    if controller not in ("game", "lqr"):
        raise QuantizationError(f"controller must be 'game' or 'lqr', got {controller!r}")
    plan = FixedPlan(prefix=cg.prefix, heading=ekf.heading, ekf_kind=ekf.kind, controller=controller)
    plan.jacobian_nz = [list(r) for r in jacobian_pattern(design.model)]
    plan.h_nz = [list(r) for r in measurement_pattern(ekf.heading, spec.sensors.mag.field_ned)]
    rg = _ranges(plan, design)
    _process_model(plan, design)
    S = _covariance_scaling(plan, ekf, rg)
    groups = _measurement_groups(plan, spec, ekf, S, rg)
    _sensor_boundary(plan, spec, ekf, S, groups)
    if ekf.kind == "steady_state":
        _steady_gain(plan, ekf, S, groups, rg.margin)
    _controller(plan, design, rg.margin, controller)
    _mixer(plan, design.model, rg.margin)
    return plan


def _ranges(plan, design):
    """Formats of the signals from the declared ranges: the state, trig, moments, speeds, products
    of rates, derivatives and the Jacobian."""
    spec, m, mg = design.spec, design.model, design.spec.codegen.margin
    s = spec.sensors
    R = s.gyro.range  # rad/s
    u_lim = m.moment_limits
    omega_r_max = 2.0 * (m.omega_max - m.omega_min)
    tilt = spec.codegen.tilt_limit
    sec_max, tan_max = 1 / math.cos(tilt), math.tan(tilt)
    plan.f["X"] = min(frac_for(max(R, math.pi), mg), ANGLE_FRAC)
    plan.f["T"] = TRIG_FRAC
    plan.f["A"] = ANGLE_FRAC
    plan.f["REF"] = REF_FRAC
    plan.signal("SEC", max(sec_max**2, tan_max, sec_max), mg)
    plan.signal("U", u_lim.max(), mg)
    plan.signal("W", omega_r_max, mg)  # rotor speeds and Ω_r, rad/s
    plan.signal("RR", R * R, mg)  # products of two rates
    plan.signal("RW", R * omega_r_max, mg)  # rate times Ω_r
    a1, a2 = abs(m.alpha1), abs(m.alpha2)
    b1, b2, g1 = abs(m.beta1), abs(m.beta2), abs(m.gamma1)
    k = m.kappa
    rate_dot = max(
        a1 * R * R + a2 * R * omega_r_max + k[0] * u_lim[0],
        b1 * R * R + b2 * R * omega_r_max + k[1] * u_lim[1],
        g1 * R * R + k[2] * u_lim[2],
    )
    w_max = math.sqrt(2) * R
    angle_dot = max(R + w_max * tan_max, w_max * sec_max, w_max)
    plan.signal("XD", max(rate_dot, angle_dot), mg)
    j_max = max(
        a1 * R + a2 * omega_r_max,
        b1 * R + b2 * omega_r_max,
        g1 * R,
        1.0,
        tan_max,
        sec_max,
        w_max * tan_max,
        w_max * sec_max**2,
        w_max,
    )
    plan.signal("J", j_max, mg)
    fx = plan.f["X"]
    plan.bound("state", max(R, math.pi) * 2.0**fx, 31, "rates, angles and biases in one format")
    if 2.0**-fx > s.gyro.resolution / 16:
        raise QuantizationError(f"state LSB 2^-{fx} is coarser than 1/16 of the gyro LSB {s.gyro.resolution:g}")
    return _Ranges(j_max, mg)


def _process_model(plan, design):
    """The model's constants, eqs (15)-(20), and the shifts of the derivatives and the Jacobian."""
    spec, m = design.spec, design.model
    fx, fxd, fj, fsec, fw = plan.f["X"], plan.f["XD"], plan.f["J"], plan.f["SEC"], plan.f["W"]
    k = m.kappa
    for name, val in (
        ("ALPHA1", m.alpha1),
        ("ALPHA2", m.alpha2),
        ("BETA1", m.beta1),
        ("BETA2", m.beta2),
        ("GAMMA1", m.gamma1),
        *((a.kappa, ka) for a, ka in zip(keys.AXIS_KEYS, k, strict=True)),
    ):
        plan.const(name, val)
    plan.const("TS", spec.control.Ts)
    plan.const("TILT", spec.codegen.tilt_limit, fx)
    plan.const("PI", math.pi, fx)
    plan.const("TWO_PI", 2 * math.pi, fx)
    c = plan.c
    plan.shift("RR", 2 * fx - plan.f["RR"])
    plan.shift("RW", fx + fw - plan.f["RW"])
    for name, shift, fin in (
        ("ALPHA1", "ALPHA1_XD", "RR"),
        ("BETA1", "BETA1_XD", "RR"),
        ("GAMMA1", "GAMMA1_XD", "RR"),
        ("ALPHA2", "ALPHA2_XD", "RW"),
        ("BETA2", "BETA2_XD", "RW"),
    ):
        plan.shift(shift, c[name].frac + plan.f[fin] - fxd, by=c[name])
    for a in keys.AXIS_KEYS:
        plan.shift(a.kappa_xd, c[a.kappa].frac + plan.f["U"] - fxd, by=c[a.kappa])
    plan.shift("X_XD", fx + TRIG_FRAC - fxd)  # rate * trig -> XD
    plan.shift("X_TO_XD", fx - fxd)
    plan.shift("TS_X", c["TS"].frac + fxd - fx, by=c["TS"])
    plan.shift("X_TO_A", fx - ANGLE_FRAC)  # <= 0: left shift
    plan.shift("A_TO_X", ANGLE_FRAC - fx)
    plan.shift("REF_TO_X", REF_FRAC - fx)
    plan.shift("SEC_DIV", fsec)  # sec = 2^30 << SEC_DIV / cos
    for name, shift, fin in (
        ("ALPHA1", "ALPHA1_J", fx),
        ("BETA1", "BETA1_J", fx),
        ("GAMMA1", "GAMMA1_J", fx),
        ("ALPHA2", "ALPHA2_J", fw),
        ("BETA2", "BETA2_J", fw),
    ):
        plan.shift(shift, c[name].frac + fin - fj, by=c[name])
    plan.shift("T_SEC_J", TRIG_FRAC + fsec - fj)
    plan.shift("XD_SEC_J", fxd + fsec - fj)
    plan.shift("T_J", TRIG_FRAC - fj)
    plan.shift("XD_J", fxd - fj)
    plan.shift("XD_T_XD", TRIG_FRAC)  # XD * trig -> XD
    plan.shift("SEC_SEC", fsec)


def _covariance_scaling(plan, ekf, rg):
    """The scaled covariance ``S⁻¹ P S⁻¹`` (Q2.29, S the initial standard deviations), the
    prediction's ``E = Ts S⁻¹ J S`` with its guard bits, and the check that the steady-state
    covariance keeps enough resolution. Returns S."""
    S = np.sqrt(ekf.p0_diag)
    plan.f["P"] = frac_for(P_MAX)  # Q2.29 with P_MAX = 2
    fp, fj = plan.f["P"], plan.f["J"]
    plan.const("P_MAX", P_MAX, fp)
    plan.c["P_FLOOR"] = Const(P_FLOOR_LSB, fp, P_FLOOR_LSB / 2.0**fp)
    plan.const("P_ONE", 1.0, fp)
    # E = Ts S⁻¹ J S on the 6x6 block
    CE = np.array([[ekf.Ts * S[kk] / S[jj] for kk in range(6)] for jj in range(6)])
    plan.f["CE"] = const_frac(CE.max())
    plan.array("CE", CE, plan.f["CE"])
    e_max = rg.jacobian * CE.max()
    fe = frac_for(e_max, rg.margin)
    # guard bits so that the 6-term sums of E·P and M·Eᵀ fit int64
    while 6 * e_max * 2.0**fe * (2 * P_MAX) * 2.0**fp >= 2.0**62:
        fe -= 1
    plan.f["E"] = fe
    plan.shift("CE_E", plan.f["CE"] + fj - fe, by=plan.arrays["CE"])
    plan.mac_bound("E·P accumulator", 6, fe, e_max, fp, 2 * P_MAX, "covariance predict, M = P + E P")
    plan.array("Q_DIAG", ekf.q_diag / S**2, fp)
    plan.array("S", S, const_frac(S.max()))
    post = np.diag(steady_state(ekf).P_post) / S**2
    res_bits = math.log2(max(np.min(post) * 2.0**fp, 1.0))
    if res_bits < MIN_P_RESOLUTION_BITS:
        worst = int(np.argmin(post))
        raise QuantizationError(
            f"the EKF covariance of state {worst} settles at {np.min(post) * 2.0**fp:.3g} LSB of Q2.29 "
            f"(needs >= 2^{MIN_P_RESOLUTION_BITS}): lower estimator.initial_std_* towards the "
            "steady-state uncertainty (the firmware aligns attitude from the first sample)"
        )
    return S


def _group_table(spec, ekf, S):
    """The measurement groups in update order: size (``n`` measurements, of which the full filter
    fuses ``scalars``), range, Jacobian-row bounds and variance, as :class:`MeasurementGroup`.

    The full filter fuses the accelerometer's residual turned into the level frame, and the
    magnetometer's turned into the field's axes (:meth:`~codegen.estimator.ekf.EkfDesign.fused`):
    two scalars each, each innovation a unit vector's product with the residual, within √3 of the
    axes' range, as is the component along the predicted vector that is gated and not fused.
    """
    s = spec.sensors
    g, fnorm, R = s.gravity, np.linalg.norm(s.mag.field_ned), s.gyro.range
    s_rate, s_ang, s_bias = S[0], S[3], S[6]
    full = ekf.kind == "ekf"
    acc_range, mag_range = s.accel.range / g + 1.0, s.mag.range / fnorm + 1.0
    turned = math.sqrt(3) if full else 1.0
    groups = [
        MeasurementGroup(
            name="GYRO",
            n=3,
            scalars=3,
            z_range=2 * max(R, math.pi),
            h_max=max(s_rate, s_bias),
            h_l1=s_rate + s_bias,
            r=float(ekf.r_gyro[0]),
        ),
        MeasurementGroup(
            name="ACC",
            n=3,
            scalars=2 if full else 3,
            z_range=turned * acc_range,
            h_max=s_ang,
            h_l1=s_ang if full else 2 * s_ang,
            r=float(ekf.r_accel[0]) / g**2,
        ),
    ]
    if ekf.heading == "magnetometer":
        groups.append(
            MeasurementGroup(
                name="MAG",
                n=3,
                scalars=2 if full else 3,
                z_range=turned * mag_range,
                h_max=s_ang,
                h_l1=3 * s_ang,
                r=float(ekf.r_heading[0]) / fnorm**2,
            )
        )
    else:
        groups.append(
            MeasurementGroup(
                name="ENC", n=1, scalars=1, z_range=2 * math.pi, h_max=s_ang, h_l1=s_ang, r=float(ekf.r_heading[0])
            )
        )
    return groups


def _measurement_groups(plan, spec, ekf, S, rg):
    """Formats, shifts and bounds of each group's scalar updates (innovation, ``v = P h``,
    ``s = hᵀ v + r``, ``k = v/s``, the rank-one products ``k vᵀ`` and the gate); returns the groups."""
    mg, fp, fx = rg.margin, plan.f["P"], plan.f["X"]
    gate = spec.estimator.innovation_gate
    plan.const("GATE2", gate * gate)
    groups = _group_table(spec, ekf, S)
    n_fused = sum(gr.scalars for gr in groups)
    d_max = n_fused * gate * math.sqrt(P_MAX)
    plan.signal("D", d_max, mg)
    fd = plan.f["D"]
    for gr in groups:
        n, kk = gr.name, gr.keys
        fm = plan.signal(kk.m, gr.z_range, mg)
        fh = plan.signal(kk.h, gr.h_max, mg)
        fv = plan.signal(kk.v, P_MAX * gr.h_l1, mg)
        # guard bits: the 9-term sums P·h and h·v must fit int64
        while 9 * P_MAX * 2.0**fp * gr.h_max * 2.0**fh >= 2.0**62:
            fh -= 1
        while 9 * gr.h_max * 2.0**fh * P_MAX * gr.h_l1 * 2.0**fv >= 2.0**62:
            fv -= 1
        plan.f[kk.h], plan.f[kk.v] = fh, fv
        fs = plan.signal(kk.s, P_MAX * gr.h_l1**2 + gr.r, mg)
        kmax = math.sqrt(P_MAX) / (2 * math.sqrt(gr.r))
        fk = plan.signal(kk.k, kmax, mg)
        plan.const(kk.r, gr.r, fs)
        if plan.c[kk.r].value < 256:
            raise QuantizationError(f"measurement variance of {n} is only {plan.c[kk.r].value} LSB in Q.{fs}")
        plan.shift(kk.hd, fh + fd - fm)
        plan.shift(kk.ph, fp + fh - fv)
        plan.shift(kk.hv, fh + fv - fs)
        finv = plan.signal(kk.inv, 1.0 / gr.r, mg)  # s >= r, so 1/s <= 1/r
        plan.shift(kk.inv, finv + fs - 30)  # 2^30 (Q1.30 one) / s -> INV format
        plan.shift(kk.vinv, fv + finv - fk)
        plan.shift(kk.km, fk + fm - fd)
        plan.shift(kk.kv, fk + fv - fp)
        plan.mac_bound(f"P·h ({n})", 9, fp, P_MAX, fh, gr.h_max, "v = P h")
        plan.mac_bound(f"h·v ({n})", 9, fh, gr.h_max, fv, P_MAX * gr.h_l1, "s = hᵀ v")
        plan.bound(f"k v ({n})", kmax * 2.0**fk * P_MAX * gr.h_l1 * 2.0**fv, 63, "rank-one products P - k vᵀ")
        plan.bound(f"h·δ ({n})", gr.h_l1 * d_max * 2.0 ** (fh + fd), 63, "innovation correction")
        plan.bound(f"1 << INV ({n})", 2.0 ** (30 + max(plan.sh[kk.inv], 0)), 63, "numerator of 1/s")
        plan.bound(f"v·(1/s) ({n})", P_MAX * gr.h_l1 * 2.0**fv * 2.0**31, 63, "gain product")
        plan.bound(f"innov² ({n})", (gr.z_range * mg) ** 2 * 2.0 ** (2 * fm), 63, "gate test")
        gr.fm, gr.fh, gr.fv, gr.fs, gr.fk = fm, fh, fv, fs, fk
    for gr in groups:
        lo = min(2 * gr.fm, plan.c["GATE2"].frac + gr.fs)
        plan.shift(gr.keys.gate_l, 2 * gr.fm - lo)
        plan.shift(gr.keys.gate_r, plan.c["GATE2"].frac + gr.fs - lo)
    plan.groups = groups
    plan.shift("SD_X", plan.arrays["S"][0].frac + fd - fx, by=plan.arrays["S"])
    return groups


def _sensor_boundary(plan, spec, ekf, S, groups):
    """Predicted measurements and Jacobian rows in each group's format, and the conversion of raw
    sensor counts into them."""
    s, fx = spec.sensors, plan.f["X"]
    g, fnorm = s.gravity, np.linalg.norm(s.mag.field_ned)
    gyro, accel, heading = groups  # in update order; the heading is MAG or ENC
    for gr in groups:
        if gr.name in ("GYRO", "ENC"):  # predicted from the state directly
            plan.shift(gr.keys.x_m, fx - gr.fm)
        else:  # ACC, MAG: predicted as unit vectors (Q1.30)
            plan.shift(gr.keys.t_m, TRIG_FRAC - gr.fm)
    # h̃ constants for the gyro rows
    plan.const("S_RATE_H", S[0], gyro.fh)
    plan.const("S_BIAS_H", S[6], gyro.fh)
    plan.const("S_ANGLE_H", S[3], heading.fh)  # encoder row (or unused)
    # the level-frame accelerometer rows: S_TILT_H on theta, cos(theta) S_TILT_H on phi
    plan.const("S_TILT_H", S[3], accel.fh)
    if ekf.heading == "magnetometer":  # the field's axes: its horizontal and down parts, and the rows' scales
        mh, mv = math.hypot(*s.mag.field_ned[:2]) / fnorm, s.mag.field_ned[2] / fnorm
        plan.const("MAG_H", mh, TRIG_FRAC)
        plan.const("MAG_V", mv, TRIG_FRAC)
        plan.const("S_FIELD_H", S[3], heading.fh)
        plan.const("MH_H", mh * S[3], heading.fh)
        plan.const("MV_H", mv * S[3], heading.fh)
    # the gyro rows' v = P~ h, h = (S_RATE_H, S_BIAS_H): bounded whatever P~ holds
    plan.sum_by_constants(gyro.keys.ph, [plan.c["S_RATE_H"], plan.c["S_BIAS_H"]])
    plan.array("MAG_N", s.mag.field_ned / fnorm, TRIG_FRAC)
    plan.const("PSI_DECL", math.atan2(s.mag.field_ned[1], s.mag.field_ned[0]), ANGLE_FRAC)
    # boundary conversions: raw counts -> measurement formats
    c = plan.c
    plan.const("GYRO_LSB", s.gyro.resolution)
    plan.shift("GYRO_LSB", c["GYRO_LSB"].frac - gyro.fm, by=c["GYRO_LSB"], operand_bits=15)  # int16 counts
    plan.const("ACC_LSB", s.accel.resolution / g)
    plan.shift("ACC_LSB", c["ACC_LSB"].frac - accel.fm, by=c["ACC_LSB"], operand_bits=15)
    if ekf.heading == "magnetometer":
        plan.const("MAG_LSB", s.mag.resolution / fnorm)
        plan.shift("MAG_LSB", c["MAG_LSB"].frac - heading.fm, by=c["MAG_LSB"], operand_bits=15)
    else:
        plan.const("ENC_LSB", s.yaw_encoder.resolution)
        plan.shift("ENC_LSB", c["ENC_LSB"].frac - heading.fm, by=c["ENC_LSB"])
        plan.const("PI_ENC", math.pi, heading.fm)
        plan.shift("ENC_X", heading.fm - fx)
    plan.bound("raw sensor × LSB", 2.0**15 * 2.0**31, 63, "boundary conversion product")


def _steady_gain(plan, ekf, S, groups, mg):
    """Constant gain in scaled state units per measurement unit, one format per group."""
    ss = steady_state(ekf)
    K = ss.K  # 9 x m, physical units
    g = ekf.gravity
    fnorm = np.linalg.norm(ekf.field_ned)
    unit = np.concatenate(
        [
            np.ones(3),
            np.full(3, g),
            np.full(len(ekf.r_heading), fnorm if ekf.heading == "magnetometer" else 1.0),
        ]
    )
    Kt = (K * unit[None, :]) / S[:, None]  # δ̃ per (normalised) measurement unit
    col = 0
    for gr in groups:
        kk = gr.keys
        blk = Kt[:, col : col + gr.n]
        fks = frac_for(np.abs(blk).max(), mg)
        plan.f[kk.ks] = fks
        plan.array(kk.kss, blk, fks)
        plan.shift(kk.ksm, fks + gr.fm - plan.f["D"], by=plan.arrays[kk.kss])
        col += gr.n
    # constant innovation variances for the gate
    Sd = np.diag(ss.S) / unit**2
    col = 0
    for gr in groups:
        plan.array(gr.keys.sss, Sd[col : col + gr.n], gr.fs)
        col += gr.n


def _gain(channel, controller):
    """The game gain K or the LQR baseline's gain of a channel design."""
    return channel.K if controller == "game" else channel.K_lqr


#: The angle error the control law admits, rad: a wrapped angle (within [-π, π)) minus any Q3.28
#: reference (within [-8, 8)). The law clamps the error to it, so that its accumulator's proof
#: holds for any state word, the estimate's angles wrapped or not.
ERR_LIM = math.pi + 8.0


def _controller(plan, design, mg, controller="game"):
    """Gains, integrator limits and anti-windup constants of the three channels.

    The gains live in RAM and a ground station may replace them (:mod:`codegen.fixedpoint.gainset`),
    so the proofs here hold for every gain set the firmware accepts, not only for the compiled one:
    each gain up to its limit ``K_LIM`` (the designed gain widened by the margin, the largest its
    word holds in the gain's format), each integrator up to the whole range of its format.
    """
    fx, fu = plan.f["X"], plan.f["U"]
    u_lim = design.model.moment_limits
    i_max = [
        u_lim[i] / abs(_gain(design.channels[ch], controller)[0, 2]) for i, ch in enumerate(("roll", "pitch", "yaw"))
    ]
    plan.signal("I", max(i_max), mg)
    plan.const("ERR_LIM", ERR_LIM, fx)
    fi = plan.f["I"]
    plan.const("TS_I", design.spec.control.Ts)
    plan.shift("TS_I", plan.c["TS_I"].frac + fx - fi, by=plan.c["TS_I"])
    gains, limits, signs, lshift = [], [], [], []
    for i, ch in enumerate(("roll", "pitch", "yaw")):
        K = _gain(design.channels[ch], controller)[0]
        fmt_in = [fx, fx, fi]
        # the largest magnitude each gain may take: its word full at the format the widened gain needs
        f_lim = [const_frac(abs(kk) * mg) for kk in K]
        k_lim = [2.0 ** (31 - f) for f in f_lim]
        # any state in range: a rate up to the X format's limit, the angle error within ERR_LIM,
        # the integrator up to its format's limit
        bound = sum(kl * b for kl, b in zip(k_lim, [2.0 ** (31 - fx), ERR_LIM, 2.0 ** (31 - fi)], strict=True))
        # the widest accumulator the int64 sum allows; each gain at its own full precision
        f_acc = min(62 - math.ceil(math.log2(bound)), max(fl + f for fl, f in zip(f_lim, fmt_in, strict=True)))
        row, lim_row = [], []
        for kk, fl, f in zip(K, f_lim, fmt_in, strict=True):
            fk = min(fl, f_acc - f)
            row.append(Const(q(float(kk), fk), fk, float(kk)))
            lim_row.append(Const(q(2.0 ** (31 - fl), fk) - 1, fk, 2.0 ** (31 - fl)))
            lshift.append(Const(f_acc - fk - f, 0, float(f_acc - fk - f)))
        gains.append(row)
        limits.append(lim_row)
        plan.shift(keys.AXIS_KEYS[i].acc_u, f_acc - fu)
        plan.bound(
            f"K·x ({ch})", bound * 2.0**f_acc, 63, "controller accumulator (any gain within K_LIM, any state in range)"
        )
        plan.const(keys.AXIS_KEYS[i].u_lim, u_lim[i], fu)
        plan.const(keys.AXIS_KEYS[i].i_max, i_max[i], fi)
        signs.append(1 if K[2] > 0 else -1)
    plan.arrays["K"] = [cc for row in gains for cc in row]
    plan.arrays["K_LIM"] = [cc for row in limits for cc in row]
    plan.arrays["K_LS"] = lshift  # left shift aligning each product to the channel's accumulator
    plan.arrays["KI_SIGN"] = [Const(sg, 0, float(sg)) for sg in signs]


def _mixer(plan, m, mg):
    """Normalised squared speeds σ = Ω²/Ω_max² in Q1.30 and the output scaling."""
    wmax2 = m.omega_max**2
    bd = m.b * m.d_cg
    plan.const("M2", m.omega_mean**2 / wmax2, 30)
    plan.const("LO2", m.omega_min**2 / wmax2, 30)
    plan.const("ONE_Q30", 1.0 - 2**-30, 30)
    head = min(1 - m.omega_mean**2 / wmax2, m.omega_mean**2 / wmax2 - m.omega_min**2 / wmax2)
    plan.const("HEAD", head, 30)
    plan.const("C_RP", 1 / (2 * bd * wmax2))
    plan.const("C_Y", 1 / (4 * m.d * wmax2))
    plan.const("C_RP_INV", 2 * bd * wmax2)
    plan.const("C_Y_INV", 4 * m.d * wmax2)
    fu = plan.f["U"]
    plan.shift("C_RP", plan.c["C_RP"].frac + fu - 30, by=plan.c["C_RP"])
    plan.shift("C_Y", plan.c["C_Y"].frac + fu - 30, by=plan.c["C_Y"])
    plan.shift("C_RP_INV", plan.c["C_RP_INV"].frac + 30 - fu, by=plan.c["C_RP_INV"])
    plan.shift("C_Y_INV", plan.c["C_Y_INV"].frac + 30 - fu, by=plan.c["C_Y_INV"])
    w_lo = m.omega_min / m.omega_max
    plan.const("W_LO", w_lo, 30)
    plan.const("CMD_SCALE", 65535.0 / (1 - w_lo))
    plan.shift("CMD_SCALE", plan.c["CMD_SCALE"].frac + 30)
    plan.const("OMEGA_MAX", m.omega_max)
    plan.shift("OMEGA_MAX", plan.c["OMEGA_MAX"].frac + 30 - plan.f["W"], by=plan.c["OMEGA_MAX"])
    plan.arrays["YAW_SIGN"] = [Const(int(v), 0, float(v)) for v in YAW_SIGN]
