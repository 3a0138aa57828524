"""The flight arithmetic's straight-line parts as data: each written once, evaluated by the integer
model and printed as the core's C, so that the two perform the same operations.

A statement list is a tuple of ``(target, expression)`` or ``(target, expression, comment)``, or
of ``("if", condition, statements)``: the statements, run where the condition holds.
Names are the C's own: a local (``qr``), an element (``xd[0]``, ``u[1]``) or a field of the
trigonometry (``t.sphi``). An index may name a loop's variable or a position the template knows
(``nu[3 + i]``, ``nu[hb + 1]``): :func:`run` and :func:`c_lines` take their values (``index``,
``bind``), and C keeps the ones it is not given. A target ``"q_t name"`` (or ``"int8_t name"``)
declares the local as it sets it. :func:`run` evaluates the list into a dict of the names;
:func:`c_lines` prints it.

Expressions
-----------
``"C.NAME"``
    The plan's constant ``NAME`` (``<P>_C_NAME``).
``"ONE_T"``
    1.0 in Q1.30 (``<P>_ONE_T``).
``"name"``
    A value named in the dict :func:`run` is given, or one an earlier statement set; the name of
    an index variable reads its value.
``0``
    An integer literal.
``("mul", a, b, shift)``
    ``sat32(round(a b 2^-shift))``: ``<p>_mul(a, b, shift)``. ``shift`` is a plan shift's name
    (``<P>_SH_NAME``), a format's ``"F.NAME"`` (its fraction bits, ``<P>_F_NAME``) or an integer.
``("pmul", a, b, shift)``
    The same integer, by the plan's product kernel for that shift: ``<p>_mul_c`` where the plan
    proves the product cannot saturate, else ``<p>_mul``.
``("prod", a, b)``
    The 64-bit product: ``<p>_prod(a, b)``.
``("div", a, b, shift)``
    ``sat32(round(a 2^shift / b))``, ``b > 0``, a right shift first for a negative ``shift``:
    ``<p>_div(a, b, shift)``.
``("sh", a, shift)``
    ``a 2^-shift`` rounded (a left shift for a negative one), in 64 bits: ``<p>_sh(a, shift)``.
``("add", a, b, ...)``
    The terms summed in 64 bits, not saturated (the operand of a ``sh``): ``a + b ...``, one term
    a line where they would not fit in sixty-four characters.
``("neg", a)``
    ``-a``.
``("sat", a, b, ...)``
    The terms summed in 64 bits, then saturated to 32: ``<p>_sat((<p>_acc_t)a + b ...)``. A term
    ``("neg", x)`` is subtracted. The first term is widened unless it is a ``sh`` (already 64
    bits), negated or not; a sum of three terms or more is printed one term a line.
``("clamp", a, lo, hi)``
    ``a`` within [lo, hi]: ``<p>_clamp(a, lo, hi)``.
``("min", a, b)``
    The smaller: ``(a < b) ? a : b``.
``("imul", a, b)``
    The 32-bit product the plan proves in range (a sign times a word): ``(a * b)``.
``("sqrt_unit", a)``
    ``floor(sqrt(a 2^30))`` of a Q1.30 value: ``<p>_sqrt_unit(a)``.
``("to_cmd", a, shift)``
    A rotor command, ``a 2^-shift`` rounded within [0, 65535]: ``<p>_to_cmd(a, shift)``.
``("sign", a, b)``
    The sign of ``a - b``, 1, 0 or -1: ``sign_of_difference(a, b)``.
``("atan2", y, x)``
    The angle of (x, y) in the angle format: ``angle_atan2(y, x)``.
``("round_hi", hi, x)``
    ``hi + round(x 2^-32)``, the high word of a 64-bit sum, unsaturated (the caller proves that
    it fits): ``<p>_round_hi(hi, x)``.
``("sub_hi", hi, na, b)``
    ``hi - round(-na b 2^-32)``, the high word of one multiply-accumulate, unsaturated (the caller
    proves that it fits): ``<p>_sub_hi(hi, na, b)``.
``("hypot", a, b)``
    ``floor(sqrt(a² + b²))``, saturated: ``<p>_hypot(a, b)``.
``("clip", e, a, b)``
    ``sqrt(a b)`` with the sign of ``e``, as the statement ``(e, ("clip", e, a, b))`` only:
    ``clip_to_bound(&e, a, b)``, which sets ``e`` in place.
``("narrow", a)``
    A sum the plan proves fits in a word, narrowed to it unchecked: ``(<p>_q_t)(a)``.
``("gt", a, b)``, ``("eq", a, b)``
    ``a > b``, ``a == b``: an ``if``'s or a ``select``'s condition.
``("select", cond, a, b)``
    ``a`` where ``cond`` holds, else ``b``: ``(cond) ? (a) : (b)``, or the branch taken where the
    condition compares two known integers.
``("sum4", acc, x)``
    ``acc + x``, exact, as the statement ``(acc, ("sum4", acc, x))`` only: the C's sum by quarters
    of its pair ``(acc, rem)``, ``<p>_sum4(&acc, &rem, x)``, which holds sums past 64 bits.
``("rshift4", acc, shift)``
    That sum rounded, ``round(acc 2^-shift)``: ``<p>_rshift4(acc, rem, shift)``.

A statement ``(x, ("add", x, b, ...))`` is printed ``x += b ...``, ``(x, ("imul", x, n))`` with an
integer ``n`` ``x *= n``, and ``(e, ("clip", e, a, b))`` ``clip_to_bound(&e, a, b)``.
"""

import operator
import re
from dataclasses import dataclass

from . import kernels

__all__ = [
    "INTEGER",
    "Kernels",
    "bound",
    "c_lines",
    "evaluate",
    "execute",
    "run",
    "run_each",
    "run_over",
    "run_sequence",
    "to_c",
]

ONE_T = 1 << 30


def _prod(a, b):
    return a * b


@dataclass(frozen=True)
class Kernels:
    """The kernels an evaluation uses: the integers' by default; the integer model passes its
    counted product, and a test real arithmetic."""

    mul: object = kernels.rmul  #: ``mul(a, b, n)``: ``sat32(round(a b 2^-n))``
    sh: object = kernels.sh  #: ``sh(x, n)``: ``round(x 2^-n)``, a left shift for ``n < 0``
    prod: object = _prod  #: ``prod(a, b)``: the 64-bit product
    clip: object = kernels.clip  #: ``clip(e, a, b)``: ``sqrt(a b)`` with the sign of ``e``
    div: object = kernels.div  #: ``div(a, b, n)``: ``sat32(round(a 2^n / b))``


INTEGER = Kernels()  #: the plain integer kernels


def _shift(shift, shifts):
    return shift if isinstance(shift, int) else shifts[shift]


_INNERMOST = re.compile(r"\[([^\[\]]*)\]")  #: an index with no index inside it
_WORD = re.compile(r"\b[A-Za-z_]\w*\b")
_ARITHMETIC = re.compile(r"[\d\s+*()-]+")  #: an index of known terms, to be computed
_KNOWN_GROUP = re.compile(r"\(([\d\s+*-]+)\)")  #: a parenthesised part of known terms
_TABLE_ELEMENT = re.compile(r"\b([A-Za-z_]\w*)\[(\d+)\]")


def _index(text, bind):
    """Index ``text`` with the variables of ``bind`` replaced by their values: the integer where
    every term is known, else the text with its known parenthesised parts computed."""
    text = _WORD.sub(lambda m: str(bind[m.group(0)]) if isinstance(bind.get(m.group(0)), int) else m.group(0), text)
    if _ARITHMETIC.fullmatch(text):
        return str(eval(text))  # digits, + - * and parentheses only
    text = _KNOWN_GROUP.sub(lambda m: str(eval(m.group(1))), text)
    return text[4:] if text.startswith("0 + ") else text


def bound(name, bind):
    """``name`` with the index variables in ``bind`` replaced by their values, an index whose
    terms are all known computed: ``nu[hb + 1]`` with hb = 7 is ``nu[8]``, ``nu[hb + i]`` is
    ``nu[7 + i]``, ``M[j][l]`` with j = 1 ``M[1][l]``. A table in ``bind`` (a sequence) gives its
    element: ``P[sym[(9 * l) + k]]`` with l = 2, k = 1 and the table ``sym`` bound is ``P[e]``,
    ``e = sym[19]``; with l = 2 alone it is ``P[sym[18 + k]]``."""
    if "[" not in name or not bind:
        return name
    while True:
        text = _INNERMOST.sub(lambda m: f"[{_index(m.group(1), bind)}]", name)
        text = _TABLE_ELEMENT.sub(
            lambda m: str(bind[m.group(1)][int(m.group(2))]) if _is_table(bind.get(m.group(1))) else m.group(0), text
        )
        if text == name:
            return text
        name = text


def _is_table(value):
    return isinstance(value, tuple | list)


_LINE = 64  #: the longest sum printed on one line
_DECLARED = ("q_t ", "int8_t ")  #: the types a target may declare its local with


def _local(target):
    """The name a target sets: ``err`` of ``q_t err`` or ``int8_t sat`` (a declaration)."""
    return target.split(" ", 1)[1] if target.startswith(_DECLARED) else target


def evaluate(expr, values, consts, shifts, k=INTEGER, index=None):
    """The integer value of ``expr``.

    Parameters
    ----------
    values : dict
        The named values it reads.
    consts, shifts : dict
        The plan's constants (integers) and shifts, by name.
    k : Kernels
    index : dict, optional
        The values of the index variables its names use.
    """
    index = index or {}

    def ev(e):
        if isinstance(e, int):
            return e
        if isinstance(e, str):
            if e.startswith("C."):
                return consts[e[2:]]
            if isinstance(index.get(e), int):
                return index[e]
            return ONE_T if e == "ONE_T" else values[bound(e, index)]
        op, *args = e
        if op in ("mul", "pmul"):
            return k.mul(ev(args[0]), ev(args[1]), _shift(args[2], shifts))
        if op == "sum4":
            return ev(args[0]) + ev(args[1])
        if op == "rshift4":
            return kernels.rshift(ev(args[0]), _shift(args[1], shifts))
        if op == "select":
            return ev(args[1]) if ev(args[0]) else ev(args[2])
        if op == "prod":
            return k.prod(ev(args[0]), ev(args[1]))
        if op == "sh":
            return k.sh(ev(args[0]), _shift(args[1], shifts))
        if op == "neg":
            return -ev(args[0])
        if op == "add":
            return sum(ev(x) for x in args)
        if op == "sat":
            return kernels.sat32(sum(ev(x) for x in args))
        if op == "to_cmd":
            return kernels.to_cmd(ev(args[0]), _shift(args[1], shifts))
        if op == "clip":
            return k.clip(*map(ev, args))
        if op == "div":
            return k.div(ev(args[0]), ev(args[1]), _shift(args[2], shifts))
        if op == "narrow":
            return kernels.narrow(ev(args[0]))
        if op in _FUNCTIONS:
            return _FUNCTIONS[op](*map(ev, args))
        raise ValueError(f"unknown operation {op!r}")

    return ev(expr)


#: the operations that are a call of one C function on their operands: its name (``{p}`` the
#: core's prefix) and the function of the integers
_CALLS = {
    "clamp": ("{p}_clamp", kernels.clamp),
    "sqrt_unit": ("{p}_sqrt_unit", kernels.sqrt_q30),
    "sign": ("sign_of_difference", kernels.sign),
    "atan2": ("angle_atan2", kernels.atan2_q28),
    "hypot": ("{p}_hypot", kernels.hypot),
    "round_hi": ("{p}_round_hi", kernels.round_hi),
    "sub_hi": ("{p}_sub_hi", kernels.sub_hi),
}
#: the operations that are a C operator on their operands: its form and the function of the integers
_OPERATORS = {
    "min": ("({0} < {1}) ? {0} : {1}", min),
    "imul": ("({0} * {1})", _prod),
    "gt": ("{0} > {1}", operator.gt),
    "eq": ("{0} == {1}", operator.eq),
}
_FUNCTIONS = {op: fn for op, (_, fn) in (_CALLS | _OPERATORS).items()}  #: the integers' functions, by operation


def execute(statements, values, consts, shifts, k=INTEGER, index=None):
    """The reference run of ``statements``: each expression by :func:`evaluate`, in order;
    returns ``values`` with every target set. :func:`run` is tested against it."""
    index = index or {}
    for target, expr, *rest in statements:
        if target == "if":
            if evaluate(expr, values, consts, shifts, k, index):
                execute(rest[0], values, consts, shifts, k, index)
        else:
            values[bound(_local(target), index)] = evaluate(expr, values, consts, shifts, k, index)
    return values


def run(statements, values, consts, shifts, k=INTEGER, index=None):
    """Evaluate ``statements`` in order; returns ``values`` with every target set.

    The list is compiled once per index to a Python function of the same operations
    (:func:`_compile`), so that the integer model runs at the speed of code written by hand;
    :func:`evaluate` is the reference it is tested against.
    """
    if index:
        return run_each(statements, values, consts, shifts, k, None, (None,), index)
    return _call(_function(id(statements), statements, None, lambda: [{}]), values, consts, shifts, k)


def run_each(statements, values, consts, shifts, k=INTEGER, var="i", over=range(3), index=None):
    """:func:`run` for ``var`` = each of ``over`` in turn (the C's loop), as one compiled function.
    With ``var`` None it runs once, with ``index`` alone."""
    index = index or {}
    key = (id(statements), var, tuple(over), *index.items())
    f = _function(key, statements, None, lambda: [index] if var is None else [{**index, var: n} for n in over])
    return _call(f, values, consts, shifts, k)


def run_over(statements, values, consts, shifts, k=INTEGER, bindings=()):
    """:func:`run` once for each of ``bindings`` (dicts of index values) in turn, as one compiled
    function: a C loop whose body reads several indices."""
    f = _function(("over", id(statements), id(bindings)), statements, bindings, lambda: list(bindings))
    return _call(f, values, consts, shifts, k)


def run_sequence(steps, values, consts, shifts, k=INTEGER):
    """:func:`run` of each ``(statements, index)`` of ``steps`` in turn, as one compiled function:
    C loops whose bodies are several lists (a sum, then what it sets)."""
    f = _function(("sequence", id(steps)), steps, None, lambda: None)
    return _call(f, values, consts, shifts, k)


#: key -> (statements, bindings, function): each list's compiled function, by what it runs for
_COMPILED = {}


def _function(key, statements, bindings, make_bindings):
    """The compiled function cached under ``key``, compiled for ``make_bindings()`` if the entry
    is missing or another list's (or ``bindings``', where given) whose id was reused. Where
    ``make_bindings()`` gives None, ``statements`` are the ``(statements, index)`` steps themselves."""
    got = _COMPILED.get(key)
    if got is None or got[0] is not statements or got[1] is not bindings:
        index = make_bindings()
        steps = statements if index is None else [(statements, b) for b in index]
        got = _COMPILED[key] = (statements, bindings, _compile(steps))
    return got[2]


def _call(f, values, consts, shifts, k):
    """Run compiled function ``f`` on ``values`` with kernels ``k``; returns ``values``."""
    f(values, consts, shifts, k.mul, k.prod, k.sh, k.clip, k.div)
    return values


def _compile(steps):
    """One Python function running each ``(statements, index)`` of ``steps`` in turn."""
    body = [line for statements, index in steps for line in _python(statements, index)] or ["    pass"]
    scope = {"sat32": kernels.sat32, "to_cmd": kernels.to_cmd, "narrow": kernels.narrow, "rshift": kernels.rshift}
    scope |= _FUNCTIONS
    exec("def f(v, C, sh, mul, prod, shk, clipk, divk):\n" + "\n".join(body), scope)
    return scope["f"]


def _python(statements, index):
    """``statements`` as lines of Python with the index variables ``index`` bound."""

    def py(e):
        if isinstance(e, int):
            return str(e)
        if isinstance(e, str):
            if e.startswith("C."):
                return f"C[{e[2:]!r}]"
            if isinstance(index.get(e), int):
                return str(index[e])
            return str(ONE_T) if e == "ONE_T" else f"v[{bound(e, index)!r}]"
        op, *args = e
        shift = args[-1] if op in ("mul", "pmul", "sh", "to_cmd", "div", "rshift4") else None
        n = (str(shift) if isinstance(shift, int) else f"sh[{shift!r}]") if shift is not None else ""
        if op in ("mul", "pmul"):
            return f"mul({py(args[0])}, {py(args[1])}, {n})"
        if op == "prod":
            return f"prod({py(args[0])}, {py(args[1])})"
        if op == "sh":
            return f"shk({py(args[0])}, {n})"
        if op == "clip":
            return "clipk(" + ", ".join(py(x) for x in args) + ")"
        if op == "div":
            return f"divk({py(args[0])}, {py(args[1])}, {n})"
        if op == "narrow":
            return f"narrow({py(args[0])})"
        if op == "sum4":
            return f"({py(args[0])} + {py(args[1])})"
        if op == "rshift4":
            return f"rshift({py(args[0])}, {n})"
        if op == "select":
            return f"({py(args[1])} if {py(args[0])} else {py(args[2])})"
        if op == "neg":
            return f"(-{py(args[0])})"
        if op == "add":
            return "(" + " + ".join(py(x) for x in args) + ")"
        if op == "sat":
            return "sat32(" + " + ".join(py(x) for x in args) + ")"
        if op in _FUNCTIONS:
            return f"{op}(" + ", ".join(py(x) for x in args) + ")"
        if op == "to_cmd":
            return f"to_cmd({py(args[0])}, {n})"
        raise ValueError(f"unknown operation {op!r}")

    def lines(statements, indent):
        for t, e, *rest in statements:
            if t == "if":
                yield f"{indent}if {py(e)}:"
                yield from lines(rest[0], indent + "    ")
            else:
                yield f"{indent}v[{bound(_local(t), index)!r}] = {py(e)}"

    return list(lines(statements, "    "))


def to_c(expr, p, mul_kernel=None, indent="", bind=None):
    """``expr`` as C for the core with prefix ``p``.

    ``mul_kernel(shift)`` names the product kernel of a ``pmul`` (``<p>_mul`` if not given);
    ``indent`` is the continuation lines' indent of a sum printed one term a line; ``bind``
    gives the index variables C is to have as numbers.
    """
    P = p.upper()
    bind = bind or {}

    def terms(args, sep, widen=False):
        """The terms joined by + and -; ``widen`` casts the first to 64 bits unless it is a ``sh``."""
        text = ""
        for n, term in enumerate(args):
            neg = isinstance(term, tuple) and term[0] == "neg"
            operand = term[1] if neg else term
            if n == 0:
                wide = not widen or (isinstance(operand, tuple) and operand[0] == "sh")
                text = ("-" if neg else "") + ("" if wide else f"({p}_acc_t)") + c(operand)
            else:
                text += f"{sep}{'-' if neg else '+'} {c(operand)}"
        return text

    def shift_c(s):
        if isinstance(s, int):
            return str(s)
        return f"{P}_F_{s[2:]}" if s.startswith("F.") else f"{P}_SH_{s}"

    def c(e):
        if isinstance(e, int):
            return str(e)
        if isinstance(e, str):
            if e.startswith("C."):
                return f"{P}_C_{e[2:]}"
            if isinstance(bind.get(e), int):
                return str(bind[e])
            return f"{P}_ONE_T" if e == "ONE_T" else bound(e, bind)
        op, *args = e
        if op == "mul":
            return f"{p}_mul({c(args[0])}, {c(args[1])}, {shift_c(args[2])})"
        if op == "pmul":
            kernel = mul_kernel(args[2]) if mul_kernel is not None else f"{p}_mul"
            return f"{kernel}({c(args[0])}, {c(args[1])}, {shift_c(args[2])})"
        if op == "prod":
            return f"{p}_prod({c(args[0])}, {c(args[1])})"
        if op == "div":
            return f"{p}_div({c(args[0])}, {c(args[1])}, {shift_c(args[2])})"
        if op == "sh":
            return f"{p}_sh({c(args[0])}, {shift_c(args[1])})"
        if op == "neg":
            return f"-{c(args[0])}"
        if op == "add":
            line = terms(args, " ")
            return terms(args, "\n" + indent) if len(line) > _LINE else line
        if op == "sat":
            sep = "\n" + indent if len(args) >= 3 else " "
            return f"{p}_sat({terms(args, sep, widen=True)})"
        if op == "to_cmd":
            return f"{p}_to_cmd({c(args[0])}, {shift_c(args[1])})"
        if op == "narrow":
            return f"({p}_q_t)({c(args[0])})"
        if op == "rshift4":
            return f"{p}_rshift4({c(args[0])}, rem, {shift_c(args[1])})"
        if op == "select":
            cond = [c(a) for a in args[0][1:]]
            if args[0][0] == "eq" and all(x.isdigit() for x in cond):  # known: the branch it takes
                return c(args[1] if cond[0] == cond[1] else args[2])
            a, b = (f"({c(x)})" if isinstance(x, tuple) else c(x) for x in args[1:])
            return f"({c(args[0])}) ? {a} : {b}"
        if op in _CALLS:
            return f"{_CALLS[op][0].format(p=p)}({', '.join(map(c, args))})"
        if op in _OPERATORS:
            return _OPERATORS[op][0].format(*map(c, args))
        raise ValueError(f"unknown operation {op!r}")

    return c(expr)


def c_lines(statements, p, mul_kernel=None, indent="    ", bind=None):
    """``statements`` as C lines (without their newlines), each ``target = expression;``, an
    ``if`` as ``if (condition) {``, its statements indented, and ``}``."""
    out = []
    for target, expr, *comment in statements:
        if target == "if":
            out.append(f"{indent}if ({to_c(expr, p, mul_kernel, indent, bind)}) {{")
            out += c_lines(comment[0], p, mul_kernel, indent + "    ", bind)
            out.append(f"{indent}}}")
            continue
        if target.startswith("q_t "):
            lhs = f"{p}_{target}"
        else:
            lhs = target if target.startswith(_DECLARED) else bound(target, bind or {})
        assign = "="
        if isinstance(expr, tuple) and expr[0] == "clip" and expr[1] == target:
            bounds = ", ".join(to_c(a, p, bind=bind) for a in expr[2:])
            out.append(f"{indent}clip_to_bound(&{lhs}, {bounds});" + (f" /* {comment[0]} */" if comment else ""))
            continue
        if isinstance(expr, tuple) and expr[0] == "sum4" and expr[1] == target:
            out.append(f"{indent}{p}_sum4(&{lhs}, &rem, {to_c(expr[2], p, mul_kernel, indent, bind)});")
            continue
        if isinstance(expr, tuple) and expr[0] == "imul" and expr[1] == target and isinstance(expr[2], int):
            assign, expr = "*=", expr[2]
        if isinstance(expr, tuple) and expr[0] == "add" and expr[1] == target:
            assign, expr = "+=", ("add", *expr[2:]) if len(expr) > 3 else expr[2]
        line = f"{indent}{lhs} {assign} {to_c(expr, p, mul_kernel, indent + ' ' * 14, bind)};"
        out.append(line + (f" /* {comment[0]} */" if comment else ""))
    return out
