"""The control law u = -K x_a, per channel, written once: statements
(:mod:`codegen.fixedpoint.expressions`) that the integer model runs and the core's
``<p>_ctrl_law`` prints.

Channel ``i`` (roll, pitch, yaw) reads the estimate ``x`` (rates ``x[0..2]``, angles ``x[3..5]``,
the X format), the reference ``ref[i]`` (the angle format, A), the gain set in force ``g->k``
(the K formats) and the channel's integral ``c->integ[i]`` (I). It sets its demand before and
after the moment limit, ``u_raw[i]`` and ``u[i]`` (U), and the attitude error ``e[i]`` (X) that
the integrator takes. Between its two lists the yaw's error is wrapped into [-π, π): a branch,
which the statements do not express, written beside them in the template and the model.
"""

from functools import cache

from . import keys
from .plan import qname

__all__ = ["channel"]

OPERANDS = ("rate", "error", "integral")  #: the three products of a channel, in the order summed


def channel(plan, i):
    """Channel ``i``'s statements: ``(error, law)``, before and after the yaw's wrap.

    ``error`` declares and sets ``err``, the angle's error saturated to a word; ``law`` clamps it
    to ``ERR_LIM`` (the bound the accumulator's proof takes), sums the three products of the gain
    row in the 64-bit ``acc``, each aligned to the channel's sum by its left shift ``K_LS``, and
    forms the demand: saturated to a word, then clamped to the mixer's limit ``U_LIM``. The lists
    are built once for each channel and formats, so that every core of them reuses their compiled
    functions.
    """
    k, ls = plan.arrays["K"], plan.arrays["K_LS"]
    row = range(3 * i, 3 * i + 3)
    return _channel(i, tuple(k[n].frac for n in row), tuple(ls[n].value for n in row), plan.f["X"], plan.f["I"])


@cache
def _channel(i, gain_fracs, shifts, fx, fi):
    """:func:`channel` of the gains' formats ``gain_fracs``, their left shifts ``shifts`` and the
    state's and the integral's formats ``fx`` and ``fi``."""
    axis = keys.AXIS_KEYS[i]
    error = (("q_t err", ("sat", f"x[{3 + i}]", ("neg", ("sh", f"ref[{i}]", "REF_TO_X")))),)
    law = [
        ("err", ("clamp", "err", ("neg", "C.ERR_LIM"), "C.ERR_LIM"), "the accumulator's proof takes |err| <= ERR_LIM")
    ]
    operands = (f"x[{i}]", "err", f"c->integ[{i}]")
    formats = (fx, fx, fi)
    for j, (operand, name, f) in enumerate(zip(operands, OPERANDS, formats, strict=True)):
        frac, shift = gain_fracs[j], shifts[j]
        product = ("sh", ("prod", f"g->k[{3 * i + j}]", operand), -shift)
        note = f"{qname(frac)} x {qname(f)} ({name}), << {shift}: 2^-{frac + f + shift} units"
        law.append(("acc", product if j == 0 else ("add", "acc", product), note))
    law += [
        (f"u_raw[{i}]", ("sat", ("neg", ("sh", "acc", axis.acc_u)))),
        (f"u[{i}]", ("clamp", f"u_raw[{i}]", ("neg", f"C.{axis.u_lim}"), f"C.{axis.u_lim}")),
        (f"e[{i}]", "err"),
    ]
    return error, tuple(law)
