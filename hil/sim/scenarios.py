"""The paper's experiments (section 5) as scenarios with metrics and documented pass criteria.

Each scenario gives a duration, initial state, set-point profile, plant options and the
criteria it must meet. Metrics are computed on the *true* attitude of the plant; the
estimate is reported beside it. Criteria (degrees unless stated) are in :data:`CRITERIA`
and docs/sitl.md.
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np

from codegen.criteria import (
    ADDED_MASS_KG,
    ARM_FORCE,
    CRITERIA,
    DISTURBANCE_AXES,
    LEVEL_START_DEG,
    SCENARIOS,
    SQUARE_AXES,
    level_band,
)
from codegen.design.analysis import converge_time, recovery_time

from .plant import AddedMass, Disturbance, PlantOptions

__all__ = ["CRITERIA", "SCENARIOS", "Check", "Scenario", "checks", "evaluate", "metrics"]

DEG = math.pi / 180.0
AXES = ("roll", "pitch", "yaw")


def square(amplitude, freq, t0=0.0):
    """Square wave of ``amplitude`` rad at ``freq`` Hz, starting high at ``t0``."""

    def f(t):
        if t < t0:
            return 0.0
        return amplitude if math.floor(2 * freq * (t - t0)) % 2 == 0 else -amplitude

    return f


def steps(times, values):
    """Piecewise-constant profile: ``values[i]`` from ``times[i]`` on (0 before)."""

    def f(t):
        v = 0.0
        for ti, vi in zip(times, values, strict=True):
            if t >= ti:
                v = vi
        return v

    return f


@dataclass(frozen=True)
class Scenario:
    """One experiment."""

    name: str
    figure: str
    duration: float
    x0: tuple
    profile: tuple  #: three callables t -> rad
    plant: PlantOptions
    axes: tuple  #: axes the criteria apply to
    controllers: tuple = ("game",)
    notes: str = ""

    def reference(self, t):
        return np.array([f(t) for f in self.profile])


def _zero(_t):
    return 0.0


def build(spec):
    """The scenarios for ``spec`` (the disturbance torque uses its rotor arm)."""
    torque = ARM_FORCE * spec.rotor.d_cg
    r = spec.rotor.d_cg
    dist = (Disturbance(tuple(torque if ax in DISTURBANCE_AXES else 0.0 for ax in AXES), 20.0, 60.0),)
    sq = square(20 * DEG, 0.02, 5.0)
    # added masses split at ±r so that they change inertia without a net gravity torque
    mr, mp = ADDED_MASS_KG["roll"] / 2, ADDED_MASS_KG["pitch"] / 2
    masses = (
        AddedMass(mr, (0.0, r, 0.0)),
        AddedMass(mr, (0.0, -r, 0.0)),
        AddedMass(mp, (r, 0.0, 0.0)),
        AddedMass(mp, (-r, 0.0, 0.0)),
    )
    # one axis moves at a time, 5 s apart, so each step response is seen on its own
    tracking = (
        steps((2, 17), (10 * DEG, -10 * DEG)),
        steps((7, 22), (-10 * DEG, 10 * DEG)),
        steps((12, 27), (15 * DEG, -15 * DEG)),
    )
    return {
        "level": Scenario(
            "level",
            "Figs 12-13",
            10.0,
            (0, 0, 0, *(a * DEG for a in LEVEL_START_DEG)),
            (_zero, _zero, _zero),
            PlantOptions(seed=1),
            AXES,
            notes="from (10°, -10°, 20°) to level",
        ),
        "square": Scenario(
            "square",
            "Fig 14",
            105.0,
            (0, 0, 0, 0, 0, 0),
            (sq, sq, _zero),
            PlantOptions(seed=2),
            SQUARE_AXES,
            notes="roll and pitch track a ±20° square wave at 0.02 Hz",
        ),
        "disturbance": Scenario(
            "disturbance",
            "Fig 15",
            80.0,
            (0, 0, 0, 0, 0, 0),
            (_zero, _zero, _zero),
            PlantOptions(disturbances=dist, seed=3),
            DISTURBANCE_AXES,
            notes=f"{ARM_FORCE} N at the rotor arm = {torque:.3g} N·m on roll and pitch, 20-60 s",
        ),
        "added_mass": Scenario(
            "added_mass",
            "Fig 16",
            32.0,
            (0, 0, 0, 0, 0, 0),
            tracking,
            PlantOptions(added_masses=masses, seed=4),
            AXES,
            notes="+50 g on the roll axis and +100 g on the pitch axis (split at ±d_cg), all three axes tracking steps",
        ),
        "lqr_compare": Scenario(
            "lqr_compare",
            "Fig 17",
            80.0,
            (0, 0, 0, 0, 0, 0),
            (_zero, sq, _zero),
            PlantOptions(disturbances=dist, seed=5),
            ("pitch",),
            controllers=("game", "lqr"),
            notes="pitch square wave plus the disturbance, game against LQR",
        ),
    }


def _axis_metrics(t, y, r, u, Ts, band_frac=0.02, band_deg=0.5, cuts=()):
    """Step metrics of one axis (y, r in rad) from each of its set-point changes to the next
    change of any axis (``cuts``, sample indices), so cross-coupling from other axes' steps
    is not counted as this axis's settling."""
    e = y - r
    out = {
        "iae": float(np.sum(np.abs(e)) * Ts / DEG),
        "rms_error": float(np.sqrt(np.mean(e**2)) / DEG),
        "effort": float(np.sum(u**2) * Ts),
    }
    segs = []
    changes = [0, *(np.nonzero(np.abs(np.diff(r)) > 1e-12)[0] + 1), len(t)]
    for i0, i1 in itertools.pairwise(changes):
        later = [c for c in cuts if c > i0]
        i1 = min([i1, *later])
        if i0 == 0 or i1 - i0 < 10:
            continue
        r1, r0 = r[i0], r[i0 - 1]
        step = r1 - r0
        a = t[i0]
        ys = y[i0:i1]
        ts = t[i0:i1] - t[i0]
        frac = (ys - r0) / step
        rise = ts[np.argmax(frac >= 0.9)] - ts[np.argmax(frac >= 0.1)] if np.any(frac >= 0.9) else math.inf
        outside = np.nonzero(np.abs(ys - r1) > max(band_frac * abs(step), band_deg * DEG))[0]
        settle = 0.0 if outside.size == 0 else (ts[outside[-1] + 1] if outside[-1] + 1 < len(ts) else math.inf)
        tail = ys[ts >= ts[-1] - 2.0]
        segs.append(
            {
                "t": float(a),
                "step_deg": float(step / DEG),
                "rise_time": float(rise),
                "settling_time": float(settle),
                "overshoot_pct": float(max(0.0, np.max(frac) - 1.0) * 100.0),
                "ss_error": float(np.mean(np.abs(tail - r1)) / DEG),
            }
        )
    out["steps"] = segs
    return out


def metrics(sc, tr, Ts):
    """Metrics of a trace: per axis step metrics, disturbance response, saturation."""
    res = {"axes": {}}
    cuts = sorted({int(j) + 1 for i in range(3) for j in np.nonzero(np.abs(np.diff(tr.reference[:, i])) > 1e-12)[0]})
    for i, ax in enumerate(AXES):
        y, r = tr.truth[:, 3 + i], tr.reference[:, i]
        if ax == "yaw":
            y = r + (y - r + math.pi) % (2 * math.pi) - math.pi
        c = CRITERIA[sc.name]
        m = _axis_metrics(tr.t, y, r, tr.u[:, i], Ts, c.get("band_frac", 0.02), c.get("band_deg", 0.5), cuts)
        m["estimation_rms"] = float(
            np.sqrt(np.mean(((tr.estimate[:, 3 + i] - tr.truth[:, 3 + i] + math.pi) % (2 * math.pi) - math.pi) ** 2))
            / DEG
        )
        m["final_error"] = float(abs(y[-1] - r[-1]) / DEG)
        res["axes"][ax] = m
    if sc.name == "level":
        for i, ax in enumerate(AXES):
            e = (tr.truth[:, 3 + i] - tr.reference[:, i] + math.pi) % (2 * math.pi) - math.pi
            res["axes"][ax]["converge_time"] = converge_time(tr.t, e / DEG, level_band(ax))
    sat = np.any((tr.rotor <= 0.0) | (tr.rotor >= 1.0), axis=1)
    res["saturated_fraction"] = float(np.mean(sat))
    d = np.any(np.abs(tr.disturbance) > 0, axis=1)
    if np.any(d):
        on, off = tr.t[np.argmax(d)], tr.t[len(d) - 1 - np.argmax(d[::-1])]
        for i, ax in enumerate(AXES):
            if not np.any(tr.disturbance[:, i]):
                continue
            e = (tr.truth[:, 3 + i] - tr.reference[:, i]) / DEG
            m = res["axes"][ax]
            m["dist_peak"] = float(np.max(np.abs(e[(tr.t >= on) & (tr.t <= on + 5.0)])))
            m["dist_recovery"] = recovery_time(tr.t, e, on, 0.5)
            m["release_peak"] = (
                float(np.max(np.abs(e[(tr.t > off) & (tr.t <= off + 5.0)]))) if np.any(tr.t > off) else 0.0
            )
            m["release_recovery"] = recovery_time(tr.t, e, off, 0.5)
            late = (tr.t >= on + 10.0) & (tr.t <= off)
            if np.any(late):  # a run cut short of the settled window reports no steady state
                m["dist_ss_error"] = float(np.mean(np.abs(e[late])))
    return res


@dataclass(frozen=True)
class Check:
    """One pass criterion of a scenario, measured: what, its limit, the value, and the verdict."""

    what: str  #: e.g. ``roll: time to within ±1° of level``
    limit: float
    value: float
    unit: str  #: of ``limit`` and ``value``
    passed: bool
    failure: str  #: the sentence reported when it fails
    predicted: float | None = None  #: what the design's loop that flies predicts (codegen.design.predict)
    agrees: bool | None = None  #: the value within the prediction's stated band


def _at_most(what, value, limit, unit, failure):
    return Check(what, float(limit), float(value), unit, bool(value <= limit), failure)


def _predicted(check, value, predicted, kind):
    """``check`` with the prediction of its ``kind`` (a key of ``TOLERANCE``) beside it."""
    from dataclasses import replace

    from codegen.design.predict import TOLERANCE

    lo, hi = TOLERANCE[kind]
    if kind == "overshoot_pct":
        off = value - predicted
    else:
        off = value / predicted - 1.0 if predicted > 0 else (0.0 if value == predicted else math.inf)
    return replace(check, predicted=float(predicted), agrees=bool(lo <= off <= hi))


def _predicted_settling(p, step, c):
    """The predicted settling time of ``step`` in the scenario's band: the square's at 2 %, or
    added_mass's from the table of bands (the widest tabulated band within the step's)."""
    if p is None:
        return None
    if "settling_time_2pct" in p:
        return p["settling_time_2pct"]
    frac = max(c.get("band_frac", 0.02), c.get("band_deg", 0.5) / abs(step["step_deg"]))
    fits = [b for b in p["settling_by_band"] if float(b) <= frac + 1e-12]
    return p["settling_by_band"][max(fits, key=float)] if fits else None


def _with_prediction(check, value, predicted, kind):
    return check if predicted is None else _predicted(check, value, predicted, kind)


# size: every scenario's pass criteria in report order, one block per criterion
def checks(sc, results, predicted=None):
    """Every pass criterion of ``sc`` against ``results`` (controller -> metrics), in report order.

    ``predicted`` (:func:`codegen.design.flown.scenario_predictions`) puts the design's
    prediction beside each criterion it predicts.
    """
    c = CRITERIA[sc.name]
    pred = (predicted or {}).get(sc.name) or {}
    m = results["game"]
    out = []
    if sc.name == "level":
        for ax in sc.axes:
            band = level_band(ax)
            t = m["axes"][ax].get("converge_time", math.inf)
            k = _at_most(
                f"{ax}: time to stay within ±{band}° of level",
                t,
                c["converge_within"],
                "s",
                f"{ax}: not within ±{band}° of level by {c['converge_within']} s "
                f"(at {m['axes'][ax].get('converge_time')} s)",
            )
            out.append(_with_prediction(k, t, pred.get(ax), "converge_frac"))
    if sc.name in ("square", "added_mass"):
        for ax in sc.axes:
            ssmax = c.get("yaw_ss_error_max", c["ss_error_max"]) if ax == "yaw" else c["ss_error_max"]
            for s in m["axes"][ax]["steps"]:
                at = f"{ax} step at {s['t']:g} s"
                p = pred.get(ax)
                k = _at_most(
                    f"{at}: settling time",
                    s["settling_time"],
                    c["settling_max"],
                    "s",
                    f"{at}: settling {s['settling_time']:.2f} s > {c['settling_max']} s",
                )
                kind = "added_mass_settling_frac" if sc.name == "added_mass" else "settling_frac"
                out.append(_with_prediction(k, s["settling_time"], _predicted_settling(p, s, c), kind))
                if "overshoot_max_pct" in c:
                    cap = c["overshoot_max_pct"]
                    k = _at_most(
                        f"{at}: overshoot",
                        s["overshoot_pct"],
                        cap,
                        "%",
                        f"{at}: overshoot {s['overshoot_pct']:.1f}% > {cap}%",
                    )
                    out.append(_with_prediction(k, s["overshoot_pct"], (p or {}).get("overshoot_pct"), "overshoot_pct"))
                out.append(
                    _at_most(
                        f"{at}: steady-state error",
                        s["ss_error"],
                        ssmax,
                        "°",
                        f"{at}: steady-state error {s['ss_error']:.3f}° > {ssmax}°",
                    )
                )
    if sc.name == "disturbance":
        for ax in sc.axes:
            a, p = m["axes"][ax], pred.get(ax, {})
            k = _at_most(
                f"{ax}: peak deviation under the disturbance",
                a["dist_peak"],
                c["peak_max"],
                "°",
                f"{ax}: peak deviation {a['dist_peak']:.2f}° > {c['peak_max']}°",
            )
            out.append(_with_prediction(k, a["dist_peak"], p.get("dist_peak"), "peak_frac"))
            for key, what, kind in (
                ("dist_recovery", "recovery after its onset", "recovery_frac"),
                ("release_recovery", "after its release", "release_frac"),
            ):
                k = _at_most(
                    f"{ax}: {what}",
                    a[key],
                    c["recovery_max"],
                    "s",
                    f"{ax}: {key} {a[key]:.2f} s > {c['recovery_max']} s",
                )
                out.append(_with_prediction(k, a[key], p.get("dist_recovery"), kind))
            e, cap = a["dist_ss_error"], c["ss_error_max"]
            out.append(
                _at_most(
                    f"{ax}: error under the disturbance",
                    e,
                    cap,
                    "°",
                    f"{ax}: error under disturbance {e:.3f}° > {cap}°",
                )
            )
    if sc.name == "lqr_compare":
        g, lq = results["game"]["axes"]["pitch"], results["lqr"]["axes"]["pitch"]
        gp, lp = g["dist_peak"], lq["dist_peak"]
        k = _at_most(
            "pitch: game's peak deviation, at most LQR's",
            gp,
            lp,
            "°",
            f"pitch: game peak deviation {gp:.3f}° > LQR's {lp:.3f}°",
        )
        out.append(_with_prediction(k, gp, pred.get("game"), "peak_frac"))
    return out


def evaluate(sc, results):
    """The failures of :func:`checks`, one sentence each (empty: the scenario passed)."""
    return [k.failure for k in checks(sc, results) if not k.passed]
