"""Presentation of a :class:`~codegen.design.Design`: a text table and a JSON object.

No gains are emitted for an infeasible design: ``K``, ``Kd``, ``P`` and ``K_lqr`` are
``null`` in every channel when any channel fails, and the text report prints none.
"""

import math

import numpy as np

from .flown import FLOWN_LOOPS

__all__ = ["design_json", "design_text"]


def _num(v):
    if v is None:
        return None
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def _mat(a):
    return None if a is None else [[_num(x) for x in row] for row in np.atleast_2d(a)]


def _cplx(z):
    return [[_num(np.real(v)), _num(np.imag(v))] for v in z]


def _channel_json(c, *, continuous, emit, flown=None):
    p = c.problem
    if continuous:
        g = c.continuous
        body = {
            "time": "continuous",
            "A": _mat(p.A),
            "Bu": _mat(p.Bu),
            "Bd": _mat(p.Bd),
            "Q": _mat(p.Q),
            "W": _mat(np.diag([p.R, -p.Rd])),
            "N": _mat(np.zeros((p.A.shape[0], 2))),
            "K_lqr": _mat(c.K_lqr_continuous) if emit else None,
        }
    else:
        g = c.game
        body = {
            "time": "discrete",
            "discretization": c.discretization,
            "A": _mat(c.A),
            "Bu": _mat(c.Bu),
            "Bd": _mat(c.Bd),
            "Q": _mat(c.Q),
            "W": _mat(c.W),
            "N": _mat(c.N),
            "K_lqr": _mat(c.K_lqr) if emit else None,
        }
    body.update(
        {
            "Ts": c.Ts,
            "state_order": list(p.state_names),
            "R": p.R,
            "Rd": p.Rd,
            "K": _mat(g.K) if emit else None,
            "Kd": _mat(g.Kd) if emit else None,
            "P": _mat(g.P) if emit else None,
            "feasible": bool(g.ok),
            "checks": {k.name: {"value": _num(k.value), "ok": bool(k.ok), "meaning": k.meaning} for k in g.checks},
            "rd_min": _num(c.rd_min),
            "ts_max": _num(c.ts_max),
            "q_scale_max": _num(c.q_scale_max),
        }
    )
    a = c.analysis
    if a and emit:
        body["analysis"] = {
            "poles_z": _cplx(a["poles_z"]),
            "poles_s": _cplx(a["poles_s"]),
            "poles_worst_case_z": _cplx(a["poles_worst_case_z"]),
            "margins": {k: _num(v) for k, v in a["margins"].items()},
            "margins_lqr": {k: _num(v) for k, v in a["margins_lqr"].items()},
            "step": {k: _num(v) for k, v in a["step"].items()},
            "step_lqr": {k: _num(v) for k, v in a["step_lqr"].items()},
            "attenuation": {k: _num(v) for k, v in a["attenuation"].items()},
        }
        if flown:
            body["analysis"]["flown"] = {
                loop: {part: {k: _num(v) for k, v in vals.items()} for part, vals in f.items()}
                for loop, f in flown.items()
            }
    return body


def design_json(d, *, continuous=False):
    """JSON-serialisable object of the design (see the CLI's ``--json``)."""
    emit = d.feasible
    return {
        "spec": d.spec.path,
        "spec_hash": d.spec.hash,
        "model_form": d.spec.model_form,
        "augmentation": d.spec.control.augmentation,
        "feasible": bool(d.feasible),
        "kappa": [float(k) for k in d.model.kappa],
        "moment_limits": [float(k) for k in d.model.moment_limits],
        "rotor_time_constant": d.spec.rotor.time_constant,
        "channels": {
            ch: _channel_json(c, continuous=continuous, emit=emit, flown=None if continuous else d.flown.get(ch))
            for ch, c in d.channels.items()
        },
    }


def _fmt(v, spec=".5g"):
    if v is None:
        return "-"
    return format(v, spec)


def _vec(a):
    return "[" + ", ".join(f"{x: .5g}" for x in np.ravel(a)) + "]"


def design_text(d, *, continuous=False):
    """Readable per-channel report."""
    s = d.spec
    lines = [
        f"rig {s.name!r} ({s.path}), model form {s.model_form}, augmentation {s.control.augmentation}",
        f"Ts = {s.control.Ts:g} s, discretization {s.control.discretization}, spec sha256 {s.hash[:16]}",
        f"moment effectiveness κ = {_vec(d.model.kappa)} rad/s² per N·m; "
        f"moment limits {_vec(d.model.moment_limits)} N·m",
        "",
    ]
    emit = d.feasible
    for ch, c in d.channels.items():
        g = c.continuous if continuous else c.game
        p = c.problem
        verdict = "FEASIBLE" if g.ok else "INFEASIBLE"
        lines.append(f"== {ch}  [{', '.join(p.state_names)}]  R = {p.R:g}, Rd = {p.Rd:g}  ->  {verdict}")
        if emit:
            lines.append(f"  K      = {_vec(g.K)}    (u = -K x_a, N·m)")
            lines.append(f"  Kd     = {_vec(g.Kd)}    (worst-case d = Kd x_a, N·m)")
            lines.append(f"  K_lqr  = {_vec(c.K_lqr_continuous if continuous else c.K_lqr)}")
        lines.append("  checks:")
        for k in g.checks:
            lines.append(f"    {'ok  ' if k.ok else 'FAIL'} {k.name:<18} {k.value: .6g}   {k.meaning}")
        lines.append(
            f"  Rd minimum (γ*²) at Ts: {_fmt(c.rd_min, '.6g')}     Ts maximum for Rd: {_fmt(c.ts_max, '.6g')} s"
        )
        if c.q_scale_max is not None and c.q_scale_max < 1:
            lines.append(f"  largest feasible scale of Q: {c.q_scale_max:.4g}")
        a = c.analysis
        if a and emit and not continuous:
            m, st, at = a["margins"], a["step"], a["attenuation"]
            poles = ", ".join(f"{z.real:.4f}{z.imag:+.4f}j" for z in a["poles_s"])
            lines.append(f"  closed-loop poles (s-equivalent): {poles}")
            lines.append("  the design model (the paper's: the moment acts at once, the full state is known):")
            lines.append(
                f"  margins at plant input: gain +{m['gm_up_db']:.1f} / {m['gm_down_db']:.1f} dB, "
                f"phase {m['phase_margin_deg']:.1f}° at {m['w_gain_crossover']:.3g} rad/s"
            )
            lines.append(
                f"  attenuation d -> [Q½x; R½u]: {at['discrete']:.4g} (continuous design "
                f"{_fmt(at['continuous'], '.4g')}) <= γ = √Rd = {at['gamma']:.4g}"
            )
            lines.append(
                f"  unit step (linear): rise {st['rise_time']:.3f} s, "
                f"2% settling {st['settling_time_2pct']:.3f} s, "
                f"overshoot {st['overshoot_pct']:.1f}%;  "
                f"LQR settling {a['step_lqr']['settling_time_2pct']:.3f} s"
            )
            if ch in d.flown:
                lines.append(
                    f"  the loop that flies (rotor lag τ = {s.rotor.time_constant:g} s; at level, unsaturated):"
                )
                for loop, what in FLOWN_LOOPS.items():
                    f = d.flown[ch][loop]
                    fm, fs = f["margins"], f["step"]
                    lines.append(
                        f"    {what}: margins +{fm['gm_up_db']:.1f} / {fm['gm_down_db']:.1f} dB, "
                        f"phase {fm['phase_margin_deg']:.1f}° at {fm['w_gain_crossover']:.3g} rad/s; step: overshoot "
                        f"{fs['overshoot_pct']:.1f}%, 2% settling {fs['settling_time_2pct']:.3f} s; "
                        f"LQR overshoot {f['step_lqr']['overshoot_pct']:.1f}%"
                    )
        if not g.ok:
            lines.append("  " + c.infeasibility_message())
        lines.append("")
    lines.append("design FEASIBLE" if emit else "design INFEASIBLE: no gains emitted")
    return "\n".join(lines)
