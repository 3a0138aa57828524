"""A campaign's answer: per-controller distributions, the paired game − LQR difference with its
bootstrap interval, the sensitivities, the failures and the worst runs with their replay commands.

Written to ``report.html`` (PNG plots beside it) and ``summary.json``; every number on the page
is in the JSON.
"""

import html
import json
import math
import shlex
from pathlib import Path

import numpy as np

from .flight import FAILED, METRICS, NOT_FLOWN

__all__ = ["bootstrap_mean", "summarize", "write_report"]

BOOTSTRAP = 10_000  #: resamples of the paired differences
LEVEL = 0.95
WORST = 5  #: worst runs listed per controller


def bootstrap_mean(d, rng, n=BOOTSTRAP, level=LEVEL):
    """Percentile bootstrap interval of the mean of ``d``: ``(low, high)``."""
    d = np.asarray(d, dtype=float)
    means = d[rng.integers(0, len(d), (n, len(d)))].mean(axis=1)
    a = (1 - level) / 2
    return float(np.quantile(means, a)), float(np.quantile(means, 1 - a))


def wilson(k, n, z=1.959963984540054):
    """Wilson score interval of a proportion ``k / n``."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    c = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    m = (p + z * z / (2 * n)) / (1 + z * z / n)
    return m - c, m + c


def _columns(table):
    return {name: np.array(table[name].to_pylist(), dtype=object) for name in table.column_names}


def summarize(table, campaign):
    """Every number of the report, as a dict (what ``summary.json`` holds)."""
    c = _columns(table)
    ctls = list(campaign.controllers)
    out = {
        "runs": len(c["sample"]),
        "samples": len(set(c["sample"].tolist())),
        "controllers": {},
        "factors": [f.describe() for f in campaign.factors],
        "paired": {},
    }
    for ctl in ctls:
        sel = c["controller"] == ctl
        status = c["status"][sel]
        ok = status == "ok"
        asked = ~np.isin(status, list(NOT_FLOWN))
        failed = np.isin(status, list(FAILED))
        per = {
            "runs": int(sel.sum()),
            "status": {s: int((status == s).sum()) for s in sorted(set(status.tolist()))},
            "not_flown": int((~asked).sum()),
            "asked": int(asked.sum()),
            "failed": int(failed.sum()),
        }
        per["failure_rate"] = float(failed.sum() / asked.sum()) if asked.any() else math.nan
        per["failure_rate_ci"] = list(wilson(int(failed.sum()), int(asked.sum())))
        passed = c["passed"][sel][ok]
        per["criteria_pass_rate"] = float(np.mean(passed.astype(bool))) if ok.any() else math.nan
        per["metrics"] = {}
        for m in METRICS:
            v = c[m][sel][ok].astype(float)
            v = v[np.isfinite(v)]
            if v.size:
                per["metrics"][m] = {
                    "mean": float(v.mean()),
                    "median": float(np.median(v)),
                    "max": float(v.max()),
                    "p95": float(np.quantile(v, 0.95)),
                    "n": int(v.size),
                }
        out["controllers"][ctl] = per
    if {"game", "lqr"} <= set(ctls):
        rng = np.random.default_rng(campaign.seed)
        for m in METRICS:
            g, lq = _paired(c, m)
            if g.size < 2:
                continue
            d = g - lq
            lo, hi = bootstrap_mean(d, rng)
            wins = int((d < 0).sum())
            out["paired"][m] = {
                "n": int(d.size),
                "mean_difference": float(d.mean()),
                "ci": [lo, hi],
                "median_difference": float(np.median(d)),
                "relative_mean": float(d.mean() / lq.mean()) if lq.mean() else math.nan,
                "game_better": wins,
                "game_better_fraction": wins / d.size,
                "game_better_ci": list(wilson(wins, d.size)),
                "ties": int((d == 0).sum()),
            }
    return out


def _paired(c, metric, beside=None):
    """Game's and LQR's value of ``metric`` on the samples where both flew and both are finite, and
    (with ``beside``) that column's game value on the same samples."""
    vals = {}
    for ctl in ("game", "lqr"):
        sel = (c["controller"] == ctl) & (c["status"] == "ok")
        vals[ctl] = dict(zip(c["sample"][sel].tolist(), c[metric][sel].astype(float).tolist(), strict=True))
    both = sorted(
        k
        for k in vals["game"].keys() & vals["lqr"].keys()
        if math.isfinite(vals["game"][k]) and math.isfinite(vals["lqr"][k])
    )
    g, lq = np.array([vals["game"][k] for k in both]), np.array([vals["lqr"][k] for k in both])
    if beside is None:
        return g, lq
    sel = (c["controller"] == "game") & (c["status"] == "ok")
    col = dict(zip(c["sample"][sel].tolist(), c[beside][sel].astype(float).tolist(), strict=True))
    return g, lq, np.array([col[k] for k in both])


def _primary(summary):
    for m in ("peak_deg", "iae_deg_s"):
        if any(m in p["metrics"] for p in summary["controllers"].values()):
            return m
    return "iae_deg_s"


def _plots(table, campaign, out, primary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = _columns(table)
    ok = c["status"] == "ok"
    pngs = {}
    present = [m for m in METRICS if np.isfinite(c[m][ok].astype(float)).any()]
    fig, axs = plt.subplots(len(present), 1, figsize=(8, 2.4 * len(present)), squeeze=False)
    for ax, m in zip(axs[:, 0], present, strict=True):
        for ctl in campaign.controllers:
            v = c[m][ok & (c["controller"] == ctl)].astype(float)
            v = v[np.isfinite(v)]
            if v.size:
                ax.hist(v, bins=40, alpha=0.55, label=f"{ctl} (n={v.size})")
        ax.set_xlabel(m)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "distributions.png", dpi=80)
    plt.close(fig)
    pngs["distributions"] = "distributions.png"
    if {"game", "lqr"} <= set(campaign.controllers):
        fig, axs = plt.subplots(len(present), 1, figsize=(8, 2.2 * len(present)), squeeze=False)
        for ax, m in zip(axs[:, 0], present, strict=True):
            g, lq = _paired(c, m)
            if g.size:
                ax.hist(g - lq, bins=40, color="C2")
                ax.axvline(0.0, color="k", lw=0.8)
            ax.set_xlabel(f"{m}: game − LQR (negative: game better)")
        fig.tight_layout()
        fig.savefig(out / "paired.png", dpi=80)
        plt.close(fig)
        pngs["paired"] = "paired.png"
    varied = [f.name for f in campaign.factors]
    paired = {"game", "lqr"} <= set(campaign.controllers)
    if varied:
        fig, axs = plt.subplots(len(varied), 2, figsize=(10, 2.6 * len(varied)), squeeze=False)
        for row, name in zip(axs, varied, strict=True):
            for ctl in campaign.controllers:
                sel = ok & (c["controller"] == ctl)
                row[0].plot(c[f"v:{name}"][sel].astype(float), c[primary][sel].astype(float), ".", ms=3, label=ctl)
            row[0].set_xlabel(name)
            row[0].set_ylabel(primary)
            row[0].legend(fontsize=7)
            if paired:
                g, lq, xs = _paired(c, primary, beside=f"v:{name}")
                row[1].plot(xs, g - lq, ".", ms=3, color="C2")
                row[1].axhline(0.0, color="k", lw=0.8)
                row[1].set_xlabel(name)
                row[1].set_ylabel(f"{primary}: game − LQR")
        fig.tight_layout()
        fig.savefig(out / "sensitivity.png", dpi=80)
        plt.close(fig)
        pngs["sensitivity"] = "sensitivity.png"
    return pngs


def replay_command(campaign, out, sample):
    """The one command that flies sample ``sample`` again as a single SITL run with its plots."""
    return shlex.join(
        [
            "lqigdg",
            "sitl",
            campaign.config,
            "--campaign",
            str(out),
            "--sample",
            str(sample),
            "--transport",
            "inprocess",
            "--out",
            str(Path(out) / f"replay-{sample}"),
        ]
    )


def _worst(table, campaign, out, primary):
    """The worst runs that flew, per controller: those that diverged, then by ``primary``."""
    c = _columns(table)
    rows = []
    for ctl in campaign.controllers:
        sel = np.nonzero(c["controller"] == ctl)[0]
        failed = [i for i in sel if c["status"][i] == "diverged"]  # flew, and failed: its replay flies
        finite = [i for i in sel if c["status"][i] == "ok" and math.isfinite(float(c[primary][i]))]
        ranked = failed + sorted(finite, key=lambda i: -float(c[primary][i]))
        for i in ranked[:WORST]:
            s = int(c["sample"][i])
            rows.append(
                {
                    "controller": ctl,
                    "sample": s,
                    "status": c["status"][i],
                    "reason": c["reason"][i],
                    primary: float(c[primary][i]),
                    "values": {f.name: float(c[f"v:{f.name}"][i]) for f in campaign.factors},
                    "replay": replay_command(campaign, out, s),
                }
            )
    return rows


def _fmt(v):
    return f"{v:.4g}" if isinstance(v, float) else html.escape(str(v))


# size: the report's HTML sections in page order, one f-string each
def write_report(table, campaign, out):
    """``report.html``, its plots and ``summary.json`` in ``out``; returns the HTML's path and the summary."""
    out = Path(out)
    summary = summarize(table, campaign)
    primary = _primary(summary)
    pngs = _plots(table, campaign, out, primary)
    summary["worst"] = _worst(table, campaign, out, primary)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=True) + "\n")
    parts = [
        f"<h1>Campaign: {html.escape(campaign.scenario)} on {html.escape(campaign.config)}</h1>",
        f"<p>{summary['samples']} samples, {summary['runs']} runs, seed {campaign.seed}, spec sha256 "
        f"{campaign.config_sha256[:16]}. Varied: {html.escape('; '.join(summary['factors'])) or 'nothing'}.</p>",
        "<p>Data: <a href='results.parquet'>results.parquet</a> (one row per run), "
        "<a href='summary.json'>summary.json</a>.</p>",
    ]
    if summary["paired"]:
        parts.append(
            f"<h2>Game − LQR, paired over the same samples ({LEVEL:.0%} intervals)</h2><table border=1>"
            "<tr><th>metric</th><th>n</th><th>mean difference</th><th>bootstrap CI</th><th>relative</th>"
            "<th>game better</th><th>its CI</th><th>ties</th></tr>"
        )
        for m, p in summary["paired"].items():
            rel = f"{100 * p['relative_mean']:+.1f} %" if math.isfinite(p["relative_mean"]) else "-"
            parts.append(
                f"<tr><td>{m}</td><td>{p['n']}</td><td>{p['mean_difference']:+.4g}</td>"
                f"<td>[{p['ci'][0]:+.4g}, {p['ci'][1]:+.4g}]</td><td>{rel}</td>"
                f"<td>{100 * p['game_better_fraction']:.1f} %</td><td>[{100 * p['game_better_ci'][0]:.1f}, "
                f"{100 * p['game_better_ci'][1]:.1f}] %</td><td>{p['ties']}</td></tr>"
            )
        parts.append(
            "</table><p>Negative differences: the game controller does better (every metric is lower-is-better).</p>"
        )
    parts.append(
        "<h2>Per controller</h2><table border=1><tr><th>controller</th><th>runs</th><th>not a rig</th>"
        "<th>failure rate (of the rest)</th>"
        "<th>outcomes</th><th>criteria passed (of the runs that flew)</th>"
        + "".join(f"<th>{m} median / p95</th>" for m in METRICS)
        + "</tr>"
    )
    for ctl, p in summary["controllers"].items():
        cells = "".join(
            f"<td>{p['metrics'][m]['median']:.4g} / {p['metrics'][m]['p95']:.4g}</td>"
            if m in p["metrics"]
            else "<td>-</td>"
            for m in METRICS
        )
        parts.append(
            f"<tr><td>{ctl}</td><td>{p['runs']}</td><td>{p['not_flown']}</td>"
            f"<td>{100 * p['failure_rate']:.1f} % ({p['failed']} of {p['asked']})</td>"
            f"<td>{html.escape(json.dumps(p['status']))}</td><td>{100 * p['criteria_pass_rate']:.1f} %</td>"
            f"{cells}</tr>"
        )
    outcomes = {
        "ok": "flew",
        **{k: f"not a rig, not counted as a failure: {d}" for k, d in NOT_FLOWN.items()},
        **{k: f"a failure: {d}" for k, d in FAILED.items()},
    }
    parts.append(
        "</table><dl>"
        + "".join(f"<dt>{k}</dt><dd>{d}</dd>" for k, d in outcomes.items())
        + "".join(f"<dt>{m}</dt><dd>{d}</dd>" for m, d in METRICS.items())
        + "</dl>"
    )
    for key, title in (
        ("distributions", "Distributions"),
        ("paired", "Paired differences"),
        ("sensitivity", f"Sensitivity of {primary} to each varied quantity"),
    ):
        if key in pngs:
            parts.append(f"<h2>{title}</h2><img src='{pngs[key]}' width='800'>")
    parts.append(
        f"<h2>Worst runs that flew, by {primary} (diverged first)</h2><table border=1><tr><th>controller</th>"
        f"<th>sample</th><th>outcome</th><th>{primary}</th><th>values</th><th>replay</th></tr>"
    )
    for w in summary["worst"]:
        outcome = w["status"] + (f": {w['reason']}" if w["reason"] else "")
        vals = ", ".join(f"{k} = {v:.4g}" for k, v in w["values"].items())
        parts.append(
            f"<tr><td>{w['controller']}</td><td>{w['sample']}</td><td>{html.escape(outcome)}</td>"
            f"<td>{_fmt(w[primary])}</td><td>{html.escape(vals)}</td>"
            f"<td><code>{html.escape(w['replay'])}</code></td></tr>"
        )
    parts.append("</table>")
    page = out / "report.html"
    page.write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>lqigdg campaign</title></head><body>"
        + "".join(parts)
        + "</body></html>\n"
    )
    return page, summary
