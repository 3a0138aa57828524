"""A fused scalar's update, written once, in its saturating form: the innovation gate, ``1/s``,
the gain ``k = v / s``, the correction ``delta += k innov`` and ``P~ -= k vᵀ`` on the upper
triangle, as statements (:mod:`codegen.fixedpoint.expressions`) that the integer model runs and
``update_<group>`` of ``core/ekf_update.c.j2`` prints.

The lists read the row :mod:`codegen.fixedpoint.scalar_row` gives (``v``, ``innov``, ``s``) and
name what the C names: ``kk[j]`` the gain, ``delta[j]``, and ``ekf->P[e]`` the covariance's
entry ``(j, m)``, ``j <= m``, at ``e`` in its symmetric storage
(:func:`codegen.fixedpoint.conditioning.packed`). ``GAIN`` and ``CORRECTION`` run for each state
``j``; ``RANK_ONE`` for each ``(j, m, e)`` of :data:`UPPER`. The fixed build's proven fast paths
(``split``, ``split_within`` and ``rank_one``, which round by a product's high word where no sum
can saturate) are the template's; these lists are what they fall back to, and what they must equal.
"""

from .conditioning import packed

__all__ = ["UPPER", "correction", "gain", "gate", "inverse", "rank_one"]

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
