"""Run the paper's scenarios against the generated firmware and write the report.

Transports: ``mavlink`` (default) runs the SITL firmware as its own process in MAVLink
lockstep (:mod:`hil.sim.lockstep`); ``inprocess`` calls the compiled core directly through ctypes
(:mod:`hil.sim.inprocess`), the reference loop. Both give the same trajectory (tested).
"""

import contextlib
import html
import json
import math
from pathlib import Path

import numpy as np

from ..build.cache import firmware
from ..targets.qemu import qemu_launcher
from .inprocess import build_core, run
from .lockstep import MavlinkSitl
from .scenarios import SCENARIOS, build, checks, evaluate, metrics

__all__ = ["PLOT_BUCKETS", "PLOT_DPI", "PLOT_SIZE", "drawn_lines", "run_scenarios", "write_report"]

QEMU_SHIFT = 6  # -icount: deterministic virtual time, one instruction per 64 ns (a 15.6 MIPS MCU)


def run_scenarios(
    spec,
    names=SCENARIOS,
    numeric="fixed",
    progress=None,
    transport="mavlink",
    on_step=None,
    target="posix",
    signing_key=None,
    plant_spec=None,
    scenarios=None,
):
    """Run ``names``; returns ``{name: {"scenario", "traces", "metrics", "failures"}}``.

    ``target`` other than ``posix`` (a QEMU board of :data:`hil.targets.TARGETS`) runs the
    cross-compiled firmware in QEMU, its links on the emulated UARTs: HIL. The firmware is
    built from ``spec``; the plant is ``plant_spec`` (default: the same rig), the scenarios those
    of ``scenarios`` (default: :func:`~hil.sim.scenarios.build` of ``spec``).
    """
    launcher = None if target == "posix" else qemu_launcher(target, icount_shift=QEMU_SHIFT)
    scs = scenarios or build(spec)
    plant_spec = plant_spec or spec
    cores = {}
    out = {}
    with contextlib.ExitStack() as builds:  # temporary builds are removed when the runs end
        for name in names:
            sc = scs[name]
            traces, mets = {}, {}
            for ctl in sc.controllers:
                if ctl not in cores:
                    if transport == "mavlink":
                        cores[ctl] = builds.enter_context(
                            firmware(spec, numeric=numeric, controller=ctl, target=target, signing_key=signing_key)
                        )
                    else:
                        cores[ctl] = build_core(spec, numeric, ctl)
                tick = None if on_step is None else (lambda f, n=name, c=ctl: on_step(n, c, f))
                if transport == "mavlink":
                    with MavlinkSitl(
                        cores[ctl],
                        launcher=launcher,
                        timeout=5.0 if launcher is None else 15.0,
                        signing_key=signing_key,
                    ) as sim:
                        tr = sim.run(plant_spec, sc.duration, sc.reference, sc.plant, sc.x0, on_progress=tick)
                else:
                    tr = run(plant_spec, cores[ctl], sc.duration, sc.reference, sc.plant, sc.x0, on_progress=tick)
                traces[ctl], mets[ctl] = tr, metrics(sc, tr, spec.control.Ts)
            out[name] = {"scenario": sc, "traces": traces, "metrics": mets, "failures": evaluate(sc, mets)}
            if progress:
                progress(name, out[name])
    return out


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return "inf" if o > 0 else "-inf"
    return o


PLOT_SIZE, PLOT_DPI = (7, 12), 80  #: a run's figure: inches, and pixels an inch
#: a plot's buckets of samples (:func:`groundstation.store.minmax_decimate`): more than the figure's
#: pixel columns, so that the picture of each line's extremes is the picture of all its samples
PLOT_BUCKETS = 600


def drawn_lines(tr):
    """What the plot of trace ``tr`` draws: ``(t, [true attitude, estimate, reference (deg),
    estimation error (deg), rotor commands, integrators, moments])``, each line's samples reduced
    to their extremes over :data:`PLOT_BUCKETS` buckets (all of them for a shorter run)."""
    from groundstation.store import minmax_decimate

    err = np.rad2deg((tr.estimate[:, 3:6] - tr.truth[:, 3:6] + np.pi) % (2 * np.pi) - np.pi)
    lines = [np.rad2deg(tr.truth[:, 3:6]), np.rad2deg(tr.estimate[:, 3:6]), np.rad2deg(tr.reference[:, :3])]
    lines += [err, tr.rotor, tr.integ, tr.u]
    t, drawn = minmax_decimate(tr.t, np.hstack(lines), PLOT_BUCKETS)
    return t, np.split(drawn, np.cumsum([x.shape[1] for x in lines])[:-1], axis=1)


def _plot(name, res, ctl, path):
    """The run of controller ``ctl``: attitude, estimation error, rotors, integrators, moments."""
    from matplotlib.figure import Figure

    t, (truth, estimate, reference, err, rotor, integ, u) = drawn_lines(res["traces"][ctl])
    fig = Figure(figsize=PLOT_SIZE)
    axs = fig.subplots(5, 1, sharex=True)
    for i, (ax_name, color) in enumerate(zip(("roll", "pitch", "yaw"), ("C0", "C1", "C2"), strict=True)):
        axs[0].plot(t, truth[:, i], "-", color=color, lw=1.2, label=f"{ax_name} true")
        axs[0].plot(t, estimate[:, i], ":", color=color, lw=1.0, label=f"{ax_name} estimate")
        axs[0].plot(t, reference[:, i], color="k", lw=0.6, alpha=0.5)
    axs[1].plot(t, err, lw=0.8)
    axs[2].plot(t, rotor, lw=0.8)
    axs[3].plot(t, integ, lw=0.8)
    axs[4].plot(t, u, lw=0.8)
    axs[0].set_ylabel("attitude (deg)")
    axs[0].legend(fontsize=7, ncol=3)
    axs[1].set_ylabel("estimation error (deg)")
    axs[1].legend(["roll", "pitch", "yaw"], fontsize=7)
    axs[2].set_ylabel("rotor command (0-1)")
    axs[2].legend(["1", "2", "3", "4"], fontsize=7)
    axs[3].set_ylabel("integrator (rad·s)")
    axs[4].set_ylabel("moment demand (N·m)")
    axs[4].set_xlabel("time (s)")
    fig.suptitle(f"{name}: {ctl.upper() if ctl == 'lqr' else ctl}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=PLOT_DPI)


FOLD_ROWS = 6  #: a scenario's criteria table longer than this folds (open when a criterion failed)


def _check_table(res, predicted=None):
    """The scenario's criteria as an HTML table: what, limit, measured, verdict, and the design's
    prediction where it makes one (flagged when the measured value is outside its band)."""
    rows = []
    ks = checks(res["scenario"], res["metrics"], predicted)
    for k in ks:
        verdict = "<td style='color:green'>pass</td>" if k.passed else "<td style='color:red'><b>FAIL</b></td>"
        if k.predicted is None:
            pred = "<td>-</td>"
        else:
            flag = "" if k.agrees else " <b style='color:#d62728'>beyond the prediction's band</b>"
            pred = f"<td>{k.predicted:.4g} {k.unit}{flag}</td>"
        rows.append(
            f"<tr><td>{html.escape(k.what)}</td><td>≤ {k.limit:.4g} {k.unit}</td>"
            f"<td>{k.value:.4g} {k.unit}</td>{verdict}{pred}</tr>"
        )
    table = (
        "<table border=1 cellpadding=3><tr><th>criterion</th><th>limit</th><th>measured</th><th></th>"
        "<th>predicted by the design</th></tr>" + "".join(rows) + "</table>"
    )
    if len(rows) <= FOLD_ROWS:
        return table
    failed = sum(not k.passed for k in ks)
    apart = sum(k.agrees is False for k in ks)
    what = f"{len(rows)} criteria, {failed} failed" if failed else f"{len(rows)} criteria, all passed"
    what += f", {apart} beyond the prediction's band" if apart else ""
    return f"<details{' open' if failed or apart else ''}><summary>{what}</summary>{table}</details>"


def _predictions(spec):
    """What the design's loop that flies predicts of each scenario (estimator and rotor lag), or
    None (no prediction: an infeasible design, or an augmentation other than integral_error)."""
    from codegen.design import design
    from codegen.design.flown import scenario_predictions

    return scenario_predictions(design(spec))


def _prediction_summary(res, predicted):
    """metrics.json's ``predicted``: the band, and per criterion row the prediction and its agreement."""
    from codegen.design.predict import TOLERANCE

    rows = [
        {"what": k.what, "measured": k.value, "predicted": k.predicted, "agrees": k.agrees}
        for k in checks(res["scenario"], res["metrics"], predicted)
        if k.predicted is not None
    ]
    return {
        "band": TOLERANCE,
        "prediction": predicted[res["scenario"].name],
        "criteria": rows,
        "all_agree": all(r["agrees"] for r in rows),
    }


def verdict_line(results):
    """The report's first line: how many scenarios passed, and which failed with how many criteria."""
    failed = {n: len(r["failures"]) for n, r in results.items() if r["failures"]}
    line = f"{len(results) - len(failed)} of {len(results)} passed"
    if failed:
        line += "; failed: " + ", ".join(f"{n} ({k} criteri{'on' if k == 1 else 'a'})" for n, k in failed.items())
    return line


def _weights(spec):
    """The design's weights per channel, as an HTML table."""
    rows = []
    for ax, w in spec.control.weights.items():
        q = html.escape(np.array2string(np.asarray(w.Q), precision=4))
        rows.append(f"<tr><td>{ax}</td><td>{w.q_layout}</td><td>{q}</td><td>{w.R:g}</td><td>{w.Rd:g}</td></tr>")
    return (
        "<table border=1 cellpadding=3><tr><th>channel</th><th>Q layout</th><th>Q</th><th>R</th><th>R<sub>d</sub>"
        f"</th></tr>{''.join(rows)}</table><p>Ts {spec.control.Ts:g} s, {spec.control.augmentation}, "
        f"{spec.control.discretization}</p>"
    )


def write_report(spec, results, out_dir, title="SITL report", extra_html=""):
    """A table of the pass criteria and the plots per scenario (controllers side by side),
    metrics.json and index.html; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    rows = []
    predicted = _predictions(spec) if set(results) - {"identify"} else None
    for name, res in results.items():
        imgs = []
        for ctl in res["traces"]:
            png = out / (f"{name}.png" if ctl == "game" else f"{name}-{ctl}.png")
            _plot(name, res, ctl, png)
            imgs.append(f"<img src='{png.name}' width='{800 if len(res['traces']) == 1 else 560}'>")
        summary[name] = {
            "passed": not res["failures"],
            "failures": res["failures"],
            "metrics": res["metrics"],
            "figure": res["scenario"].figure,
            "notes": res["scenario"].notes,
        }
        if predicted and name in predicted:
            summary[name]["predicted"] = _prediction_summary(res, predicted)
        verdict = "PASS" if not res["failures"] else f"FAIL ({len(res['failures'])} of the criteria)"
        table = _check_table(res, predicted)
        rows.append(
            f"<h2>{name} ({res['scenario'].figure}): {verdict}</h2><p>{html.escape(res['scenario'].notes)}</p>"
            f"{table}<div style='display:flex;gap:8px'>{''.join(imgs)}</div>"
        )
    (out / "metrics.json").write_text(json.dumps(_clean(summary), indent=1, sort_keys=True) + "\n")
    html_path = out / "index.html"
    html_path.write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>lqigdg {title}</title></head><body>"
        f"<h1>{title}: {verdict_line(results)}</h1><p>rig {html.escape(spec.name)}, spec sha256 {spec.hash}</p>"
        f"{_weights(spec)}"
        f"<p>metrics: <a href='metrics.json'>metrics.json</a></p>{extra_html}" + "".join(rows) + "</body></html>\n"
    )
    return html_path
