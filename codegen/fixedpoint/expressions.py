"""The flight arithmetic's straight-line parts as data: each written once, evaluated by the integer
model and printed as the core's C, so that the two perform the same operations.

A statement list is a tuple of ``(target, expression)`` or ``(target, expression, comment)``.
Names are the C's own: a local (``qr``), an element (``xd[0]``, ``u[1]``) or a field of the
trigonometry (``t.sphi``). :func:`run` evaluates the list into a dict of those names;
:func:`c_lines` prints it.

Expressions
-----------
``"C.NAME"``
    The plan's constant ``NAME`` (``<P>_C_NAME``).
``"ONE_T"``
    1.0 in Q1.30 (``<P>_ONE_T``).
``"name"``
    A value named in the dict :func:`run` is given, or one an earlier statement set.
``("mul", a, b, shift)``
    ``sat32(round(a b 2^-shift))``: ``<p>_mul(a, b, shift)``. ``shift`` is a plan shift's name
    (``<P>_SH_NAME``) or an integer.
``("pmul", a, b, shift)``
    The same integer, by the plan's product kernel for that shift: ``<p>_mul_c`` where the plan
    proves the product cannot saturate, else ``<p>_mul``.
``("sh", a, shift)``
    ``a 2^-shift`` rounded (a left shift for a negative one), in 64 bits: ``<p>_sh(a, shift)``.
``("neg", a)``
    ``-a``.
``("sat", a, b, ...)``
    The terms summed in 64 bits, then saturated to 32: ``<p>_sat((<p>_acc_t)a + b ...)``. A term
    ``("neg", x)`` is subtracted. The first term is widened unless it is a ``sh`` (already 64
    bits); a sum of three terms or more is printed one term a line.
"""

from dataclasses import dataclass

from . import kernels

__all__ = ["INTEGER", "Kernels", "c_lines", "evaluate", "run", "to_c"]

ONE_T = 1 << 30


def _sh(x, n):
    return kernels.rshift(x, n) if n >= 0 else x * (1 << -n)


@dataclass(frozen=True)
class Kernels:
    """The kernels an evaluation uses: the integers' by default; the integer model passes its
    counted product, and a test real arithmetic."""

    mul: object = kernels.rmul  #: ``mul(a, b, n)``: ``sat32(round(a b 2^-n))``
    sh: object = _sh  #: ``sh(x, n)``: ``round(x 2^-n)``, a left shift for ``n < 0``


INTEGER = Kernels()  #: the plain integer kernels


def _shift(shift, shifts):
    return shift if isinstance(shift, int) else shifts[shift]


def evaluate(expr, values, consts, shifts, k=INTEGER):
    """The integer value of ``expr``.

    Parameters
    ----------
    values : dict
        The named values it reads.
    consts, shifts : dict
        The plan's constants (integers) and shifts, by name.
    k : Kernels
    """
    if isinstance(expr, str):
        if expr.startswith("C."):
            return consts[expr[2:]]
        return ONE_T if expr == "ONE_T" else values[expr]
    op, *args = expr
    if op in ("mul", "pmul"):
        a, b = (evaluate(x, values, consts, shifts, k) for x in args[:2])
        return k.mul(a, b, _shift(args[2], shifts))
    if op == "sh":
        return k.sh(evaluate(args[0], values, consts, shifts, k), _shift(args[1], shifts))
    if op == "neg":
        return -evaluate(args[0], values, consts, shifts, k)
    if op == "sat":
        return kernels.sat32(sum(evaluate(x, values, consts, shifts, k) for x in args))
    raise ValueError(f"unknown operation {op!r}")


def run(statements, values, consts, shifts, k=INTEGER):
    """Evaluate ``statements`` in order; returns ``values`` with every target set."""
    for target, expr, *_ in statements:
        values[target] = evaluate(expr, values, consts, shifts, k)
    return values


def to_c(expr, p, mul_kernel=None, indent=""):
    """``expr`` as C for the core with prefix ``p``.

    ``mul_kernel(shift)`` names the product kernel of a ``pmul`` (``<p>_mul`` if not given);
    ``indent`` is the continuation lines' indent of a sum printed one term a line.
    """
    P = p.upper()

    def shift_c(s):
        return str(s) if isinstance(s, int) else f"{P}_SH_{s}"

    def c(e):
        if isinstance(e, str):
            if e.startswith("C."):
                return f"{P}_C_{e[2:]}"
            return f"{P}_ONE_T" if e == "ONE_T" else e
        op, *args = e
        if op == "mul":
            return f"{p}_mul({c(args[0])}, {c(args[1])}, {shift_c(args[2])})"
        if op == "pmul":
            kernel = mul_kernel(args[2]) if mul_kernel is not None else f"{p}_mul"
            return f"{kernel}({c(args[0])}, {c(args[1])}, {shift_c(args[2])})"
        if op == "sh":
            return f"{p}_sh({c(args[0])}, {shift_c(args[1])})"
        if op == "neg":
            return f"-{c(args[0])}"
        if op == "sat":
            sep = f"\n{indent}" if len(args) >= 3 else " "
            text = ""
            for n, term in enumerate(args):
                neg = not isinstance(term, str) and term[0] == "neg"
                body = c(term[1] if neg else term)
                if n == 0:
                    wide = not isinstance(term[1] if neg else term, str) and (term[1] if neg else term)[0] == "sh"
                    text = ("-" if neg else "") + ("" if wide and not neg else f"({p}_acc_t)") + body
                else:
                    text += f"{sep}{'-' if neg else '+'} {body}"
            return f"{p}_sat({text})"
        raise ValueError(f"unknown operation {op!r}")

    return c(expr)


def c_lines(statements, p, mul_kernel=None, indent="    "):
    """``statements`` as C lines (without their newlines), each ``target = expression;``."""
    out = []
    for target, expr, *comment in statements:
        line = f"{indent}{target} = {to_c(expr, p, mul_kernel, indent + ' ' * 14)};"
        out.append(line + (f" /* {comment[0]} */" if comment else ""))
    return out
