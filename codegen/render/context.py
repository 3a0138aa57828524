"""Render context: the plan as plain data (JSON-serialisable), with every literal pre-formatted.

Every number a template prints is computed here; the templates add only loop indices and the
offsets of arrays they index.
"""

import functools
from dataclasses import asdict

from ..fixedpoint import (
    alignment,
    conditioning,
    control_law,
    covariance,
    expressions,
    integrator,
    jacobian,
    kernels,
    keys,
    measurement,
    mixer,
    process,
    scalar_gain,
    scalar_row,
)
from ..fixedpoint.bitexact import operations_per_call
from ..fixedpoint.plan import qname

__all__ = ["build_context", "operations_text"]


def _literal(c, numeric):
    if numeric == "float":
        return f"{c.real:.9e}f"
    return f"INT32_C({c.value})"


def _comment(c, numeric):
    if numeric == "float":
        return f"{c.real:.9g}"
    return f"{c.real:.9g}, {qname(c.frac)}"


def _max_const(consts):
    """The largest of ``consts`` as the templates print it: its integer and its value with format."""
    c = max(consts, key=lambda c: c.value, default=None)
    return None if c is None else {"value": c.value, "comment": _comment(c, "fixed")}


def _rows(consts, numeric, per_row=4):
    items = [f"{_literal(c, numeric)}," for c in consts]
    return [" ".join(items[i : i + per_row]) for i in range(0, len(items), per_row)]


_OPERATION_NAMES = (
    ("mul", "multiply", "multiplies"),
    ("div", "division", "divisions"),
    ("sincos", "sincos", "sincos"),
    ("atan2", "atan2", "atan2"),
    ("sqrt", "square root", "square roots"),
)


def operations_text(ops):
    """``"602 multiplies, 1 division, 2 sincos"`` of a count of :func:`operations_per_call`."""
    return ", ".join(f"{ops[k]} {one if ops[k] == 1 else many}" for k, one, many in _OPERATION_NAMES if ops[k])


def _scalar_rows(plan, numeric, p):
    """Each scalar the full filter fuses, by its index: its row's C lines (:mod:`scalar_row`), the
    sums of ``v`` narrowed unchecked where the plan proves a row of constants fits them."""
    if plan.ekf_kind != "ekf":
        return {}
    rows, indent = {}, " " * 8
    for g, first in plan.scalar_starts():
        proven = numeric == "fixed" and g.keys.ph in plan.unsaturated_sums
        for i in range(first, first + g.scalars):
            heads, v, tail = scalar_row.statements(i, plan.h_nz[i], g.keys)
            rows[i] = {
                "heads": expressions.c_lines(heads, p, indent=indent),
                "v": expressions.c_lines([scalar_row.unsaturated(st) for st in v] if proven else v, p, indent=indent),
                "tail": expressions.c_lines(tail, p, indent=indent),
            }
    return rows


def _split(statements, p):
    """A product's fast path (:func:`scalar_gain.split`) as C: ``scale``, the line scaling its
    second operand, and ``each``, the lines of each state ``j`` written out."""
    rewritten = tuple(scalar_gain.split(st) for st in statements)
    return {
        "scale": expressions.c_lines((scalar_gain.scale(statements[0]),), p, indent=" " * 12),
        "each": [expressions.c_lines(rewritten, p, indent=" " * 12, bind={"j": j}) for j in range(9)],
    }


def _scalar_gains(plan, p):
    """Each measurement group's update (:mod:`scalar_gain`) as C, by the group's name: its gate
    with ``{nu}`` and ``{s}`` for the innovation and its variance, ``1/s``, and the saturating
    gain, correction and rank-one statements, each a line of the C's loop over ``j`` (or ``e``),
    and the gain's and the correction's fast paths."""
    out = {}
    for g in plan.groups:
        kk = g.keys
        out[g.name] = {
            "gate": expressions.to_c(scalar_gain.gate(kk, "{nu}", "{s}"), p),
            "inverse": expressions.c_lines(scalar_gain.inverse(kk), p, indent=" " * 8),
            "gain": expressions.c_lines(scalar_gain.gain(kk), p, indent=" " * 16),
            "correction": expressions.c_lines(scalar_gain.correction(kk), p, indent=" " * 16),
            "split_gain": _split(scalar_gain.gain(kk), p),
            "split_correction": _split(scalar_gain.correction(kk), p),
            "rank_one": expressions.c_lines(scalar_gain.rank_one(kk), p, indent=" " * 20),
        }
    return out


def _covariance_lines(plan, p):
    """The covariance predict (:mod:`covariance`) as C: the saturating loops' bodies (``m_term``,
    ``m_entry``, ``p_term``, ``p_entry``), the fast path's scaling of E and its rows and columns
    (``rows``, ``columns``: each C loop's index and body), and the bias columns (``bias``)."""
    cov = covariance
    cols, sym = tuple(map(tuple, plan.jacobian_nz)), {"sym": cov.SYM}

    def lines(statements, indent, bind=None):
        return expressions.c_lines(statements, p, indent=" " * indent, bind=bind)

    bias = [
        line
        for k in range(6, 9)
        for st, b in [*((cov.BIAS, {"j": j, "k": k}) for j in range(6)), (cov.BIAS_DIAG, {"k": k})]
        for line in lines(st, 4, {**b, **sym})
    ]
    out = {"bias": bias, "m_term": lines(cov.M_TERM, 16), "m_entry": lines(cov.M_ENTRY, 12)}
    out |= {"p_term": lines(cov.P_TERM, 16), "p_entry": lines(cov.P_ENTRY, 12)}
    if "E" in plan.f and plan.f["E"] <= 32:
        out["scale"] = [line for k in plan.e_nz() for line in lines(cov.scale(plan.f["E"]), 8, {"k": k})]
        out["rows"] = [(j, lines(st, 12)) for j, st in cov.rounded_rows(cols)]
        out["columns"] = [(k, lines(st, 12)) for k, st in cov.rounded_columns(cols)]
    return out


def _ekf_tables(plan, numeric):
    """The estimator's read-only tables: the scaling S, then the covariance prediction's (or the
    steady-state gain's and the local field's direction)."""
    names = ["S"]
    names += (
        ["CE", "Q_DIAG"] if plan.ekf_kind == "ekf" else sorted(k for k in plan.arrays if k.startswith(("KSS_", "SSS_")))
    )
    names += ["MAG_N"] if plan.heading == "magnetometer" and plan.ekf_kind != "ekf" else []  # the full filter turns z
    tables = []
    for name in names:
        consts = plan.arrays[name]
        notes = {
            "CE": f"Ts s_k/s_j, {qname(plan.f['CE'])}",
            "Q_DIAG": f"scaled process noise, {qname(plan.f['P'])}",
            "S": f"state scaling S (initial std), {qname(consts[0].frac)}",
            "MAG_N": "local field / |field|, Q1.30",
        }
        tables.append(
            {
                "name": "S_TAB" if name == "S" else name,
                "scope": "predict" if name in ("CE", "Q_DIAG") else "update",  # the one function that reads it
                "length": len(consts),
                "rows": _rows(consts, numeric),
                "comment": notes.get(name, f"steady-state {name}, {qname(consts[0].frac)}"),
            }
        )
    return tables


def _control_lines(plan, p):
    """Per channel, the law's C (:mod:`codegen.fixedpoint.control_law`): the error's line, and the
    lines after the yaw's wrap."""
    out = []
    for i in range(3):
        error, law = control_law.channel(plan, i)
        out.append(
            {"error": expressions.c_lines(error, p, indent=" " * 8), "law": expressions.c_lines(law, p, indent=" " * 8)}
        )
    return out


def _mixer_lines(plan, p, mul):
    """The mixer's C (:mod:`codegen.fixedpoint.mixer`): the head, each rotor's room, the yaw's
    clamp, the rotors' loop body and the outputs."""
    signs = [int(c.value) for c in plan.arrays["YAW_SIGN"]]
    lines = functools.partial(expressions.c_lines, p=p, mul_kernel=mul.__getitem__)
    return {
        "head": lines(mixer.HEAD),
        "room": [lines(mixer.room(i, sg), indent=" " * 8) for i, sg in enumerate(signs)],
        "yaw": lines(mixer.YAW),
        "rotor": lines(mixer.ROTOR, indent=" " * 8),
        "output": lines(mixer.OUTPUT),
    }


def _jacobian_entries(group, p):
    """The group's entries of H (:data:`codegen.fixedpoint.jacobian.ROWS`): row and column as C
    (``i`` and ``6 + i`` along the axes of a per-axis group), and the value's C expression."""
    name, per_axis = group["name"], group["name"] in jacobian.PER_AXIS
    return [
        {
            "row": "i" if per_axis else group["sfirst"] + scalar,
            "col": (f"{state} + i" if state else "i") if per_axis else state,
            "value": expressions.to_c(expr, p),
        }
        for scalar, state, expr in jacobian.ROWS[name]
    ]


def _measurement_lines(plan, p, mul):
    """The update's statements (:mod:`codegen.fixedpoint.measurement`) as C lines, each list at
    the indent the update prints it, with the heading's first innovation ``hb`` as a number."""
    hb = plan.innovations()[0][2][1]
    indents = {"ACCEL": 4, "ENCODER": 4, "MAG_AXIS": 12}
    return {
        name: expressions.c_lines(
            getattr(measurement, name), p, mul.__getitem__, indent=" " * indents.get(name, 8), bind={"hb": hb}
        )
        for name in measurement.__all__
    }


# size: one dict literal: every name a template reads, each beside its value
def build_context(plan, design, ekf, numeric):
    """Everything the templates print, as plain data."""
    spec = design.spec
    p = plan.prefix
    ops = operations_per_call(plan)
    fx, fu = plan.f["X"], plan.f["U"]
    k = plan.arrays["K"]
    k_rows = [
        " ".join(f"{_literal(c, numeric)}, /* {_comment(c, numeric)} */" for c in k[3 * i : 3 * i + 3])
        for i in range(3)
    ]
    k_lim = plan.arrays["K_LIM"]
    k_lim_rows = [
        " ".join(f"{_literal(c, numeric)}, /* {_comment(c, numeric)} */" for c in k_lim[3 * i : 3 * i + 3])
        for i in range(3)
    ]
    fused = [first for _, first in plan.scalar_starts()]
    groups = [  # each group's update as the templates lay it out, and the plan names of its macros
        {
            "name": g.name,
            "n": g.n,
            "first": first,
            "fm": g.fm,
            "scalars": g.scalars,
            "sfirst": sfirst,
            "gains": _steady_gains(plan, g, numeric),
            "names": asdict(g.keys),
        }
        for (g, first), sfirst in zip(plan.group_starts(), fused, strict=True)
    ]
    fx_note = "float rad, rad/s" if numeric == "float" else f"{qname(fx)} rad, rad/s"
    mul = {n: f"{p}_mul_c" if numeric == "fixed" and n in plan.unsaturated else f"{p}_mul" for n in plan.sh}
    return {
        "p": p,
        "P": p.upper(),
        "numeric": numeric,
        "rig": spec.name,
        "spec_hash": spec.hash,
        "design_line": (
            f"Ts = {spec.control.Ts:g} s, augmentation {spec.control.augmentation}, "
            f"discretization {spec.control.discretization}, estimator {ekf.kind}/{ekf.heading}, "
            f"controller {plan.controller}"
        ),
        "ts": f"{spec.control.Ts:g}",
        "heading": plan.heading,
        "controller": plan.controller,
        "ekf_kind": plan.ekf_kind,
        "n_meas": sum(g.n for g in plan.groups),
        "n_fused": sum(g.scalars for g in plan.groups),
        "fx": fx,
        "fu": fu,
        "fw": plan.f["W"],
        "fxd": plan.f["XD"],
        "fj": plan.f["J"],
        "fe": plan.f["E"],
        "fi": plan.f["I"],
        "fsec": plan.f["SEC"],
        "formats": [
            {"name": n, "frac": f, "comment": f"{qname(f)} {keys.FORMATS.get(n, '')}".strip()}
            for n, f in sorted(plan.f.items())
        ],
        "consts": [
            {"name": n, "literal": _literal(c, numeric), "comment": _comment(c, numeric)}
            for n, c in sorted(plan.c.items())
        ],
        "shifts": [{"name": n, "value": v} for n, v in sorted(plan.sh.items())],
        # the macros of this plan, by name: a template that names another fails at generation
        "F": {n: f"{p.upper()}_F_{n}" for n in plan.f},
        "C": {n: f"{p.upper()}_C_{n}" for n in plan.c},
        "SH": {n: f"{p.upper()}_SH_{n}" for n in plan.sh},
        # the product kernel of each shift: unsaturated where the plan proves it cannot saturate
        "MUL": mul,
        # the shifts of the sums by constants (v = P~ h of a constant row) the plan proves cannot saturate
        "unsaturated_sums": sorted(plan.unsaturated_sums) if numeric == "fixed" else [],
        "ekf_arrays": _ekf_tables(plan, numeric),
        "zero": "0.0f" if numeric == "float" else "0",
        "k_rows": k_rows,
        "k_lim_rows": k_lim_rows,
        "i_range": f"{plan.rng('I'):.9e}f",
        "gains_comment": "rows roll, pitch, yaw",
        "ctrl": _control_lines(plan, p),
        "mix": _mixer_lines(plan, p, mul),
        "integ": {
            name: [expressions.c_lines(lst, p, mul.__getitem__, " " * indent, {"i": i}) for i in range(3)]
            for name, lst, indent in (("increment", integrator.INCREMENT, 8), ("integral", integrator.UPDATE, 12))
        },
        "conditioning": expressions.c_lines(conditioning.STATEMENTS, p),
        "scalar_rows": _scalar_rows(plan, numeric, p),
        "scalar_gains": _scalar_gains(plan, p),
        "scaled_rank_one": expressions.c_lines(scalar_gain.scaled_rank_one(), p),
        "covariance": _covariance_lines(plan, p) if plan.ekf_kind == "ekf" else {},
        "align": {
            "level": expressions.c_lines(alignment.LEVEL, p),
            "heading": expressions.c_lines(
                alignment.HEADING_MAGNETOMETER if plan.heading == "magnetometer" else alignment.HEADING_ENCODER, p
            ),
            "state": expressions.c_lines(alignment.STATE, p),
        },
        "ki_signs": [int(c.value) for c in plan.arrays["KI_SIGN"]],
        "yaw_sign": ", ".join(_literal(c, numeric) for c in plan.arrays["YAW_SIGN"]),
        "groups": groups,
        "axes": [asdict(a) for a in keys.AXIS_KEYS],  # each control axis's plan names, roll, pitch, yaw
        "gyro": groups[0],  # the groups by what they measure, in update order
        "accel": groups[1],
        "heading_group": groups[2],  # MAG or ENC
        "e_cols": plan.jacobian_nz,
        "wmax": max((len(r) for r in plan.jacobian_nz), default=0),
        "q_max": _max_const(plan.arrays.get("Q_DIAG", [])),
        "e_nz": plan.e_nz(),
        "e_row": _offsets(plan.jacobian_nz),
        "e_col": [c for r in plan.jacobian_nz for c in r],
        "h_nz": plan.h_nz,
        "jacobian": {g["name"]: _jacobian_entries(g, p) for g in groups},  # H's entries, per group, as C
        "measurement": _measurement_lines(plan, p, mul),
        "process": {  # the predict's statements as C lines (codegen.fixedpoint.process)
            "derivatives": expressions.c_lines(process.DERIVATIVES, p, mul.__getitem__),
            "jacobian": expressions.c_lines(process.JACOBIAN, p, mul.__getitem__),
            "euler": expressions.c_lines(process.EULER, p, mul.__getitem__, indent=" " * 8),
            "e_entries": [
                line
                for k in plan.e_nz()
                for line in expressions.c_lines(process.E_ENTRY, p, mul.__getitem__, bind={"k": k})
            ],
        },
        "sym": [conditioning.packed(min(j, k), max(j, k)) for j in range(9) for k in range(9)],
        "ops": {  # counted by the bit-exact model, the rig level and at rest, every scalar accepted
            "predict_text": f"Per call: {operations_text(ops['predict'])}.",
            "update_text": f"Per call, every scalar accepted: {operations_text(ops['update'])}.",
            "scalar_text": f"Per scalar, at most (the row touching the most states): {operations_text(ops['scalar'])}."
            if ops["scalar"]
            else "",
        },
        "gyro_lsb": f"{spec.sensors.gyro.resolution:g}",
        "acc_lsb": f"{spec.sensors.accel.resolution:g}",
        "mag_lsb": f"{spec.sensors.mag.resolution:g}",
        "enc_lsb": f"{spec.sensors.yaw_encoder.resolution:g}" if spec.sensors.yaw_encoder else "-",
        "ref_unit": "float rad" if numeric == "float" else "Q3.28 rad",
        "x_unit": fx_note,
        "u_unit": "float N·m" if numeric == "float" else f"{qname(fu)} N·m",
        "omega_min": f"{design.model.omega_min:.6g}",
        "omega_max": f"{design.model.omega_max:.6g}",
        **kernel_tables(),
    }


def kernel_tables():
    """The fixed-point kernel's tables and constants (the same for every rig), as the template takes them."""
    x2_max, partial_max = kernels.sincos_bounds()
    return {
        "sin_coefs": list(kernels.SIN_COEF),
        "cos_coefs": list(kernels.COS_COEF),
        "sincos_x2_max": x2_max,
        "sincos_partial_max": partial_max,
        "two_over_pi_q30": kernels.TWO_OVER_PI_Q30,
        "half_pi_q60": kernels.HALF_PI_Q60,
        "cordic_n": kernels.CORDIC_N,
        "cordic_tab": ", ".join(f"INT32_C({v})" for v in kernels.CORDIC_ATAN_Q28),
        "pi_q28": kernels.PI_Q28,
        "rsqrt_seed": ", ".join(f"UINT32_C({v})" for v in kernels.RSQRT_SEED),
        "rsqrt_seed_range": f"{kernels.RSQRT_SEED[0] / 2**30:.6f} to {kernels.RSQRT_SEED[-1] / 2**30:.6f}",
    }


def _steady_gains(plan, group, numeric):
    """Per scalar of a steady-state group, ``[(state j, index in KSS_<group>)]`` of its gains that
    are not zero in the build's numbers (the quantised table holds exact zeros): no product is
    formed for the others."""
    if plan.ekf_kind != "steady_state":
        return []
    table, n = plan.arrays[group.keys.kss], group.n
    nonzero = (lambda c: c.value != 0) if numeric == "fixed" else (lambda c: c.real != 0.0)
    return [[(j, j * n + i) for j in range(9) if nonzero(table[j * n + i])] for i in range(n)]


def _offsets(rows):
    """Start of each row's entries in the rows laid end to end, and the end: CSR row offsets."""
    out = [0]
    for r in rows:
        out.append(out[-1] + len(r))
    return out
