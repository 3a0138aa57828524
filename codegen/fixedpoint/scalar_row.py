"""A fused scalar's row, written once: ``v = P~ h``, the innovation corrected for the update so
far, and ``s = hᵀ v + r``, as statements (:mod:`codegen.fixedpoint.expressions`) that the integer
model runs and ``<p>_ekf_update`` prints, one block a scalar.

Scalar ``i`` reads its Jacobian row ``H[i][c]`` at the states ``cols`` it touches (its
structural non-zeros: no product with a zero is formed), the covariance ``ekf->P`` in its
symmetric storage (:func:`codegen.fixedpoint.conditioning.packed`), its innovation ``nu[i]`` and
the running correction ``delta``; it sets ``h0..``, ``v[0..8]``, ``innov`` and ``s``. Every sum
is saturated. :func:`unsaturated` is the one rewrite the C takes: where the plan proves that a
row of constants cannot saturate ``v`` whatever ``P~`` holds (``plan.unsaturated_sums``), the
saturation becomes a narrowing.
"""

from .conditioning import packed

__all__ = ["statements", "unsaturated"]


def _sum(terms):
    return terms[0] if len(terms) == 1 else ("add", *terms)


def statements(i, cols, keys):
    """Scalar ``i``'s row touching states ``cols``, of the group whose plan names are ``keys``
    (:class:`~codegen.fixedpoint.keys.GroupKeys`): ``(heads, v, tail)``, the row's ``h0..``, the
    nine statements of ``v`` and those of ``innov`` and ``s``."""
    heads = tuple((f"q_t h{n}", f"H[{i}][{c}]") for n, c in enumerate(cols))
    v = tuple(
        (
            f"v[{m}]",
            (
                "sat",
                (
                    "sh",
                    _sum([("prod", f"ekf->P[{packed(min(c, m), max(c, m))}]", f"h{n}") for n, c in enumerate(cols)]),
                    keys.ph,
                ),
            ),
        )
        for m in range(9)
    )
    innov = (
        "sat",
        f"nu[{i}]",
        ("neg", ("sh", _sum([("prod", f"h{n}", f"delta[{c}]") for n, c in enumerate(cols)]), keys.hd)),
    )
    s = ("sat", ("sh", _sum([("prod", f"h{n}", f"v[{c}]") for n, c in enumerate(cols)]), keys.hv), f"C.{keys.r}")
    return heads, v, (("innov", innov), ("s", s))


def unsaturated(statement):
    """``(x, sat(sh(...)))`` as ``(x, narrow(sh(...)))``: the row's sum, proven to fit, narrowed
    to a word without the saturation's test."""
    target, (op, term) = statement
    if op != "sat" or term[0] != "sh":
        raise ValueError(f"not a saturated shift: {statement!r}")
    return target, ("narrow", term)
