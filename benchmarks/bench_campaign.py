"""Campaign throughput: runs per minute on 1 and 2 local Dask workers, the scaling ratio, and the
capacity of the collection path alone.

Run: ``.venv/bin/python benchmarks/bench_campaign.py [RUNS] [COLLECTED]``. The campaign is the
robustness question of ``configs/campaigns/robustness.toml`` (the 80 s disturbance scenario, both
controllers). Each cluster first flies a two-sample campaign so that its workers have loaded the
compiled plant; the timed campaign follows on the same workers.

The collection path is measured with the flights replaced by precomputed rows: ``COLLECTED`` runs
(default 20 000) through the same engine (batches, the workers' Parquet writes into the output
directory, the client's bookkeeping), timed from the first batch that lands to the last. Divided
by one worker's rate of real flights, it gives the worker count at which collection would saturate.
"""

import math
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from codegen.spec import load_spec
from hil.campaign.engine import Campaign, close, connect, run_campaign
from hil.campaign.flight import METRICS, base_row
from hil.campaign.uncertainty import parse_vary

CONFIG = "configs/default.toml"
VARY = "configs/campaigns/robustness.toml"


def precomputed(config_data, config_path, scenario, task, image, seed):
    """A finished run's row without the flight: the shape :func:`hil.campaign.flight.fly` returns."""
    return {**base_row(task, seed), **dict.fromkeys(METRICS, 1.0), "passed": True}


def flights(data, factors, spec, runs):
    rate = {}
    for workers in (1, 2):
        client, cluster = connect(None, workers)
        try:
            with tempfile.TemporaryDirectory() as warm, tempfile.TemporaryDirectory() as out:
                run_campaign(
                    Campaign(CONFIG, spec.hash, "disturbance", 2 * workers, ("game", "lqr"), factors, 99),
                    data,
                    warm,
                    client,
                )
                t0 = time.perf_counter()
                run_campaign(
                    Campaign(CONFIG, spec.hash, "disturbance", runs, ("game", "lqr"), factors, 0), data, out, client
                )
                elapsed = time.perf_counter() - t0
        finally:
            close(client, cluster)
        rate[workers] = 2 * runs / elapsed * 60
        print(
            f"  {workers} worker(s): {2 * runs} runs of 80 s in {elapsed:5.1f} s = {rate[workers]:6.0f} runs/min "
            f"({2 * runs * 80 / elapsed:5.0f}x real time)",
            flush=True,
        )
    print(f"  scaling 2 workers / 1 worker = {rate[2] / rate[1]:.2f}")
    return rate


def collector(data, factors, spec, collected):
    """Results per second the collection path absorbs, flights replaced by precomputed rows."""
    client, cluster = connect(None, 2)
    landed = []
    try:
        with tempfile.TemporaryDirectory() as out:
            campaign = Campaign(CONFIG, spec.hash, "disturbance", collected // 2, ("game", "lqr"), factors, 0)
            run_campaign(
                campaign,
                data,
                out,
                client,
                flight=precomputed,
                on_batch=lambda n, done, total: landed.append((time.perf_counter(), n)),
            )
            files = len(list((Path(out) / "runs").glob("*.parquet")))
    finally:
        close(client, cluster)
    rows = sum(n for _, n in landed[1:])
    rate = rows / (landed[-1][0] - landed[0][0])
    print(
        f"  collection: {rows} precomputed results in {len(landed) - 1} batches ({files} files) at "
        f"{rate:7.0f} results/s",
        flush=True,
    )
    return rate


def main(runs=40, collected=20_000):
    data = tomllib.loads(Path(CONFIG).read_text())
    factors = parse_vary([VARY], data, CONFIG)
    spec = load_spec(CONFIG)
    rate = flights(data, factors, spec, runs)
    capacity = collector(data, factors, spec, collected)
    per_worker = rate[1] / 60
    print(
        f"  one worker flies {per_worker:.2f} runs/s ({1 / per_worker:.3f} s a run): collection saturates at "
        f"about {math.floor(capacity / per_worker)} workers"
    )


if __name__ == "__main__":
    main(*map(int, sys.argv[1:]))
