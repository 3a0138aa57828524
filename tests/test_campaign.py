"""Robustness campaigns: the uncertainty spec, Dask with a worker killed, interrupt and resume, the
report's intervals against known truths, bad input, and a sample flown again."""

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib

import numpy as np
import pyarrow.parquet as pq
import pytest

from hil.campaign.engine import Campaign, connect, read_results, run_campaign
from hil.campaign.report import bootstrap_mean, wilson
from hil.campaign.uncertainty import VaryError, draw, parse_vary

from conftest import CONFIGS, interruptible

pytestmark = pytest.mark.xdist_group("campaign")  # its module fixtures are built once, on one worker

CONFIG = str(CONFIGS / "default.toml")
DATA = tomllib.loads((CONFIGS / "default.toml").read_text())
VARY = ["inertia.Ixx=*uniform(0.8,1.2)", "inertia.Iyy=*uniform(0.8,1.2)", "rotor.time_constant=uniform(0.03,0.08)",
        "disturbance.magnitude=uniform(0,0.2)"]  # fmt: skip
RUNS = 10
LQIGDG = [sys.executable, "-m", "codegen.cli"]


def _campaign(runs=RUNS, vary=VARY, scenario="disturbance", seed=11):
    from codegen.spec import load_spec

    return Campaign(CONFIG, load_spec(CONFIG).hash, scenario, runs, ("game", "lqr"), parse_vary(vary, DATA, CONFIG),
                    seed)  # fmt: skip


def _cluster(n):
    return connect(None, n)  # the local cluster lqigdg campaign starts


def _rows(out):
    """Every run's row, as JSON text: NaN (a metric a run has not) compares equal to itself."""
    return json.dumps(read_results(out).to_pylist(), sort_keys=True)


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    """The reference: the campaign on a single worker."""
    out = tmp_path_factory.mktemp("one")
    client, cluster = _cluster(1)
    try:
        run_campaign(_campaign(), DATA, out, client)
    finally:
        client.close()
        cluster.close()
    return _rows(out)


# ---- the uncertainty spec ---------------------------------------------------------------------
def test_samples_depend_on_the_seed_and_their_index_alone():
    f = parse_vary(VARY, DATA, CONFIG)
    a = [draw(f, 5, i, DATA) for i in range(20)]
    assert [draw(f, 5, i, DATA) for i in reversed(range(20))] == a[::-1]
    assert draw(f, 6, 0, DATA) != a[0]
    ixx = np.array([s["inertia.Ixx"] for s in a]) / DATA["inertia"]["Ixx"]
    assert np.all((ixx >= 0.8) & (ixx <= 1.2)) and np.ptp(ixx) > 0.2  # relative: nominal × draw


def test_a_toml_vary_table_reads_like_the_inline_form(tmp_path):
    p = tmp_path / "vary.toml"
    p.write_text('[vary]\n"inertia.Ixx" = { dist = "uniform", low = 0.8, high = 1.2, relative = true }\n'
                 '"sensors.gyro.bias[0]" = { dist = "normal", mean = 0.0, std = 0.002 }\n'
                 '"rotor.time_constant" = { dist = "lognormal", median = 0.05, sigma = 0.2 }\n')  # fmt: skip
    toml = parse_vary([str(p)], DATA, CONFIG)
    inline = parse_vary(["inertia.Ixx=*uniform(0.8,1.2)", "sensors.gyro.bias[0]=normal(0,0.002)",
                         "rotor.time_constant=lognormal(0.05,0.2)"], DATA, CONFIG)  # fmt: skip
    assert toml == inline


@pytest.mark.parametrize(
    ("vary", "message"),
    [
        ("inertia.Jxx=uniform(0.01,0.02)", "unknown parameter 'inertia.Jxx'"),
        ("inertia.Ixx=uniform(-0.01,0.03)", "reaches -0.01, which the rig spec refuses: .*inertia.Ixx: must be > 0"),
        ("rotor.time_constant=normal(0.05,0.02)", "reaches -0.05, which the rig spec refuses"),
        ("inertia.Ixx=uniform(0.03,0.02)", "uniform needs low <= high"),
        ("disturbance.magnitude=uniform(-1,1)", "outside \\[0, inf\\]"),
        ("disturbance.magnitude=*uniform(0,1)", "varied absolutely"),
        ("inertia.Ixx=gamma(1,2)", "not NAME=DIST"),
        ("name", "cannot read"),
    ],
)
def test_an_impossible_uncertainty_is_refused_with_its_reason(vary, message):
    with pytest.raises(VaryError, match=message):
        parse_vary([vary], DATA, CONFIG)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vary", "inertia.Jxx=uniform(0.01,0.02)"], "unknown parameter 'inertia.Jxx'"),
        (["--vary", "inertia.Ixx=uniform(-0.01,0.03)"], "inertia.Ixx: must be > 0"),
        (["--controllers", "game,pid"], "--controllers 'game,pid'"),
        (["--runs", "0"], "--runs must be at least 1"),
        (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the scheduler at tcp://127.0.0.1:9"),
    ],
)
def test_bad_campaign_input_is_one_line_and_exit_2_and_nothing_starts(tmp_path, args, message):
    out = tmp_path / "c"
    base = ["campaign", CONFIG, "--scenario", "level", "--runs", "2", "--out", str(out)]
    r = subprocess.run([*LQIGDG, *base, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not out.exists()


@pytest.mark.parametrize("text", ["{not json", '{"scenario": "level"}'])
def test_a_directory_whose_manifest_is_not_one_is_refused_both_ways(tmp_path, text):
    """As ``--out`` of a new campaign and as ``--campaign`` of a replay: exit 2, one line, and the
    file left as it was."""
    out = tmp_path / "c"
    out.mkdir()
    (out / "campaign.json").write_text(text)
    fly = subprocess.run([*LQIGDG, "campaign", CONFIG, "--scenario", "level", "--runs", "2", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    replay = subprocess.run([*LQIGDG, "sitl", CONFIG, "--campaign", str(out), "--sample", "0"],
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    for r, lead in ((fly, "campaign: "), (replay, f"--campaign {out}: ")):
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr  # no cluster was started
        assert lead in lines[0] and "is not a campaign manifest" in lines[0], lines[0]
    assert "choose another --out" in fly.stderr
    assert (out / "campaign.json").read_text() == text


# ---- Dask: a worker killed, a campaign interrupted ----------------------------------------------
def test_a_worker_killed_mid_campaign_loses_nothing_and_changes_nothing(tmp_path, one_worker):
    client, cluster = _cluster(2)
    killed = {}

    def kill_a_busy_worker(row, done, total):
        if killed:
            return
        busy = {w: ts for w, ts in client.processing().items() if ts}
        pids = client.run(os.getpid)
        worker = next(iter(busy))
        killed["worker"], killed["tasks"] = worker, len(busy[worker])
        os.kill(pids[worker], signal.SIGKILL)

    try:
        run_campaign(_campaign(), DATA, tmp_path, client, on_result=kill_a_busy_worker)
    finally:
        client.close()
        cluster.close()
    assert killed["tasks"] >= 1  # it died with work on it, which was flown again elsewhere
    rows = json.loads(_rows(tmp_path))
    failed = [(r["status"], r.get("reason")) for r in rows if r["status"] != "ok"]
    assert len(rows) == 2 * RUNS and not failed, failed
    assert _rows(tmp_path) == one_worker


def _cli_campaign(out, *extra):
    return [*LQIGDG, "campaign", CONFIG, "--scenario", "disturbance", "--runs", str(RUNS), "--seed", "11",
            *[a for v in VARY for a in ("--vary", v)], "--out", str(out), *extra]  # fmt: skip


def test_an_interrupted_campaign_resumes_on_an_existing_cluster_and_the_sample_replays(tmp_path, one_worker):
    out = tmp_path / "c"
    # Ctrl-C reaches it, whatever the suite inherited
    p = subprocess.Popen(_cli_campaign(out, "--workers", "1"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, preexec_fn=interruptible)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "runs").glob("*.parquet"))) < 3:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "interrupted" in err and "the same command resumes" in err
    partial = len(list((out / "runs").glob("*.parquet")))
    assert 3 <= partial < 2 * RUNS
    client, cluster = _cluster(1)  # an existing cluster, found by its address
    try:
        r = subprocess.run(_cli_campaign(out, "--scheduler", cluster.scheduler_address), capture_output=True,
                           text=True, timeout=300)  # fmt: skip
    finally:
        client.close()
        cluster.close()
    assert r.returncode == 0, r.stderr
    assert f"{2 * RUNS - partial} runs flown" in r.stderr
    assert _rows(out) == one_worker
    assert pq.read_table(out / "results.parquet").num_rows == 2 * RUNS
    summary = json.loads((out / "summary.json").read_text())
    worst = summary["worst"][0]
    assert "report:" in r.stdout and (out / "report.html").exists()
    # the report's replay command flies that sample again, as one SITL run, to the same numbers
    argv = worst["replay"].split()[1:]
    replay = subprocess.run([*LQIGDG, *argv], capture_output=True, text=True, timeout=300)
    assert replay.returncode in (0, 1), replay.stderr
    m = json.loads((out / f"replay-{worst['sample']}" / "metrics.json").read_text())["disturbance"]["metrics"]
    peak = max(m[worst["controller"]]["axes"][a]["dist_peak"] for a in ("roll", "pitch"))
    assert peak == worst["peak_deg"]
    other = [*LQIGDG, "campaign", CONFIG, "--scenario", "level", "--runs", "3", "--out", str(out)]
    again = subprocess.run(other, capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "holds another campaign" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1  # refused before any cluster started


def test_an_infeasible_design_is_a_result_not_a_crash(tmp_path):
    vary = ["design.Rd=uniform(0.05,3.0)"]
    f = parse_vary(vary, DATA, CONFIG)
    # a seed whose three samples hold a hopeless Rd (the default rig needs about 1) and a comfortable one
    rd = {s: [draw(f, s, i, DATA)["design.Rd"] for i in range(3)] for s in range(100)}
    seed = next(s for s, v in rd.items() if min(v) < 0.2 and max(v) > 2.0)
    client, cluster = _cluster(2)
    try:
        run_campaign(_campaign(3, vary, "level", seed), DATA, tmp_path, client)
    finally:
        client.close()
        cluster.close()
    rows = json.loads(_rows(tmp_path))
    assert len(rows) == 6
    infeasible = [r for r in rows if r["status"] == "infeasible"]
    assert infeasible and all("saddle" in r["reason"] or "Rd" in r["reason"] for r in infeasible), infeasible
    assert any(r["status"] == "ok" and math.isfinite(r["settling_s"]) for r in rows), rows


# ---- the report's intervals against known truths ------------------------------------------------
def test_the_bootstrap_interval_of_a_mean_covers_the_true_mean_95_percent_of_the_time():
    rng = np.random.default_rng(2)
    trials, hits = 400, 0
    for _ in range(trials):
        d = rng.normal(0.3, 1.0, 60)
        lo, hi = bootstrap_mean(d, rng, n=1000)
        hits += lo <= 0.3 <= hi
    assert 0.91 <= hits / trials <= 0.98  # a percentile bootstrap runs a little narrow at n = 60


def test_the_wilson_interval_covers_a_true_proportion_95_percent_of_the_time():
    rng = np.random.default_rng(3)
    k = rng.binomial(200, 0.3, 4000)
    cover = np.mean([wilson(int(x), 200)[0] <= 0.3 <= wilson(int(x), 200)[1] for x in k])
    assert 0.93 <= cover <= 0.97
