"""What identification leaves behind: the printed table, the fit plots, the identified spec."""

from pathlib import Path

import numpy as np

from codegen.model import RigModel
from codegen.spec import RHO_NAMES

from .fit import CHANNELS, EXPERIMENT_FOR, SE_METHOD, predict

__all__ = ["format_table", "plot_fits", "write_identified_spec"]


def format_table(fit):
    """The estimates with ± one standard error, the method named, and the fit % per log."""
    lines = [f"{'param':<7} {'estimate':>12}   ± s.e. ({SE_METHOD})"]
    for n in RHO_NAMES:
        v, se = fit.rho[n], fit.stderr[n]
        rel = se / abs(v) if v else float("inf")
        note = (
            ""
            if fit.identified[n]
            else f"  NOT IDENTIFIED: kept at the start value; fly experiment {EXPERIMENT_FOR[n]}"
        )
        lines.append(f"{n:<7} {v: 12.6g}   ± {se:.3g} ({rel:.1%}){note}")
    lines.append(f"{'tau':<7} {fit.tau * 1e3: 12.4g}   ± {fit.tau_stderr * 1e3:.3g} ms (rotor time constant)")
    lines.append("fit % (normalised RMS, as MATLAB's compare): estimation / held-out last 30 % of each log")
    for path in dict.fromkeys(p for p, _ in fit.fit_percent):
        cells = []
        for c in CHANNELS:
            est, val = fit.fit_percent[(path, c)], fit.validation_percent.get((path, c))
            cells.append(
                f"{c} {est:5.1f}"
                + ("" if val is None else f" / {val:5.1f}")
                + f" (residual {fit.residual_ratio[(path, c)]:.2f}x noise)"
            )
        lines.append(f"  {Path(path).name}: " + ", ".join(cells))
    if fit.validation:
        lines.append("validation flights, predicted by the fit and never fitted (fit %):")
        for path in dict.fromkeys(p for p, _ in fit.validation):
            lines.append(
                f"  {Path(path).name}: " + ", ".join(f"{c} {fit.validation[(path, c)]:5.1f}" for c in CHANNELS)
            )
    return "\n".join(lines)


FIT_PLOT_SIZE, FIT_PLOT_DPI = (9, 8), 90  #: a fit's figure: inches, and pixels an inch
#: a fit plot's buckets of samples (:func:`groundstation.store.minmax_decimate`): more than the
#: figure's pixel columns, so that each line's extremes draw the picture of all its samples
FIT_PLOT_BUCKETS = 1000


def plot_fits(spec, fit, logs, out_dir):
    """Measured against simulated rates per log and channel, with the start and the identified
    ρ (the paper's Figs 4-11). Returns the PNG paths."""
    from matplotlib.figure import Figure

    from groundstation.store import minmax_decimate

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = RigModel.from_spec(spec)
    paths = []
    for lg in logs:
        t, y, after = predict(model, lg, fit.rho, fit.tau)
        _, _, before = predict(model, lg, fit.start, model.time_constant)
        t, drawn = minmax_decimate(t, np.hstack([y, before, after]), FIT_PLOT_BUCKETS)
        y, before, after = np.split(drawn, 3, axis=1)
        fig = Figure(figsize=FIT_PLOT_SIZE)
        axs = fig.subplots(3, 1, sharex=True)
        for ch, (ax, name) in enumerate(zip(axs, ("p (roll rate)", "q (pitch rate)", "r (yaw rate)"), strict=True)):
            ax.plot(t, np.rad2deg(y[:, ch]), "k", lw=0.8, label="measured")
            ax.plot(t, np.rad2deg(before[:, ch]), "C3--", lw=1.0, label="simulated, start ρ")
            ax.plot(t, np.rad2deg(after[:, ch]), "C0", lw=1.0, label="simulated, identified ρ and τ")
            ax.set_ylabel(f"{name} (deg/s)")
        axs[0].legend(fontsize=8)
        axs[-1].set_xlabel("time (s)")
        fig.suptitle(f"{Path(lg.path).name}: measured against simulated rates", fontsize=10)
        fig.tight_layout()
        p = out / (Path(lg.path).stem + "_fit.png")
        fig.savefig(p, dpi=FIT_PLOT_DPI)
        paths.append(p)
    return paths


def write_identified_spec(spec_path, fit, logs, out):
    """Copy the spec with ``model.form = "identified"``, the new ``[rho]``, the identified rotor
    time constant, and provenance comments. Written whole to a temporary file, then renamed."""
    text = Path(spec_path).read_text()
    out_lines, skip, table = [], False, None
    for ln in text.splitlines():
        s = ln.strip()
        if s.startswith("[") and not s.startswith("[["):  # a table header
            table = s.strip("[]").strip()
            skip = table == "rho"
            if skip:
                continue
        if skip:
            continue
        if s.startswith("form ="):
            ln = 'form = "identified"'
        if table == "rotor" and s.startswith("time_constant"):
            ln = f"time_constant = {fit.tau:.6g}  # identified: ± {fit.tau_stderr:.3g} s"
        out_lines.append(ln)
    prov = [
        "",
        "[rho]",
        "# identified by `lqigdg identify`: linear output-error least squares per channel, τ by",
        f"# profiled search; ± one standard error, {SE_METHOD}",
    ]
    for lg in logs:
        prov.append(f"# log {Path(lg.path).name} sha256 {lg.sha256}")
    for w in fit.warnings:
        prov.append(f"# warning: {w}")
    for n in RHO_NAMES:
        note = f"  # ± {fit.stderr[n]:.3g}" if fit.identified[n] else "  # not identified here: the start value"
        prov.append(f"{n} = {fit.rho[n]:.6g}{note}")
    dest = Path(out)
    tmp = dest.with_name(dest.name + ".partial")
    tmp.write_text("\n".join(out_lines).rstrip() + "\n" + "\n".join(prov) + "\n")
    tmp.replace(dest)
    return dest
