"""``lqigdg campaign``: fly a scenario over a rig's uncertainty with both controllers, on Dask."""

import math
import sys
import time
from pathlib import Path

from codegen.cli import EXIT_OK, ProgressBar
from codegen.criteria import SCENARIOS
from codegen.errors import LqigdgError
from codegen.tomlfile import read_toml

from .errors import CampaignError

__all__ = ["load_campaign", "register", "replay_sample"]

CONTROLLERS = ("game", "lqr")


def _controllers(text):
    names = [c.strip() for c in text.split(",") if c.strip()]
    bad = [c for c in names if c not in CONTROLLERS]
    if not names or bad or len(set(names)) != len(names):
        raise CampaignError(
            f"campaign: --controllers {text!r}: a comma-separated list of {', '.join(CONTROLLERS)}, each once"
        )
    return tuple(names)


def _campaign(args):
    from codegen.spec import load_spec

    from .question import Campaign
    from .uncertainty import parse_vary

    spec = load_spec(args.config)
    if spec.codegen is None:
        raise CampaignError(f"campaign: {args.config} has no [codegen] table: there is no firmware to fly")
    if args.runs < 1:
        raise CampaignError(f"campaign: --runs must be at least 1, got {args.runs}")
    if args.workers is not None and args.workers < 1:
        raise CampaignError(f"campaign: --workers must be at least 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise CampaignError("campaign: --workers sizes the local cluster; an existing --scheduler has its own")
    data = read_toml(args.config)
    factors = parse_vary(args.vary, data, args.config)
    return Campaign(
        args.config, spec.hash, args.scenario, args.runs, _controllers(args.controllers), factors, args.seed
    ), data


def _cmd_campaign(args):
    campaign, data = _campaign(args)  # the input refused, if it is, before Dask and the flight code load
    import pyarrow.parquet as pq

    from .engine import close, connect, run_campaign
    from .report import write_report
    from .store import check_out, read_results, write_atomic

    check_out(campaign, args.out)
    client, cluster = connect(args.scheduler, args.workers)
    bar = ProgressBar(sys.stderr, "campaign")
    t0 = time.monotonic()
    flown, interrupted = 0, False
    try:
        n_workers = len(client.scheduler_info()["workers"])
        print(
            f"campaign: {campaign.runs} samples × {len(campaign.controllers)} controllers on {n_workers} workers; "
            f"Dask dashboard: {client.dashboard_link}",
            file=sys.stderr,
            flush=True,
        )

        def on_batch(rows, done, total):
            nonlocal flown
            flown += rows
            bar.update(done / total)

        def notice(line):
            print(line, file=sys.stderr, flush=True)

        run_campaign(campaign, data, args.out, client, on_batch=on_batch, notice=notice)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        close(client, cluster)  # a local cluster's workers are gone: what is on disk is all there is
        if interrupted:
            table = read_results(args.out)
            done = 0 if table is None else table.num_rows
            more = "" if cluster is not None else " (batches running on the cluster may still add theirs)"
            print(
                f"\ncampaign: interrupted: {done} of {campaign.runs * len(campaign.controllers)} runs are in "
                f"{args.out}{more}; the same command resumes",
                file=sys.stderr,
            )
    bar.done(f"{flown} runs flown in {time.monotonic() - t0:.0f} s")
    table = read_results(args.out, campaign.runs)
    write_atomic(Path(args.out) / "results.parquet", lambda tmp: pq.write_table(table, tmp))
    page, summary = write_report(table, campaign, args.out)
    for ctl, p in summary["controllers"].items():
        print(
            f"{ctl}: {p['asked']} runs, {p['not_flown']} more not a rig; failure rate "
            f"{100 * p['failure_rate']:.1f} % ({p['failed']} of {p['asked']}); outcomes {p['status']}"
        )
    for m, p in summary["paired"].items():
        rel = f", {100 * p['relative_mean']:+.1f} %" if math.isfinite(p["relative_mean"]) else ""
        print(
            f"{m}: game − LQR {p['mean_difference']:+.4g} (95 % CI [{p['ci'][0]:+.4g}, {p['ci'][1]:+.4g}]{rel}), "
            f"game better in {p['game_better']} of {p['n']}, {p['ties']} ties"
        )
    print(f"report: {page}")
    return EXIT_OK


def load_campaign(directory):
    """The :class:`Campaign` recorded in ``directory``."""
    from .store import read_manifest

    return read_manifest(directory, f"--campaign {directory}")


def replay_sample(config, directory, index):
    """``(design spec, plant spec, scenario, values)`` of sample ``index`` of the campaign in ``directory``.

    Raises :class:`CampaignError` if the campaign was flown with another rig spec than ``config``.
    """
    from dataclasses import replace

    from codegen.spec import load_spec

    from .flight import sample_scenario
    from .uncertainty import apply_to_spec

    campaign = load_campaign(directory)
    spec = load_spec(config)
    if spec.hash != campaign.config_sha256:
        raise CampaignError(
            f"--campaign {directory}: flown with another rig spec than {config} "
            f"(sha256 {campaign.config_sha256[:12]}, this one {spec.hash[:12]})"
        )
    if not 0 <= index < campaign.runs:
        raise CampaignError(f"--sample {index}: the campaign has samples 0 to {campaign.runs - 1}")
    data = read_toml(config)
    values, noise = campaign.sample(index, data)
    design = apply_to_spec(data, values, config, design=True)
    _, plant, sc = sample_scenario(data, config, campaign.scenario, values, noise)
    return design, plant, replace(sc, controllers=campaign.controllers), values


def register(sub):
    """Add ``campaign`` to the ``lqigdg`` subcommands."""
    c = sub.add_parser(
        "campaign",
        help="fly a scenario many times over the rig's uncertainty, game and LQR paired, "
        "on Dask; write the results (Parquet) and a report",
    )
    c.add_argument("config", help="rig spec (TOML) with a [codegen] table")
    c.add_argument("--scenario", required=True, choices=SCENARIOS)
    c.add_argument("--runs", type=int, required=True, help="samples; each is flown by every controller")
    c.add_argument("--controllers", default="game,lqr", help="comma-separated: game, lqr (default both)")
    c.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="SPEC",
        help="a TOML file with a [vary] table, or NAME=DIST(a,b) with DIST uniform, normal or "
        "lognormal (NAME=*DIST(…) multiplies the nominal value); repeatable",
    )
    c.add_argument("--out", required=True, help="campaign directory; an interrupted campaign resumes from it")
    c.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="an existing Dask scheduler (tcp://host:8786); default: a local cluster",
    )
    c.add_argument("--workers", type=int, default=None, help="local cluster size (default: one per CPU)")
    c.add_argument("--seed", type=int, default=0, help="the campaign's seed: sample i depends on (seed, i) alone")
    c.set_defaults(func=_cmd_campaign)
    return c


def refuse_replay_options(args):
    """``--sample`` needs ``--campaign`` and the other way round."""
    if (args.campaign is None) != (args.sample is None):
        raise LqigdgError("sitl: --campaign DIR and --sample I go together")
