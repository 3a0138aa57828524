"""A fused scalar's update, written once, in its saturating form: the innovation gate, ``1/s``,
the gain ``k = v / s``, the correction ``delta += k innov`` and ``P~ -= k vᵀ`` on the upper
triangle, as statements (:mod:`codegen.fixedpoint.expressions`) that the integer model runs and
``update_<group>`` of ``core/ekf_update.c.j2`` prints.

The lists read the row :mod:`codegen.fixedpoint.scalar_row` gives (``v``, ``innov``, ``s``) and
name what the C names: ``kk[j]`` the gain, ``delta[j]``, and ``ekf->P[e]`` the covariance's
entry ``(j, m)``, ``j <= m``, at ``e`` in its symmetric storage
(:func:`codegen.fixedpoint.conditioning.packed`). ``GAIN`` and ``CORRECTION`` run for each state
``j``; ``RANK_ONE`` for each ``(j, m, e)`` of :data:`UPPER`.

The fixed build's proven fast paths round by a product's high word where no sum can saturate.
:func:`split` is the rewrite of the gain's and the correction's product that the C takes where
its ``split()`` or ``split_within()`` finds the factors; the tests hold it to these saturating
lists, which are what the C falls back to. :func:`scaled_rank_one` is the rank-one update's:
the body of the C's straight-line ``rank_one()``, run where ``split_within()`` proves that no
entry saturates. The tests of when those factors exist are the template's.
"""

from functools import cache

from .conditioning import packed

__all__ = ["UPPER", "correction", "gain", "gate", "inverse", "rank_one", "scale", "scaled_rank_one", "split"]

#: the upper triangle's ``(j, m, e)`` in storage order, the index bindings of :func:`rank_one`
UPPER = tuple({"j": j, "m": m, "e": packed(j, m)} for j in range(9) for m in range(j, 9))


def gate(keys, nu="innov", s="s"):
    """Whether innovation ``nu`` of variance ``s`` fails the gate, ``nu² > gate² s``, in the
    formats of the group whose plan names are ``keys``: an ``if``'s condition."""
    return ("gt", ("sh", ("prod", nu, nu), keys.gate_l), ("sh", ("prod", "C.GATE2", s), keys.gate_r))


def inverse(keys):
    """``1/s`` in the group's format: the only division of the update."""
    return (("inv_s", ("div", "ONE_T", "s", keys.inv), "1/s: the only division of the update"),)


def gain(keys):
    """``k_j = v_j / s``, for each state ``j``."""
    return (("kk[j]", ("mul", "v[j]", "inv_s", keys.vinv)),)


def correction(keys):
    """``delta_j += k_j innov``, saturated, for each state ``j``."""
    return (("delta[j]", ("sat", "delta[j]", ("mul", "kk[j]", "innov", keys.km))),)


def rank_one(keys):
    """``P~(j, m) -= k_j v_m``, saturated, for each ``(j, m, e)`` of :data:`UPPER`."""
    return (("ekf->P[e]", ("sat", "ekf->P[e]", ("neg", ("sh", ("prod", "kk[j]", "v[m]"), keys.kv)))),)


def _product(statement):
    """``(hi, a, b)`` of a product statement: ``(x, mul(a, b, n))``, ``hi`` 0, or
    ``(x, sat(x, mul(a, b, n)))``, ``hi`` the target ``x``."""
    target, expr = statement[:2]
    if expr[0] == "mul":
        return 0, expr[1], expr[2]
    if expr[0] == "sat" and len(expr) == 3 and expr[1] == target and expr[2][0] == "mul":
        return target, expr[2][1], expr[2][2]
    raise ValueError(f"not a product, nor a product added to its target: {statement!r}")


def scale(statement, factor="mb"):
    """The second operand ``b`` of :func:`split`'s product in ``statement`` times the power of two
    ``factor``: a declaration of ``<b>_sc``, a 32-bit product that the factor's choice keeps in range."""
    b = _product(statement)[2]
    return (f"q_t {b}_sc", ("imul", b, factor))


def split(statement, factor="ma"):
    """The proven fast path of a product: ``(x, mul(a, b, n))`` as ``(x, round_hi(0, prod(a ma, b_sc)))``,
    and ``(x, sat(x, mul(a, b, n)))`` as ``(x, round_hi(x, prod(a ma, b_sc)))``, one SMULL or SMLAL.

    ``ma = 2^sa`` (``factor``) and ``mb = 2^sb`` of :func:`scale`'s ``b_sc``, ``sa + sb = 32 - n``,
    make the product ``a b 2^(32 - n)``, and its rounded high word is ``round(a b 2^-n)`` added
    to ``hi``. It equals the saturating statement where ``a ma`` and ``b mb`` fit in a word and
    neither the product's rounding nor its sum with ``x`` leaves one: what the C's ``split()``
    and ``split_within()`` test before they take it.
    """
    hi, a, b = _product(statement)
    return statement[0], ("round_hi", hi, ("prod", ("imul", a, factor), f"{b}_sc"))


@cache
def scaled_rank_one():
    """The fast path of :func:`rank_one`, written out over :data:`UPPER`: ``P[e] -= round(k_j v_m 2^-n)``
    as the high word of one SMLAL of ``-k_j mk`` and ``v_m mv``.

    ``mk = 2^sk`` and ``mv = 2^sv``, ``sk + sv = 32 - n``, are the factors the C's ``split_within()``
    found for the group's shift ``n``, so that ``k_j mk`` and ``v_m mv`` fit in a word and no entry
    leaves one. It names what the C's ``rank_one(P, k, v, mk, mv)`` names: the nine scaled ``v_m``
    once (``v0..v8``), then for each ``j`` the negated scaled gain ``nk`` and the row's entries.
    """
    out = [("q_t nmk", ("neg", "mk"))]
    out += [(f"q_t v{m}", ("imul", f"v[{m}]", "mv")) for m in range(9)]
    for j in range(9):
        out.append(("q_t nk" if j == 0 else "nk", ("imul", f"k[{j}]", "nmk")))
        out += [(f"P[{u['e']}]", ("sub_hi", f"P[{u['e']}]", "nk", f"v{u['m']}")) for u in UPPER if u["j"] == j]
    return tuple(out)
