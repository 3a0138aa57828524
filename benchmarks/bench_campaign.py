"""Campaign throughput: runs per minute on 1 and 2 local Dask workers, and the scaling ratio.

Run: ``.venv/bin/python benchmarks/bench_campaign.py [RUNS]``. The campaign is the robustness
question of ``configs/campaigns/robustness.toml`` (the 80 s disturbance scenario, both
controllers). Each cluster first flies a two-sample campaign so that its workers have loaded
the compiled plant; the timed campaign follows on the same workers.
"""

import sys
import tempfile
import time
import tomllib
from pathlib import Path

from codegen.spec import load_spec
from hil.campaign.engine import Campaign, connect, run_campaign
from hil.campaign.uncertainty import parse_vary

CONFIG = "configs/default.toml"
VARY = "configs/campaigns/robustness.toml"


def main(runs=40):
    data = tomllib.loads(Path(CONFIG).read_text())
    factors = parse_vary([VARY], data, CONFIG)
    spec = load_spec(CONFIG)
    rate = {}
    for workers in (1, 2):
        client, cluster = connect(None, workers)
        try:
            with tempfile.TemporaryDirectory() as warm, tempfile.TemporaryDirectory() as out:
                run_campaign(Campaign(CONFIG, spec.hash, "disturbance", 2 * workers, ("game", "lqr"), factors, 99),
                             data, warm, client)  # fmt: skip
                t0 = time.perf_counter()
                run_campaign(Campaign(CONFIG, spec.hash, "disturbance", runs, ("game", "lqr"), factors, 0), data, out,
                             client)  # fmt: skip
                elapsed = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
        rate[workers] = 2 * runs / elapsed * 60
        print(f"  {workers} worker(s): {2 * runs} runs of 80 s in {elapsed:5.1f} s = {rate[workers]:6.0f} runs/min "
              f"({2 * runs * 80 / elapsed:5.0f}x real time)", flush=True)  # fmt: skip
    print(f"  scaling 2 workers / 1 worker = {rate[2] / rate[1]:.2f}")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:]))
