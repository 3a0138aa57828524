"""The scenario criteria the design can predict, checked before anything is built.

The square scenario's step criteria (overshoot, settling) on its axes are predicted by the loop
that flies (:mod:`.flown`, estimator and rotor lag). The prediction is linear: it holds to
within 1 % of overshoot for small steps (``tests/test_flown.py``), and the square's 20° and 40°
steps move the rig away from level, where the rotors' ω² and the attitude kinematics are not
linear. :data:`TOLERANCE` is how far the flown square's steps were from the prediction, measured
(``docs/sitl.md``), rounded up. A criterion the prediction misses by less than that is reported
as one the flight may fail, with the nearest weights predicted to pass: the channel's integral
weight scaled down, the weight that sets the overshoot through the rotor lag.
"""

from dataclasses import dataclass, replace

import numpy as np

from ..criteria import CRITERIA, SQUARE_AXES
from ..errors import PredictedFailureError
from ..spec import CHANNELS
from .flown import estimator_at_level, loop_matrices, scenario_predictions, steps

__all__ = ["TOLERANCE", "Shortfall", "report_shortfalls", "shortfalls"]

#: how far a flown square step is from the prediction, ``(below, above)``: overshoot in
#: percentage points, settling time as a fraction of the predicted one. Measured over the
#: square's 20° and 40° steps on six rigs (tests/test_flown.py): -14.4 to +4.4 points and -27 %
#: to +6.6 %. The flight rarely overshoots more than predicted (its first, smaller step does).
#: The other scenarios' bands, measured the same way (as fractions of the prediction): level's
#: time to converge -29 % to +47 %; the disturbance's peak -15 % to -8 % and its recovery -26 %
#: to -8 %; the release's recovery +13 % to +45 % (the sensors' biases leave an offset that
#: the recovery's 0.5° band then has to absorb); lqr_compare's peaks -17 % to -9 %.
#: added_mass's settling, in its own band (5 % or 1°) on the rig with its masses: -27 % to +9.9 %.
TOLERANCE = {
    "overshoot_pct": (-15.0, 5.0),
    "settling_frac": (-0.30, 0.10),
    "converge_frac": (-0.35, 0.55),
    "peak_frac": (-0.20, 0.05),
    "recovery_frac": (-0.30, 0.05),
    "release_frac": (0.05, 0.55),
    "added_mass_settling_frac": (-0.30, 0.15),
}
SCALE_FLOOR = 0.02  #: the smallest integral-weight scale the search looks at
SCALE_STEP = 0.85  #: the search's step down from the spec's integral weight


@dataclass(frozen=True)
class Shortfall:
    """A criterion the flight may fail: what is predicted, the limit, and the nearest weights that pass."""

    scenario: str
    channel: str
    criterion: str  #: key of :data:`codegen.criteria.CRITERIA`
    predicted: float
    limit: float
    margin: float  #: how much more the flight may give than the prediction
    unit: str
    suggestion: str  #: the nearest weights predicted to pass, or why there are none

    def __str__(self):
        what = WHAT[self.criterion]
        return (
            f"{self.scenario}: {self.channel} {what} predicted {self.predicted:.3g} {self.unit}, and flown up "
            f"to {self.margin:.2g} {self.unit} more, against the criterion's {self.limit:g} {self.unit}: the "
            f"flight may fail it; {self.suggestion}"
        )


def _checks(step):
    """``(criterion, predicted, limit, margin, unit, fails)`` of one predicted step on the square's criteria."""
    c = CRITERIA["square"]
    over, settle = step["overshoot_pct"], step["settling_time_2pct"]
    tol_o, tol_s = TOLERANCE["overshoot_pct"][1], TOLERANCE["settling_frac"][1] * settle
    return [
        ("overshoot_max_pct", over, c["overshoot_max_pct"], tol_o, "%", over + tol_o > c["overshoot_max_pct"]),
        ("settling_max", settle, c["settling_max"], tol_s, "s", settle + tol_s > c["settling_max"]),
    ]


def _nearest(d, ch):
    """The largest scale of ``ch``'s integral weight whose design is feasible and predicted to pass."""
    c = d.channels[ch]
    K = d.gain_matrix("game")
    i = CHANNELS.index(ch)
    Q = c.problem.Q
    est = estimator_at_level(d.spec)

    def passes(s):
        Qs = Q.copy()
        Qs[2, 2] *= s
        g = replace(c.problem, Q=Qs).solve(c.Ts, c.discretization)
        if not g.ok:
            return False, None
        Ks = K.copy()
        Ks[i] = g.K[0]
        Phi, Gam, *_ = loop_matrices(d.spec, d.model.kappa, Ks, est)
        step = steps(Phi, Gam, d.spec.control.Ts)[i]
        return not any(f[-1] for f in _checks(step)), step

    # down from 1 in steps of 15 % to the first scale that passes, then its edge by bisection: a
    # low enough integral weight settles too slowly, so the passing scales are a band, not a floor
    hi, lo, step = 1.0, None, None
    while hi * SCALE_STEP >= SCALE_FLOOR:
        ok, st = passes(hi * SCALE_STEP)
        if ok:
            lo, step = hi * SCALE_STEP, st
            break
        hi *= SCALE_STEP
    if lo is None:
        return f"no scale of the integral weight down to {SCALE_FLOOR:g} passes: lower Q or raise R"
    for _ in range(8):
        mid = np.sqrt(lo * hi)
        ok, st = passes(mid)
        if ok:
            lo, step = mid, st
        else:
            hi = mid
    q = np.diag(Q).copy()
    printed = float(f"{q[2] * lo * 0.99:.3g}")  # three figures, below the edge: the weight as printed passes
    ok, shown_step = passes(printed / q[2])
    if ok:
        lo, step = printed / q[2], shown_step
    q[2] *= lo
    shown = ", ".join(f"{v:.4g}" for v in q)
    return (
        f"the nearest weights predicted to pass: [control.{ch}] Q = [{shown}] (the integral's weight × {lo:.2f}: "
        f"overshoot {step['overshoot_pct']:.1f} %, settling {step['settling_time_2pct']:.2f} s)"
    )


def _other_scenarios(d):
    """The level and disturbance criteria the loop that flies may miss, the band's worse side
    added: ``(scenario, channel, criterion, predicted, limit, margin, unit)``."""
    p = scenario_predictions(d)
    out = []
    lim = CRITERIA["level"]["converge_within"]
    for ch, t in p["level"].items():
        m = TOLERANCE["converge_frac"][1] * t
        if t + m > lim:
            out.append(("level", ch, "converge_within", t, lim, m, "s"))
    c = CRITERIA["disturbance"]
    for ch, a in p["disturbance"].items():
        for key, value, limit, kind, unit in (
            ("peak_max", a["dist_peak"], c["peak_max"], "peak_frac", "°"),
            ("recovery_max", a["dist_recovery"], c["recovery_max"], "release_frac", "s"),
        ):
            m = TOLERANCE[kind][1] * value
            if value + m > limit:
                out.append(("disturbance", ch, key, value, limit, m, unit))
    return out


WHAT = {
    "overshoot_max_pct": "overshoot",
    "settling_max": "settling time",
    "converge_within": "time to level",
    "peak_max": "peak deviation",
    "recovery_max": "recovery",
}


def shortfalls(d):
    """Every criterion the design's loop that flies may fail, as :class:`Shortfall` (empty: none,
    or no prediction: an infeasible design, or an augmentation other than integral_error). The
    square's come with the nearest weights predicted to pass; level's and the disturbance's with
    none (the integral weight is not what sets them)."""
    out = []
    for ch in SQUARE_AXES:
        if ch not in d.flown:
            continue
        failing = [f for f in _checks(d.flown[ch]["lqg"]["step"]) if f[-1]]
        if failing:
            hint = _nearest(d, ch)
            out += [Shortfall("square", ch, k, v, lim, m, unit, hint) for k, v, lim, m, unit, _ in failing]
    if d.flown:
        hint = "no weights are searched for this criterion"
        out += [Shortfall(*f, hint) for f in _other_scenarios(d)]
    return out


def report_shortfalls(found, warn, strict):
    """Each of ``found`` (:func:`shortfalls`) to ``warn(text)``; the first raised as
    :class:`~codegen.errors.PredictedFailureError` when ``strict``."""
    for s in found:
        if strict:
            raise PredictedFailureError(f"--strict: {s}")
        warn(f"warning: {s}")
