"""System identification of ρ from logged runs (section 3.6): staged trust-region reflective LSQ.

Each log gives rotor commands and gyro rates at a fixed rate. Rotor speeds are rebuilt from
the commands through the spec's first-order motor lag. Each channel's rate is simulated with
the shared model's equations (:meth:`codegen.model.RigModel._rates_dot`), the other two rates
taken from the log (output error per channel, so stages decouple). The residual is simulated
minus measured rate. Stages follow the paper:

1. α3, β3, γ2 — each channel's input gain;
2. α2, β2 — the gyroscopic roll-pitch coupling through Ω_r;
3. α1, β1, γ1 — the inertial coupling;

each with the earlier stages' estimates held, then (beyond the paper) a joint refinement of
all excited parameters from the staged estimate: the staged fits are biased where a stage's
parameters absorb the effect of a later stage's still-nominal ones (the gyroscopic and
inertial couplings both act on the cross-axis rates). ``scipy.optimize.least_squares(method="trf")``
with bounds (positive input gains). Standard errors and correlations come from the
Jacobian at the solution. A parameter is flagged poorly identified when its relative
standard error exceeds 10 % or it correlates above 0.95 with another.

CSV columns (header row, SI units): ``t`` (s), ``cmd1..cmd4`` (rotor commands 0..1 over
[Ω_min, Ω_max]), ``p, q, r`` (gyro, rad/s).
"""

import csv
import hashlib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from codegen.errors import LqigdgError
from codegen.model import RigModel
from codegen.spec import RHO_NAMES

__all__ = ["IdentificationError", "Log", "identify", "load_csv", "load_tlog", "plot_fits", "write_identified_spec"]

COLUMNS = ("t", "cmd1", "cmd2", "cmd3", "cmd4", "p", "q", "r")
STAGES = (("alpha3", "beta3", "gamma2"), ("alpha2", "beta2"), ("alpha1", "beta1", "gamma1"))
CHANNEL_OF = {"alpha": 0, "beta": 1, "gamma": 2}
MIN_SECONDS = 2.0


class IdentificationError(LqigdgError):
    """A log that cannot be used, or a fit that cannot be made."""


@dataclass
class Log:
    """One experiment: commands and gyro rates on a uniform time grid."""

    path: str
    t: np.ndarray
    cmd: np.ndarray  #: (n, 4), 0..1
    rates: np.ndarray  #: (n, 3), rad/s
    sha256: str = ""


def load_csv(path):
    """Read and check one CSV log.

    Raises
    ------
    IdentificationError
        Naming the file and what is wrong: missing columns, NaNs, too short, irregular time.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise IdentificationError(f"{p}: cannot read: {e.strerror}") from None
    rows = list(csv.DictReader(raw.decode("utf-8").splitlines()))
    if not rows:
        raise IdentificationError(f"{p}: no data rows")
    missing = [c for c in COLUMNS if c not in rows[0]]
    if missing:
        raise IdentificationError(f"{p}: missing columns {missing} (need {', '.join(COLUMNS)})")
    try:
        a = np.array([[float(r[c]) for c in COLUMNS] for r in rows])
    except ValueError:
        raise IdentificationError(f"{p}: a value is not a number") from None
    if not np.all(np.isfinite(a)):
        row = int(np.nonzero(~np.all(np.isfinite(a), axis=1))[0][0]) + 2
        raise IdentificationError(f"{p}: NaN or Inf at line {row}")
    t = a[:, 0]
    if t[-1] - t[0] < MIN_SECONDS:
        raise IdentificationError(f"{p}: too short ({t[-1] - t[0]:.2f} s < {MIN_SECONDS} s)")
    dt = np.diff(t)
    if np.any(dt <= 0) or np.ptp(dt) > 1e-6 * max(dt.mean(), 1e-9) + 1e-9:
        raise IdentificationError(f"{p}: time must increase on a uniform grid")
    return Log(str(p), t, a[:, 1:5], a[:, 5:8], hashlib.sha256(raw).hexdigest())


def load_tlog(path):
    """A log from a ground-station tlog: HIGHRES_IMU gyro and ACTUATOR_OUTPUT_STATUS commands,
    paired on the firmware's ``time_usec`` (stream both at the control rate to identify).

    Raises
    ------
    IdentificationError
        Naming the file: unreadable, or without both message types at one rate.
    """
    from groundstation.tlog import TlogError, open_tlog

    p = Path(path)
    try:
        log = open_tlog(p)
        raw = p.read_bytes()
    except TlogError as e:
        raise IdentificationError(str(e)) from None
    except OSError as e:
        raise IdentificationError(f"{p}: cannot read: {e.strerror}") from None
    imu, act = {}, {}
    while (m := log.recv_match(type=["HIGHRES_IMU", "ACTUATOR_OUTPUT_STATUS"])) is not None:
        if m.get_type() == "HIGHRES_IMU":
            imu[m.time_usec] = (m.xgyro, m.ygyro, m.zgyro)
        else:
            act[m.time_usec] = tuple(m.actuator[:4])
    both = sorted(set(imu) & set(act))
    if len(both) < 2:
        raise IdentificationError(f"{p}: needs HIGHRES_IMU and ACTUATOR_OUTPUT_STATUS with matching time_usec "
                                  f"(found {len(imu)} and {len(act)}): set both to the control rate")  # fmt: skip
    t = np.array(both, dtype=float) * 1e-6
    if t[-1] - t[0] < MIN_SECONDS:
        raise IdentificationError(f"{p}: too short ({t[-1] - t[0]:.2f} s < {MIN_SECONDS} s)")
    dt = np.diff(t)
    if np.ptp(dt) > 1e-6 + 1e-3 * dt.mean():
        raise IdentificationError(f"{p}: samples missing (irregular time_usec): stream both at the control rate")
    return Log(str(p), t, np.array([act[k] for k in both]), np.array([imu[k] for k in both]),
               hashlib.sha256(raw).hexdigest())  # fmt: skip


def _rotor_speeds(model, log):
    """Ω(t) from the commands through the first-order motor lag (exact for a ZOH input)."""
    lo, hi, tau = model.omega_min, model.omega_max, model.time_constant
    cmd = lo + np.clip(log.cmd, 0, 1) * (hi - lo)
    dt = log.t[1] - log.t[0]
    a = math.exp(-dt / tau)
    om = np.empty_like(cmd)
    om[0] = cmd[0]
    for k in range(1, len(cmd)):
        om[k] = a * om[k - 1] + (1 - a) * cmd[k - 1]
    return om


def _simulate_channel(model, log, omega, ch):
    """Rate of channel ``ch`` simulated from the log's first sample, others from the log (RK2)."""
    dt = log.t[1] - log.t[0]
    m = log.rates
    y = np.empty(len(log.t))
    y[0] = m[0, ch]
    for k in range(len(log.t) - 1):
        o = omega[k]
        ux, uy, uz = model._moments(o[0], o[1], o[2], o[3])
        wr = -o[0] + o[1] - o[2] + o[3]

        def f(v, k=k, ux=ux, uy=uy, uz=uz, wr=wr):
            p, q, r = m[k]
            p, q, r = (v if ch == 0 else p), (v if ch == 1 else q), (v if ch == 2 else r)
            return model._rates_dot(p, q, r, ux, uy, uz, wr)[ch]

        k1 = f(y[k])
        y[k + 1] = y[k] + dt * f(y[k] + 0.5 * dt * k1)
    return y


@dataclass
class StageResult:
    names: tuple
    values: dict
    stderr: dict
    correlation: np.ndarray
    rss_before: float
    rss_after: float
    warnings: list = field(default_factory=list)


def _fit(model, logs, omegas, names):
    chans = sorted({CHANNEL_OF[n.rstrip("0123")] for n in names})
    x0 = np.array([getattr(model, n) for n in names])
    scale = np.abs(x0) + 1e-12

    def residual(z):
        mdl = replace(model, **{n: float(v) for n, v in zip(names, z * scale, strict=True)})
        res = []
        for lg, om in zip(logs, omegas, strict=True):
            for ch in chans:
                res.append(_simulate_channel(mdl, lg, om, ch) - lg.rates[:, ch])
        return np.concatenate(res)

    lower = np.array([0.0 if n in ("alpha3", "beta3", "gamma2") else -np.inf for n in names])
    lower = np.where(np.isfinite(lower), lower / scale, lower)
    r0 = residual(np.ones(len(names)))
    sol = least_squares(residual, np.ones(len(names)), method="trf", bounds=(lower, np.inf), x_scale="jac")
    z = sol.x
    J = sol.jac * scale[None, :] ** -1  # d r / d θ in parameter units
    n, k = len(sol.fun), len(names)
    sigma2 = float(sol.fun @ sol.fun) / max(n - k, 1)
    try:
        cov = sigma2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    se = np.sqrt(np.abs(np.diag(cov)))
    d = np.sqrt(np.abs(np.diag(cov)))
    corr = cov / np.outer(d, d) if np.all(d > 0) and np.all(np.isfinite(d)) else np.full((k, k), np.nan)
    values = {nm: float(v * s) for nm, v, s in zip(names, z, scale, strict=True)}
    res = StageResult(names, values, {nm: float(e) for nm, e in zip(names, se, strict=True)}, corr,
                      float(r0 @ r0), float(sol.fun @ sol.fun))  # fmt: skip
    for i, nm in enumerate(names):
        rel = se[i] / max(abs(values[nm]), 1e-300)
        if not np.isfinite(rel) or rel > 0.10:
            res.warnings.append(f"{nm} is poorly identified (relative standard error {rel:.1%}): excite it more")
        for j in range(i + 1, k):
            if abs(corr[i, j]) > 0.95:
                res.warnings.append(f"{nm} and {names[j]} are correlated ({corr[i, j]:+.3f}): not separable here")
    return res


def _excited(logs, omegas, name):
    """Whether the logs excite ``name``'s regressor at all (independent of ρ)."""
    ch = CHANNEL_OF[name.rstrip("0123")]
    om = np.vstack(omegas)
    rates = np.vstack([lg.rates for lg in logs])
    w = om**2
    if name in ("alpha3", "beta3", "gamma2"):
        reg = [w[:, 1] - w[:, 3], w[:, 0] - w[:, 2], w[:, 0] - w[:, 1] + w[:, 2] - w[:, 3]][ch]
        return np.std(reg) > 1e-3 * np.mean(w)
    if name in ("alpha2", "beta2"):
        wr = -om[:, 0] + om[:, 1] - om[:, 2] + om[:, 3]
        reg = rates[:, 1 - ch] * wr if ch < 2 else rates[:, 0]
        return np.std(reg) > 1e-4
    others = [i for i in range(3) if i != ch]
    return np.std(rates[:, others[0]] * rates[:, others[1]]) > 1e-5


def identify(spec, logs, start=None):
    """Staged identification; returns ``{"rho", "stderr", "stages", "warnings"}``.

    ``start`` is the initial ρ (default: the spec's ``[rho]``, else its inertia form).

    Raises
    ------
    IdentificationError
        When no log excites a stage's parameters at all.
    """
    if not logs:
        raise IdentificationError("no logs given")
    model = RigModel.from_spec(spec)
    rho0 = start or spec.rho or model.rho
    model = replace(model, **rho0)
    omegas = [_rotor_speeds(model, lg) for lg in logs]  # the motor model only: the same for every ρ
    excited = {n: _excited(logs, omegas, n) for n in RHO_NAMES}
    stages, unexcited = [], []
    for names in STAGES:
        live = tuple(n for n in names if excited[n])
        if not live:
            raise IdentificationError(f"no log excites {', '.join(names)}: give an experiment that moves them")
        unexcited += [f"{n} is not excited by these logs; kept at {getattr(model, n):.6g}" for n in names
                      if not excited[n]]  # fmt: skip
        st = _fit(model, logs, omegas, live)
        model = replace(model, **st.values)
        stages.append(st)
    # the joint refinement's standard errors and warnings supersede the stages'
    st = _fit(model, logs, omegas, tuple(n for names in STAGES for n in names if excited[n]))
    model = replace(model, **st.values)
    stages.append(st)
    return {"rho": {n: float(getattr(model, n)) for n in RHO_NAMES}, "stderr": dict(st.stderr), "stages": stages,
            "warnings": unexcited + st.warnings, "start": dict(rho0)}  # fmt: skip


def plot_fits(spec, result, logs, out_dir):
    """Measured against simulated rates per log and channel, with the start and the identified
    ρ (the paper's Figs 4-11). Returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = RigModel.from_spec(spec)
    before, after = replace(base, **result["start"]), replace(base, **result["rho"])
    paths = []
    for lg in logs:
        fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        om = _rotor_speeds(after, lg)
        for ch, (ax, name) in enumerate(zip(axs, ("p (roll rate)", "q (pitch rate)", "r (yaw rate)"), strict=True)):
            ax.plot(lg.t, np.rad2deg(lg.rates[:, ch]), "k", lw=0.8, label="measured")
            ax.plot(lg.t, np.rad2deg(_simulate_channel(before, lg, om, ch)), "C3--", lw=1.0, label="simulated, start ρ")
            ax.plot(
                lg.t, np.rad2deg(_simulate_channel(after, lg, om, ch)), "C0", lw=1.0, label="simulated, identified ρ"
            )
            ax.set_ylabel(f"{name} (deg/s)")
        axs[0].legend(fontsize=8)
        axs[-1].set_xlabel("time (s)")
        fig.suptitle(f"{Path(lg.path).name}: measured against simulated rates", fontsize=10)
        fig.tight_layout()
        p = out / (Path(lg.path).stem + "_fit.png")
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


def write_identified_spec(spec_path, result, logs, out):
    """Copy the spec with ``model.form = "identified"``, the new ``[rho]`` and provenance comments."""
    text = Path(spec_path).read_text()
    lines = text.splitlines()
    out_lines, skip = [], False
    for ln in lines:
        s = ln.strip()
        if s.startswith("[") and not s.startswith("[["):  # a table header
            skip = s.startswith("[rho]")
            if skip:
                continue
        if skip:
            continue
        if s.startswith("form ="):
            ln = 'form = "identified"'
        out_lines.append(ln)
    prov = ["", "[rho]", "# identified by `lqigdg identify` (staged trust-region reflective least squares)"]
    for lg in logs:
        prov.append(f"# log {Path(lg.path).name} sha256 {lg.sha256}")
    for st in result["stages"]:
        prov.append(f"# stage {', '.join(st.names)}: RSS {st.rss_before:.4g} -> {st.rss_after:.4g}")
    for w in result["warnings"]:
        prov.append(f"# warning: {w}")
    for n in RHO_NAMES:
        se = result["stderr"].get(n)
        note = f"  # ± {se:.3g}" if se is not None else "  # not identified here"
        prov.append(f"{n} = {result['rho'][n]:.6g}{note}")
    Path(out).write_text("\n".join(out_lines).rstrip() + "\n" + "\n".join(prov) + "\n")
    return Path(out)
