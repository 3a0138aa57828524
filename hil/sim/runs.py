"""Run the paper's scenarios against the generated firmware and write the report.

Transports: ``mavlink`` (default) runs the SITL firmware as its own process in MAVLink
lockstep (:mod:`hil.sim.lockstep`); ``inprocess`` calls the compiled core directly through ctypes
(:mod:`hil.sim.inprocess`), the reference loop. Both give the same trajectory (tested).
"""

import contextlib
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from ..build.cache import firmware
from ..targets.qemu import qemu_launcher
from .inprocess import build_core, run
from .lockstep import MavlinkSitl
from .scenarios import SCENARIOS, build, evaluate, metrics

__all__ = ["run_scenarios", "write_report"]

QEMU_SHIFT = 6  # -icount: deterministic virtual time, one instruction per 64 ns (a 15.6 MIPS MCU)


def run_scenarios(spec, names=SCENARIOS, numeric="fixed", progress=None, transport="mavlink", on_step=None,
                  target="posix", signing_key=None):  # fmt: skip
    """Run ``names``; returns ``{name: {"scenario", "traces", "metrics", "failures"}}``.

    ``target`` other than ``posix`` (a QEMU board of :data:`hil.targets.TARGETS`) runs the
    cross-compiled firmware in QEMU, its links on the emulated UARTs: HIL.
    """
    launcher = None if target == "posix" else qemu_launcher(target, icount_shift=QEMU_SHIFT)
    scs = build(spec)
    cores = {}
    out = {}
    with contextlib.ExitStack() as builds:  # temporary builds are removed when the runs end
        for name in names:
            sc = scs[name]
            traces, mets = {}, {}
            for ctl in sc.controllers:
                if ctl not in cores:
                    if transport == "mavlink":
                        cores[ctl] = builds.enter_context(firmware(spec, numeric=numeric, controller=ctl, target=target,
                                                                   signing_key=signing_key))  # fmt: skip
                    else:
                        tmp = builds.enter_context(tempfile.TemporaryDirectory(prefix="lqigdg_core_"))
                        cores[ctl] = build_core(spec, numeric, ctl, directory=tmp)
                tick = None if on_step is None else (lambda f, n=name, c=ctl: on_step(n, c, f))
                if transport == "mavlink":
                    with MavlinkSitl(cores[ctl], launcher=launcher, timeout=5.0 if launcher is None else 15.0,
                                     signing_key=signing_key) as sim:  # fmt: skip
                        tr = sim.run(spec, sc.duration, sc.reference, sc.plant, sc.x0, on_progress=tick)
                else:
                    tr = run(spec, cores[ctl], sc.duration, sc.reference, sc.plant, sc.x0, on_progress=tick)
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


def _plot(name, res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(5, 1, figsize=(9, 13), sharex=True)
    for ctl, tr in res["traces"].items():
        style = "-" if ctl == "game" else "--"
        for i, (ax_name, color) in enumerate(zip(("roll", "pitch", "yaw"), ("C0", "C1", "C2"), strict=True)):
            axs[0].plot(
                tr.t, np.rad2deg(tr.truth[:, 3 + i]), style, color=color, lw=1.2, label=f"{ax_name} true ({ctl})"
            )
            if ctl == "game":
                axs[0].plot(
                    tr.t, np.rad2deg(tr.estimate[:, 3 + i]), ":", color=color, lw=1.0, label=f"{ax_name} estimate"
                )
                axs[0].plot(tr.t, np.rad2deg(tr.reference[:, i]), color="k", lw=0.6, alpha=0.5)
        if ctl == "game":
            err = np.rad2deg((tr.estimate[:, 3:6] - tr.truth[:, 3:6] + np.pi) % (2 * np.pi) - np.pi)
            axs[1].plot(tr.t, err, lw=0.8)
            axs[2].plot(tr.t, tr.rotor, lw=0.8)
            axs[3].plot(tr.t, tr.integ, lw=0.8)
            axs[4].plot(tr.t, tr.u, lw=0.8)
    axs[0].set_ylabel("attitude (deg)")
    axs[0].legend(fontsize=7, ncol=3)
    axs[1].set_ylabel("estimation error (deg)")
    axs[1].legend(["roll", "pitch", "yaw"], fontsize=7)
    axs[2].set_ylabel("rotor command (0-1)")
    axs[2].legend(["1", "2", "3", "4"], fontsize=7)
    axs[3].set_ylabel("integrator (rad·s)")
    axs[4].set_ylabel("moment demand (N·m)")
    axs[4].set_xlabel("time (s)")
    sc = res["scenario"]
    fig.suptitle(f"{name} ({sc.figure}): {sc.notes}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_report(spec, results, out_dir, title="SITL report", extra_html=""):
    """PNG per scenario, metrics.json, and index.html; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    rows = []
    for name, res in results.items():
        png = out / f"{name}.png"
        _plot(name, res, png)
        summary[name] = {"passed": not res["failures"], "failures": res["failures"], "metrics": res["metrics"],
                         "figure": res["scenario"].figure, "notes": res["scenario"].notes}  # fmt: skip
        verdict = "PASS" if not res["failures"] else "FAIL: " + "; ".join(res["failures"])
        rows.append(f"<h2>{name} ({res['scenario'].figure})</h2><p>{res['scenario'].notes}</p>"
                    f"<p><b>{verdict}</b></p><img src='{png.name}' width='800'>")  # fmt: skip
    (out / "metrics.json").write_text(json.dumps(_clean(summary), indent=1, sort_keys=True) + "\n")
    html = out / "index.html"
    html.write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>lqigdg {title}</title></head><body>"
        f"<h1>{title}: rig {spec.name}</h1><p>spec sha256 {spec.hash}</p>"
        f"<p>metrics: <a href='metrics.json'>metrics.json</a></p>{extra_html}" + "".join(rows) + "</body></html>\n"
    )
    return html
