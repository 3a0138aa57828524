"""The integrators' arithmetic, written once: statements (:mod:`codegen.fixedpoint.expressions`)
that the integer model runs and the core's ``<p>_ctrl_integrate`` prints, for channel ``i``.

The increment ``inc`` is the channel's error ``e[i]`` (X) times Ts (I); ``sat`` is the sign of
the controller's own cut of the demand (``u_raw[i]`` against ``u[i]``). Between the lists lies
the conditional integration, written beside them in the template and the model: where the
controller did not cut, the mixer's cut counts, and the integral is held while its increment
pushes the demand further into the cut. Otherwise it takes the increment, saturated, then
clamped to the gain set's limit ``g->i_max[i]``.
"""

__all__ = ["INCREMENT", "UPDATE"]

#: the increment and the controller's cut
INCREMENT = (
    ("q_t inc", ("pmul", "e[i]", "C.TS_I", "TS_I")),
    ("int8_t sat", ("sign", "u_raw[i]", "u[i]")),
)

#: the integral with its increment, within its limit
UPDATE = (("c->integ[i]", ("clamp", ("sat", "c->integ[i]", "inc"), ("neg", "g->i_max[i]"), "g->i_max[i]")),)
