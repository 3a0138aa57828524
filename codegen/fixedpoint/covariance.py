"""The covariance predict ``P~ <- (I + E) P~ (I + E)ᵀ + Q``, written once in its saturating form, as
statements (:mod:`codegen.fixedpoint.expressions`) that the integer model runs and the fixed core's
``<prefix>_ekf_predict`` prints, and its proven fast path as rewrites of them.

``E`` (E's format, row-major 6×6) is non-zero in rows 0..5 only, at the columns ``cols[j]`` of
row ``j`` (the plan's ``jacobian_nz``), each below 6. The predict forms:

1. ``M = (I + E) P~`` on rows 0..5: for each row ``j`` and column ``k``, :data:`M_TERM` for each
   ``l`` of ``cols[j]``, then :data:`M_ENTRY`;
2. the dynamic block's upper triangle of ``M (I + E)ᵀ + Q``: for each column ``k`` < 6 and row
   ``j <= k``, :data:`P_TERM` for each ``l`` of ``cols[k]``, then :data:`P_ENTRY`;
3. the bias columns: M's, with Q on their diagonal (:data:`BIAS`, :data:`BIAS_DIAG`).

Names are the C's: ``E[i]``, ``M[j][k]``, ``q_diag[k]`` and ``P[sym[n]]``, P~(n // 9, n % 9) in its
symmetric storage, whose offsets are the table ``sym`` (:data:`SYM`; bound, a name is the stored
entry ``P[e]``). ``acc`` is a sum of up to five products of any two words, past 64 bits, which the
C keeps by quarters in ``(acc, rem)``; the C's loops zero it before each sum, and so do the
steps of :func:`program`.

Where ``predict_bound()`` proves that no sum leaves 32 bits, the C scales E by ``2^(32 - fe)``
(:func:`scale`) and rounds each sum by its 64-bit high word, unsaturated: :func:`rounded_rows`
and :func:`rounded_columns` rewrite the saturating lists so, and the tests hold the rewrites to
them.
"""

from functools import cache

from .conditioning import packed
from .expressions import bound

__all__ = [
    "BIAS",
    "BIAS_DIAG",
    "M_ENTRY",
    "M_TERM",
    "P_ENTRY",
    "P_TERM",
    "SYM",
    "program",
    "rounded_columns",
    "rounded_rows",
    "scale",
]

#: where P~(j, k) is stored, at 9 j + k: its upper triangle's offset (the C's ``sym``)
SYM = tuple(packed(min(j, k), max(j, k)) for j in range(9) for k in range(9))

_ZERO = (("acc", 0),)  #: the sum's start (the C's loop zeroes ``acc`` and ``rem``)

#: one product of row j of E and column k of P~ into the sum
M_TERM = (("acc", ("sum4", "acc", ("prod", "E[(6 * j) + l]", "P[sym[(9 * l) + k]]"))),)
#: M(j, k) = P~(j, k) + the sum, in P~'s format, saturated
M_ENTRY = (("M[j][k]", ("sat", "P[sym[(9 * j) + k]]", ("rshift4", "acc", "F.E"))),)
#: one product of row j of M and row k of E (column k of Eᵀ) into the sum
P_TERM = (("acc", ("sum4", "acc", ("prod", "M[j][l]", "E[(6 * k) + l]"))),)
#: P~(j, k) = M(j, k) + the sum, and Q on the diagonal, each saturated
P_ENTRY = (
    ("v", ("sat", "M[j][k]", ("rshift4", "acc", "F.E"))),
    ("if", ("eq", "j", "k"), (("v", ("sat", "v", "q_diag[k]")),)),
    ("P[sym[(9 * j) + k]]", "v"),
)
#: P~(j, k) of a bias column k (6..8) and a dynamic row j: M's
BIAS = (("P[sym[(9 * j) + k]]", "M[j][k]"),)
#: a bias's variance: Q added, saturated
BIAS_DIAG = (("P[sym[(9 * k) + k]]", ("sat", "P[sym[(9 * k) + k]]", "q_diag[k]")),)


@cache
def program(cols):
    """The predict's steps ``(statements, index)`` in the C's order, for E's non-zero columns
    ``cols`` (a tuple of six tuples): what :func:`~codegen.fixedpoint.expressions.run_sequence` runs."""
    steps = []
    for j in range(6):
        for k in range(9):
            steps += [(_ZERO, {}), *((M_TERM, {"j": j, "k": k, "l": n, "sym": SYM}) for n in cols[j])]
            steps.append((M_ENTRY, {"j": j, "k": k, "sym": SYM}))
    for k in range(6):
        for j in range(k + 1):
            steps += [(_ZERO, {}), *((P_TERM, {"j": j, "k": k, "l": n}) for n in cols[k])]
            steps.append((P_ENTRY, {"j": j, "k": k, "sym": SYM}))
    for k in range(6, 9):
        steps += [(BIAS, {"j": j, "k": k, "sym": SYM}) for j in range(6)]
        steps.append((BIAS_DIAG, {"k": k, "sym": SYM}))
    return tuple(steps)


@cache
def scale(fe):
    """E's entry ``E[k]`` times ``2^(32 - fe)``, to Q-1.32 (its fast path's format), for each non-zero k."""
    return (("E[k]", ("imul", "E[k]", 2 ** (32 - fe))),)


def _rounded(entry, term, cols, bind):
    """``entry``'s saturated sum of ``term`` over ``cols`` as the high word of the 64-bit sum,
    unsaturated, with ``bind``'s indices: ``(target, round_hi(base, Σ prod))``."""
    target, (_, base, _) = _bind_expr(entry[:2], bind)
    prods = [_bind_expr(term[0][1][2], {**bind, "l": n}) for n in cols]
    if not prods:
        return target, base
    return target, ("round_hi", base, prods[0] if len(prods) == 1 else ("add", *prods))


@cache
def rounded_rows(cols):
    """M's rows by the high word: for each row ``j``, its statement for the C's column ``k``."""
    return tuple((j, (_rounded(M_ENTRY[0], M_TERM, cols[j], {"j": j, "sym": SYM}),)) for j in range(6))


@cache
def rounded_columns(cols):
    """The dynamic block's columns by the high word, Q added unsaturated on the diagonal: for each
    column ``k``, its statements for the C's row ``j``, with ``j`` bound too in column 0 (one row)."""
    out = []
    for k in range(6):
        bind = {"k": k, "j": 0, "sym": SYM} if k == 0 else {"k": k, "sym": SYM}
        target, total = _rounded(P_ENTRY[0], P_TERM, cols[k], bind)
        diag = ("select", ("eq", "j", "k"), ("add", "v", "q_diag[k]"), "v")
        out.append((k, (("q_t " + target, total), (bound(P_ENTRY[2][0], bind), _bind_expr(diag, bind)))))
    return tuple(out)


def _bind_expr(expr, bind):
    """``expr`` with ``bind``'s indices in its names (and its index variables as their values)."""
    if isinstance(expr, str):
        return bind[expr] if isinstance(bind.get(expr), int) else bound(expr, bind)
    if isinstance(expr, tuple):
        return tuple(_bind_expr(x, bind) for x in expr)
    return expr
