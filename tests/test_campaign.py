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
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from codegen.errors import SpecError
from hil.campaign.engine import Campaign, CampaignError, batches, connect, fly_batch, read_results, run_campaign
from hil.campaign.flight import METRICS, base_row, fly, sample_scenario
from hil.campaign.question import Task
from hil.campaign.report import _worst, bootstrap_mean, summarize, wilson
from hil.campaign.uncertainty import VaryError, draw, parse_vary

from conftest import CONFIGS, interruptible

pytestmark = pytest.mark.xdist_group("campaign")  # its module fixtures are built once, on one worker

CONFIG = str(CONFIGS / "default.toml")
DATA = tomllib.loads((CONFIGS / "default.toml").read_text())
VARY = [
    "inertia.Ixx=*uniform(0.8,1.2)",
    "inertia.Iyy=*uniform(0.8,1.2)",
    "rotor.time_constant=uniform(0.03,0.08)",
    "disturbance.magnitude=uniform(0,0.2)",
]
RUNS = 10
LQIGDG = [sys.executable, "-m", "codegen.cli"]


def _campaign(runs=RUNS, vary=VARY, scenario="disturbance", seed=11):
    from codegen.spec import load_spec

    return Campaign(
        CONFIG, load_spec(CONFIG).hash, scenario, runs, ("game", "lqr"), parse_vary(vary, DATA, CONFIG), seed
    )


def _cluster(n):
    return connect(None, n)  # the local cluster lqigdg campaign starts


def _rows(out):
    """Every run's row, as JSON text: NaN (a metric a run has not) compares equal to itself."""
    return json.dumps(read_results(out).to_pylist(), sort_keys=True)


@pytest.fixture(scope="module")
def reference_out(tmp_path_factory):
    """The reference: the campaign flown on a single worker; its output directory."""
    out = tmp_path_factory.mktemp("one")
    client, cluster = _cluster(1)
    try:
        run_campaign(_campaign(), DATA, out, client)
    finally:
        client.close()
        cluster.close()
    return out


@pytest.fixture(scope="module")
def one_worker(reference_out):
    """The reference's rows."""
    return _rows(reference_out)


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
    p.write_text(
        '[vary]\n"inertia.Ixx" = { dist = "uniform", low = 0.8, high = 1.2, relative = true }\n'
        '"sensors.gyro.bias[0]" = { dist = "normal", mean = 0.0, std = 0.002 }\n'
        '"rotor.time_constant" = { dist = "lognormal", median = 0.05, sigma = 0.2 }\n'
    )
    toml = parse_vary([str(p)], DATA, CONFIG)
    inline = parse_vary(
        [
            "inertia.Ixx=*uniform(0.8,1.2)",
            "sensors.gyro.bias[0]=normal(0,0.002)",
            "rotor.time_constant=lognormal(0.05,0.2)",
        ],
        DATA,
        CONFIG,
    )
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
    fly = subprocess.run(
        [*LQIGDG, "campaign", CONFIG, "--scenario", "level", "--runs", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    replay = subprocess.run(
        [*LQIGDG, "sitl", CONFIG, "--campaign", str(out), "--sample", "0"], capture_output=True, text=True, timeout=120
    )
    for r, lead in ((fly, "campaign: "), (replay, f"--campaign {out}: ")):
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr  # no cluster was started
        assert lead in lines[0] and "is not a campaign manifest" in lines[0], lines[0]
    assert "choose another --out" in fly.stderr
    assert (out / "campaign.json").read_text() == text


def test_an_output_path_under_a_file_is_refused_before_any_cluster_starts(tmp_path):
    (tmp_path / "afile").write_text("")
    out = tmp_path / "afile" / "sub"
    r = subprocess.run(
        [*LQIGDG, "campaign", CONFIG, "--scenario", "level", "--runs", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr  # the cluster's first line never came
    assert f"cannot create --out {out}: {tmp_path / 'afile'} is a file" in lines[0]


# ---- batches, and what a worker writes --------------------------------------------------------
def test_batches_hold_each_run_once_one_controller_each_and_keep_every_worker_queued():
    tasks = [Task(i, c, {}, 0) for i in range(100) if i % 7 for c in ("game", "lqr")]
    for workers in (1, 2, 100):
        got = batches(tasks, workers)
        runs = [(t.index, t.controller) for _, b in got for t in b]
        assert sorted(runs) == sorted((t.index, t.controller) for t in tasks)  # each once
        assert all(len({t.controller for t in b}) == 1 for _, b in got)
        assert len({name for name, _ in got}) == len(got)
        assert max(len(b) for _, b in got) <= 32
        assert len(got) >= min(len(tasks), 8 * workers) or max(len(b) for _, b in got) == 32


def test_a_worker_that_does_not_see_the_output_directory_says_so(tmp_path):
    campaign = _campaign(1)
    with pytest.raises(CampaignError, match=f"does not see {tmp_path / 'elsewhere'}: .*shares"):
        fly_batch(campaign, DATA, tmp_path / "elsewhere", "000000-000000-game", campaign.tasks(DATA)[:1], None)


def test_samples_that_are_not_a_rig_are_counted_apart_from_failures_and_never_among_the_worst():
    vary = ["inertia.Ixx=*uniform(0.7,1.3)", "inertia.Iyy=*uniform(0.7,1.3)", "inertia.Izz=*uniform(0.7,1.3)"]
    campaign = _campaign(40, vary, "disturbance", 1)
    tasks = campaign.tasks(DATA)
    physical = {}
    for t in tasks:
        try:
            sample_scenario(DATA, CONFIG, campaign.scenario, t.values, t.noise_seed)
            physical[t.index] = True
        except SpecError:
            physical[t.index] = False
    # flown for real: a sample whose inertias break the triangle inequality never reaches the build
    rows = [fly(DATA, CONFIG, campaign.scenario, t, None, campaign.seed) for t in tasks if not physical[t.index]]
    bad = [r for r in rows if r["status"] == "nonphysical"]
    assert bad and len(bad) == len(rows) and all("triangle inequality" in r["reason"] for r in bad), rows
    good = [t for t in tasks if physical[t.index]][:6]
    # the flown ones, with known metrics: one diverged, the rest ok with peaks 1, 2, ...
    known = []
    for k, t in enumerate(good):
        row = base_row(t, campaign.seed, "diverged" if k == 0 else "ok", "roll reached 46°" if k == 0 else "")
        known.append({**row, **dict.fromkeys(METRICS, float(k)), "passed": k > 0})
    table = pa.Table.from_pylist([r for r in rows if r["status"] == "nonphysical"] + known)
    summary = summarize(table, campaign)
    for ctl in ("game", "lqr"):
        mine = [r for r in known if r["controller"] == ctl]
        p = summary["controllers"][ctl]
        assert p["not_flown"] == sum(r["controller"] == ctl for r in bad)
        assert p["asked"] == len(mine) and p["failed"] == sum(r["status"] == "diverged" for r in mine)
        assert p["failure_rate"] == pytest.approx(p["failed"] / len(mine))
    worst = _worst(table, campaign, "out", "peak_deg")
    for ctl in ("game", "lqr"):  # diverged first, then the flown runs by their peak, worst first
        mine = [r for r in known if r["controller"] == ctl]
        expect = [r for r in mine if r["status"] == "diverged"]
        expect += sorted((r for r in mine if r["status"] == "ok"), key=lambda r: -r["peak_deg"])
        assert [w["sample"] for w in worst if w["controller"] == ctl] == [r["sample"] for r in expect][:5]


# ---- Dask: a worker killed, a campaign interrupted ----------------------------------------------
def test_a_worker_killed_mid_campaign_loses_nothing_and_changes_nothing(tmp_path, one_worker):
    client, cluster = _cluster(2)
    killed = {}

    def kill_a_busy_worker(rows, done, total):
        if killed:
            return
        busy = {w: ts for w, ts in client.processing().items() if ts}
        pids = client.run(os.getpid)
        worker = next(iter(busy))
        killed["worker"], killed["tasks"] = worker, len(busy[worker])
        os.kill(pids[worker], signal.SIGKILL)

    try:
        run_campaign(_campaign(), DATA, tmp_path, client, on_batch=kill_a_busy_worker)
    finally:
        client.close()
        cluster.close()
    assert killed["tasks"] >= 1  # it died with work on it, which was flown again elsewhere
    rows = json.loads(_rows(tmp_path))
    failed = [(r["status"], r.get("reason")) for r in rows if r["status"] != "ok"]
    assert len(rows) == 2 * RUNS and not failed, failed
    assert _rows(tmp_path) == one_worker


def _cli_campaign(out, *extra):
    return [
        *LQIGDG,
        "campaign",
        CONFIG,
        "--scenario",
        "disturbance",
        "--runs",
        str(RUNS),
        "--seed",
        "11",
        *[a for v in VARY for a in ("--vary", v)],
        "--out",
        str(out),
        *extra,
    ]


def test_an_interrupted_campaign_resumes_on_an_existing_cluster_and_the_sample_replays(tmp_path, one_worker):
    out = tmp_path / "c"
    # Ctrl-C reaches it, whatever the suite inherited
    p = subprocess.Popen(
        _cli_campaign(out, "--workers", "1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=interruptible,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "runs").glob("*.parquet"))) < 2:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    partial = read_results(out).num_rows
    assert f"interrupted: {partial} of {2 * RUNS} runs are in" in err and "the same command resumes" in err
    assert 2 <= partial < 2 * RUNS
    client, cluster = _cluster(1)  # an existing cluster, found by its address
    try:
        r = subprocess.run(
            _cli_campaign(out, "--scheduler", cluster.scheduler_address), capture_output=True, text=True, timeout=300
        )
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


def _no_log_lines(stderr):
    """Nothing from Dask's loggers: a clean run shuts down quietly."""
    return not [line for line in stderr.splitlines() if " - distributed." in line or "WARNING" in line]


def test_a_corrupt_result_file_is_reported_in_one_line_moved_aside_and_flown_again(tmp_path, reference_out, one_worker):
    import shutil

    out = tmp_path / "c"
    shutil.copytree(reference_out, out)
    victim = sorted((out / "runs").glob("*.parquet"))[1]
    lost = pq.read_table(victim).num_rows
    victim.write_bytes(victim.read_bytes()[:100])  # truncated: no footer
    r = subprocess.run(_cli_campaign(out, "--workers", "1"), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    notes = [line for line in r.stderr.splitlines() if str(victim) in line]
    assert len(notes) == 1 and "is unreadable" in notes[0] and "its runs fly again" in notes[0], r.stderr
    assert f"{lost} runs flown" in r.stderr
    assert (out / "runs" / "rejected" / victim.name).stat().st_size == 100  # kept, not lost
    assert _rows(out) == one_worker
    assert _no_log_lines(r.stderr), r.stderr


def test_two_campaigns_at_once_on_one_cluster_each_keep_their_own_results(tmp_path):
    vary = ["inertia.Ixx=*uniform(0.9,1.1)"]
    client, cluster = _cluster(2)
    try:
        procs = {
            seed: subprocess.Popen(
                [
                    *LQIGDG,
                    "campaign",
                    CONFIG,
                    "--scenario",
                    "level",
                    "--runs",
                    "4",
                    "--seed",
                    str(seed),
                    "--vary",
                    vary[0],
                    "--out",
                    str(tmp_path / str(seed)),
                    "--scheduler",
                    cluster.scheduler_address,
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for seed in (0, 1)
        }
        ends = {seed: p.communicate(timeout=300) for seed, p in procs.items()}
    finally:
        client.close()
        cluster.close()
    for seed, p in procs.items():
        assert p.returncode == 0, ends[seed][1]
        campaign = _campaign(4, vary, "level", seed)
        rows = read_results(tmp_path / str(seed)).to_pylist()
        assert len(rows) == 8
        for row in rows:
            values, noise = campaign.sample(row["sample"], DATA)
            assert row["seed"] == seed and row["noise_seed"] == noise, row
            assert row["v:inertia.Ixx"] == values["inertia.Ixx"]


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
