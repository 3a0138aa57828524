"""One campaign run: a sample's rig and scenario, flown by a shipped core, reduced to one row.

:func:`fly` is a pure function of (config, sample, seed, core): whichever worker runs it, and
however often, it returns the same row.
"""

import math
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from codegen.errors import InfeasibleDesignError, SpecError

from ..build.corelib import CORE_LIBRARY, CoreLib
from ..sim.inprocess import BuiltCore, build_core, run
from ..sim.plant import AddedMass, Disturbance
from ..sim.scenarios import AXES, build, evaluate, metrics
from .uncertainty import SCENARIO_FACTORS, apply_to_spec

__all__ = [
    "FAILED",
    "METRICS",
    "NOT_FLOWN",
    "CoreImage",
    "base_row",
    "error_row",
    "fly",
    "sample_scenario",
    "scenario_of",
]

DEG = math.pi / 180.0
ESTIMATE_DIVERGED_DEG = 10.0  #: a run whose roll or pitch estimate ends this far from the truth has failed

#: outcomes of a sample that is not a rig the controller could be asked to fly: not failures
NOT_FLOWN = {
    "nonphysical": "the sampled rig is not a physical one (e.g. its inertias break the triangle inequality)",
    "invalid": "the sampled design's spec is not a valid one",
}
#: outcomes of a run that failed: it was asked to fly a physical rig and did not
FAILED = {
    "infeasible": "the sampled design is infeasible; the reason names the check",
    "diverged": "beyond the stand's tilt limit, non-finite, or its estimate lost",
    "error": "the run raised; the reason is the exception",
}

#: the columns every row has besides the sample's factors (``v:<name>``), with their meaning
METRICS = {
    "peak_deg": "largest attitude deviation within 5 s of the disturbance's onset, over the scenario's axes",
    "recovery_s": "longest time back within 0.5° of the set-point after the disturbance starts",
    "settling_s": "longest settling time over the set-point steps (level: time to converge)",
    "iae_deg_s": "integral of |error| over the run, summed over the scenario's axes",
    "saturation_s": "time with some rotor command at 0 or 1",
    "ss_error_deg": "largest steady-state error (under the disturbance, or after each step)",
}


@dataclass(frozen=True)
class CoreImage:
    """A built core as bytes, shipped once to every worker and loaded there.

    ``key`` names the design it was built from (its spec's hash, the numeric and the controller).
    """

    key: str
    controller: str
    numeric: str
    prefix: str
    scales: dict
    library: bytes

    @classmethod
    def build(cls, spec, numeric, controller):
        with tempfile.TemporaryDirectory(prefix="lqigdg_campaign_") as d:
            core = build_core(spec, numeric, controller, directory=d)
            data = (Path(d) / CORE_LIBRARY).read_bytes()
        return cls(
            f"{spec.hash[:16]}-{numeric}-{controller}",
            controller,
            numeric,
            spec.codegen.prefix,
            dict(core.scales),
            data,
        )

    def load(self):
        """This process's loaded copy, reused; the file it was loaded from is removed once loaded."""
        got = _LOADED.get(self.key)
        if got is None:
            with tempfile.TemporaryDirectory(prefix="lqigdg_worker_") as d:
                path = Path(d) / f"{self.key}.so"
                path.write_bytes(self.library)
                lib = CoreLib(path, self.prefix, self.numeric)
            got = BuiltCore(lib, self.scales, self.numeric, self.controller, None)
            _LOADED[self.key] = got
        return got


_LOADED = {}


def scenario_of(nominal_spec, name, values):
    """Scenario ``name`` of the rig with the sample's scenario quantities applied."""
    sc = build(nominal_spec)[name]
    v = {k: x for k, x in values.items() if k in SCENARIO_FACTORS}
    opts = sc.plant
    if any(k.startswith("disturbance.") for k in v):
        base = opts.disturbances[0] if opts.disturbances else None
        tq = np.asarray(base.torque if base else (0.0, 0.0, 0.0), dtype=float)
        mag = v.get("disturbance.magnitude", float(np.hypot(tq[0], tq[1])))
        ang = v.get("disturbance.direction", math.degrees(math.atan2(tq[1], tq[0])) if base else 45.0) * DEG
        on = v.get("disturbance.onset", base.t_on if base else sc.duration / 4)
        dur = v.get("disturbance.duration", (base.t_off - base.t_on) if base else sc.duration / 2)
        opts = replace(opts, disturbances=(Disturbance((mag * math.cos(ang), mag * math.sin(ang), 0.0), on, on + dur),))
    if "added_mass.roll" in v or "added_mass.pitch" in v:
        r = nominal_spec.rotor.d_cg
        mr, mp = v.get("added_mass.roll", 0.0) / 2, v.get("added_mass.pitch", 0.0) / 2
        masses = (
            AddedMass(mr, (0.0, r, 0.0)),
            AddedMass(mr, (0.0, -r, 0.0)),
            AddedMass(mp, (r, 0.0, 0.0)),
            AddedMass(mp, (-r, 0.0, 0.0)),
        )
        opts = replace(opts, added_masses=opts.added_masses + masses)
    x0 = list(sc.x0)
    for i, ax in enumerate(AXES):
        if f"initial.{ax}" in v:
            x0[3 + i] = v[f"initial.{ax}"] * DEG
    return replace(sc, plant=opts, x0=tuple(x0))


def base_row(task, seed, status="ok", reason=""):
    """The row of ``task`` before its metrics are known (all NaN): every row has the same columns."""
    row = {
        "sample": task.index,
        "controller": task.controller,
        "seed": seed,
        "noise_seed": task.noise_seed,
        "status": status,
        "reason": reason,
        "passed": False,
        "failures": "",
    }
    row.update({f"v:{k}": float(x) for k, x in task.values.items()})
    row.update(dict.fromkeys(METRICS, math.nan))
    return row


def error_row(task, seed, exc):
    """The row of a run that raised ``exc``: status ``error``, the exception's first line as the reason."""
    return base_row(task, seed, "error", f"{type(exc).__name__}: {exc}".splitlines()[0])


def sample_scenario(config_data, config_path, scenario, values, noise_seed):
    """``(nominal spec, plant spec, scenario)`` of one sample: the rig the controller was designed for,
    the rig it flies, and ``scenario`` with the sample's quantities and plant noise seed.

    Raises :class:`~codegen.errors.SpecError` if the sample is not a valid rig.
    """
    nominal = apply_to_spec(config_data, {}, config_path, design=False)
    plant_spec = apply_to_spec(config_data, values, config_path, design=False)
    sc = scenario_of(nominal, scenario, values)
    return nominal, plant_spec, replace(sc, plant=replace(sc.plant, seed=noise_seed))


def fly(config_data, config_path, scenario, task, image, seed):
    """Fly ``task`` and return its row: status, reason, metrics, pass/fail and the factor values.

    ``image`` is the :class:`CoreImage` of the task's controller for the nominal design, or
    ``None`` when the sample varies the design (the core is then built here, per sample). A run
    that raises is a row too, with status ``error`` and the exception as its reason.
    """
    try:
        return _fly(config_data, config_path, scenario, task, image, seed)
    except Exception as e:  # recorded, with its reason, as the result of this sample
        return error_row(task, seed, e)


def _fly(config_data, config_path, scenario, task, image, seed):
    row = base_row(task, seed)
    try:
        nominal, plant_spec, sc = sample_scenario(config_data, config_path, scenario, task.values, task.noise_seed)
    except SpecError as e:
        return {**row, "status": "nonphysical", "reason": f"the sample is not a physical rig: {e.key}: {e.reason}"}
    if image is None:
        try:
            design_spec = apply_to_spec(config_data, task.values, config_path, design=True)
            image = CoreImage.build(design_spec, "fixed", task.controller)
        except SpecError as e:
            return {**row, "status": "invalid", "reason": f"the sampled design is not valid: {e.key}: {e.reason}"}
        except InfeasibleDesignError as e:
            return {**row, "status": "infeasible", "reason": str(e)}
    core = image.load()
    tr = run(plant_spec, core, sc.duration, sc.reference, sc.plant, sc.x0)
    Ts = plant_spec.control.Ts
    bad = _divergence(tr, nominal)
    if bad:
        return {**row, "status": "diverged", "reason": bad}
    m = metrics(sc, tr, Ts)
    row.update(_reduce(sc, m, tr, Ts))
    if sc.name != "lqr_compare":  # its criterion compares two controllers: the campaign's report does that
        fails = evaluate(sc, {"game": m})
        row["passed"], row["failures"] = not fails, "; ".join(fails)
    return row


def _divergence(tr, spec):
    """Why the run failed outright (non-finite, beyond the stand's tilt, estimate lost), or ''."""
    if not (np.all(np.isfinite(tr.truth)) and np.all(np.isfinite(tr.estimate))):
        return "the state or the estimate became non-finite"
    limit = math.degrees(spec.codegen.tilt_limit)
    tilt = np.abs(np.rad2deg(tr.truth[:, 3:5]))
    if np.any(tilt > limit):
        k, ax = np.unravel_index(np.argmax(tilt), tilt.shape)
        return f"{AXES[ax]} reached {tilt[k, ax]:.1f}° (beyond the ±{limit:g}° tilt limit) at {tr.t[k]:.2f} s"
    err = np.abs(np.rad2deg(tr.estimate[-1, 3:5] - tr.truth[-1, 3:5]))
    if np.any(err > ESTIMATE_DIVERGED_DEG):
        ax = int(np.argmax(err))
        return f"estimator diverged: the {AXES[ax]} estimate ends {err[ax]:.1f}° from the truth"
    return ""


def _reduce(sc, m, tr, Ts):
    axes = [m["axes"][a] for a in sc.axes]

    def worst(key):
        vals = [a[key] for a in axes if key in a]
        return float(max(vals)) if vals else math.nan

    steps = [s for a in axes for s in a["steps"]]
    settling = max((s["settling_time"] for s in steps), default=math.nan)
    if sc.name == "level":
        settling = worst("converge_time")
    ss = worst("dist_ss_error")
    if math.isnan(ss):
        ss = max((s["ss_error"] for s in steps), default=math.nan)
    return {
        "peak_deg": worst("dist_peak"),
        "recovery_s": worst("dist_recovery"),
        "settling_s": float(settling),
        "iae_deg_s": float(sum(a["iae"] for a in axes)),
        "saturation_s": m["saturated_fraction"] * len(tr.t) * Ts,
        "ss_error_deg": float(ss),
    }
