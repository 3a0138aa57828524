"""The covariance's conditioning, written once: the statements
(:mod:`codegen.fixedpoint.expressions`) that the integer model runs and the core's
``condition()`` prints.

The scaled covariance P~ is held as its upper triangle by rows, ``P[0..44]``
(:func:`packed`). The diagonal goes into [P_FLOOR, P_MAX] (``d0..d8``, the clamped values); an
off-diagonal entry whose square exceeds the product of its clamped diagonal entries
(Cauchy-Schwarz) is clipped to ``sqrt(dj dk)``, its sign kept (``clip_to_bound``). What the
fixed-point core returns beside it, the bound every ``|P~|`` then keeps (the next predict's
proofs start from it), is the core's fast path and is printed by the template alone.
"""

__all__ = ["STATEMENTS", "packed"]


def packed(j, k):
    """Index of P~(j, k), j <= k, in the covariance's symmetric storage (upper triangle by rows)."""
    return 9 * j - j * (j - 1) // 2 + k - j


def _entry(j, k):
    return f"P[{packed(j, k)}]"


STATEMENTS = (
    *((f"q_t d{j}", ("clamp", _entry(j, j), "C.P_FLOOR", "C.P_MAX")) for j in range(9)),
    *((_entry(j, j), f"d{j}") for j in range(9)),
    *(
        (
            "if",
            ("gt", ("prod", _entry(j, k), _entry(j, k)), ("prod", f"d{j}", f"d{k}")),
            ((_entry(j, k), ("clip", _entry(j, k), f"d{j}", f"d{k}")),),
        )
        for j in range(9)
        for k in range(j + 1, 9)
    ),
)
