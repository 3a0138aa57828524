"""Identification's accuracy, coverage and cost on SITL logs of the documented plan.

Run: ``.venv/bin/python benchmarks/bench_identify.py [SEEDS]`` (default 8). Truth: the ρ of
``configs/paper_identified.toml`` on the default rig; the plan of :data:`hil.identify.plan.PLAN`
flown in closed loop (in-process SITL). Prints the recovery table (truth, estimate, error,
reported standard error, |error|/se) without noise and for each seed, the coverage (runs with the
truth within 3 reported standard errors, per parameter), the wall time of one identification,
and what the tool says of a hover-only log, a 10 Hz log, 10x the sensor noise and a wrong
rotor time constant.
"""

import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from codegen.spec import RHO_NAMES
from hil.identify import IdentificationError, identify
from hil.identify.plan import DURATION, PLAN

from identify_data import fly_plan, truth_spec


def _table(fit, truth):
    rows = []
    for n in RHO_NAMES:
        v, t, se = fit.rho[n], truth[n], fit.stderr[n]
        rows.append((n, t, v, 100 * (v - t) / t, se, abs(v - t) / se if se > 0 else float("inf")))
    return rows


def main(seeds=8):
    truth = truth_spec()
    fit_spec = truth  # the spec the lab has: its ρ is replaced by the fit; its τ is the one assumed
    with tempfile.TemporaryDirectory() as d:
        print("noise-free (sensor noise off, no gyro bias; quantisation kept):")
        clean = truth_spec(gyro_bias=False)
        logs = fly_plan(clean, d, 10, noise=False)
        t0 = time.perf_counter()
        fit = identify(clean, logs)
        wall = time.perf_counter() - t0
        print(f"  {'param':<7} {'truth':>12} {'estimate':>12} {'error':>9} {'se':>10} {'|err|/se':>8}")
        for n, t, v, e, se, z in _table(fit, truth.rho):
            print(f"  {n:<7} {t: 12.6g} {v: 12.6g} {e:+8.4f}% {se:10.3g} {z:8.2f}")
        print(
            f"  τ {fit.tau * 1e3:.3f} ms (truth {clean.rotor.time_constant * 1e3:.3f}); one identification of "
            f"4 x {DURATION:g} s took {wall:.2f} s"
        )
        z_all = []
        print(f"\nwith the declared sensor noise and gyro bias, {seeds} seeds (error %, |error|/se):")
        for k in range(seeds):
            logs = fly_plan(fit_spec, d, 100 + 10 * k)
            fit = identify(fit_spec, logs)
            rows = _table(fit, truth.rho)
            z_all.append([z for *_, z in rows])
            print(f"  seed {k}: " + "  ".join(f"{n} {e:+.3f}% ({z:.1f})" for n, _, _, e, _, z in rows))
        z_all = np.array(z_all)
        print(
            "coverage (runs with the truth within 3 reported se): "
            + ", ".join(f"{n} {int(np.sum(z_all[:, i] <= 3))}/{seeds}" for i, n in enumerate(RHO_NAMES))
        )
        print(f"median |error|/se {np.median(z_all):.2f} (about 0.67 for honest normal errors)")
        print("\nwhat the tool says of:")
        cases = {
            "a hover-only log": (fit_spec, [replace(PLAN[0], amplitude_deg=0.0)], {}),
            "10x the sensor noise, declared in the spec": (truth_spec(noise_scale=10.0), PLAN, {}),
            "10x the sensor noise, the spec says 1x": (truth_spec(noise_scale=10.0), PLAN, {"spec": fit_spec}),
            "τ 0.07 s on the rig, 0.05 s in the spec": (truth_spec(tau=0.07), PLAN, {"spec": fit_spec}),
            "Ω_max 10 % above the spec's": (
                replace(fit_spec, rotor=replace(fit_spec.rotor, omega_max=1.1 * fit_spec.rotor.omega_max)),
                PLAN,
                {"spec": fit_spec},
            ),
        }
        for what, (fly_spec, plan, kw) in cases.items():
            logs = fly_plan(fly_spec, d, 7, plan=plan)
            _report(what, kw.get("spec", fly_spec), logs, truth.rho)
        logs = fly_plan(fit_spec, d, 7)
        slow = [replace(lg, t=lg.t[::25], cmd=lg.cmd[::25], rates=lg.rates[::25]) for lg in logs]
        _report("a 10 Hz log", fit_spec, slow, truth.rho)


def _report(what, spec, logs, truth):
    try:
        fit = identify(spec, logs)
    except IdentificationError as e:
        print(f"  {what}: refused: {e}")
        return
    bad = [n for n in RHO_NAMES if fit.identified[n] and abs(fit.rho[n] - truth[n]) > 3 * fit.stderr[n]]
    print(
        f"  {what}: not identified {fit.not_identified or 'none'}; identified but off by more than 3 se: "
        f"{bad or 'none'}; τ {fit.tau * 1e3:.1f} ± {fit.tau_stderr * 1e3:.1f} ms"
    )
    for n in RHO_NAMES:
        if fit.identified[n]:
            err = fit.rho[n] - truth[n]
            print(f"    {n:<7} error {100 * err / truth[n]:+.3f}% ({abs(err) / fit.stderr[n]:.1f} se)")
    for w in fit.warnings[:4]:
        print(f"    warning: {w}")
    if len(fit.warnings) > 4:
        print(f"    ... and {len(fit.warnings) - 4} more warnings")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:]))
