"""Plant simulator and the closed loop of the generated core against it."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.sim import kernel
from hil.sim.inprocess import build_core, run
from hil.sim.plant import AddedMass, Disturbance, Plant, PlantOptions, plant_model
from hil.sim.scenarios import CRITERIA, build, evaluate, metrics

from conftest import CONFIGS, ROOT

pytestmark = pytest.mark.xdist_group("sitl")  # its module fixtures are built once, on one worker

DEG = math.pi / 180
CHANGE = Path(__file__).parent / "change_indication" / "level.csv"


def test_plant_dynamics_are_euler_equations_of_the_rig(default_spec):
    """The plant's derivative against the rigid body written here from the spec's inertias and
    rotor constants (Euler's equations with the rotors' gyroscopic term, eqs (2) and (8)-(10) with
    the paper's typos corrected, and the ZYX kinematics), at random states and rotor speeds."""
    i, rt = default_spec.inertia, default_spec.rotor
    plant = Plant(default_spec, PlantOptions(noise=False))
    rng = np.random.default_rng(3)
    for _ in range(50):
        p, q, r, phi, th, psi = np.concatenate([rng.uniform(-2, 2, 3), rng.uniform(-0.6, 0.6, 3)])
        om = rng.uniform(rt.omega_min, rt.omega_max, 4)
        sq = om**2
        u = (rt.b * rt.d_cg * (sq[1] - sq[3]), rt.b * rt.d_cg * (sq[0] - sq[2]), rt.d * (sq[0] - sq[1] + sq[2] - sq[3]))
        wr = -om[0] + om[1] - om[2] + om[3]
        want = [
            ((i.Iyy - i.Izz) * q * r + i.Irotor * q * wr + u[0]) / i.Ixx,
            ((i.Izz - i.Ixx) * p * r - i.Irotor * p * wr + u[1]) / i.Iyy,
            ((i.Ixx - i.Iyy) * p * q + u[2]) / i.Izz,
            p + (q * math.sin(phi) + r * math.cos(phi)) * math.tan(th),
            q * math.cos(phi) - r * math.sin(phi),
            (q * math.sin(phi) + r * math.cos(phi)) / math.cos(th),
        ]
        got = np.empty(10)
        kernel.derivative(np.array([p, q, r, phi, th, psi, *om]), om, plant.dynamics, np.zeros(3), got)
        np.testing.assert_allclose(got[:6], want, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got[6:], 0.0, atol=1e-12)  # commanded = actual speeds: no lag


def _gravity_torque(spec, mass, angles):
    """The moment (N·m) the plant's derivative attributes to one added mass at rest at ``angles``."""
    plant = Plant(spec, PlantOptions(added_masses=(mass,), noise=False))
    y = np.array([0, 0, 0, *angles, *[plant.model.omega_mean] * 4], dtype=float)
    out = np.empty(10)
    kernel.derivative(y, y[6:], plant.dynamics._replace(g=9.81), np.zeros(3), out)
    return out[:3] / plant.model.kappa


def test_added_mass_inertia_and_gravity_torque_closed_forms(default_spec):
    am = AddedMass(0.1, (0.0, 0.2, 0.05))
    np.testing.assert_allclose(am.inertia(), 0.1 * np.array([0.2**2 + 0.05**2, 0.05**2, 0.2**2]))
    # level: weight m g down (+z body); torque p x F = (0.2, 0.05 offsets): [y*Fz, -x*Fz, 0]
    np.testing.assert_allclose(_gravity_torque(default_spec, am, (0, 0, 0)), [0.2 * 0.1 * 9.81, 0.0, 0.0], atol=1e-12)
    # a mass ahead of the pivot pitches the nose down, by x times the weight's body-z part: τ_y = -x m g cos θ
    ahead = AddedMass(0.1, (0.2, 0.0, 0.0))
    th = 0.3
    want = [0, -0.2 * 0.1 * 9.81 * math.cos(th), 0]
    np.testing.assert_allclose(_gravity_torque(default_spec, ahead, (0, th, 0)), want, atol=1e-12)
    # a mass below the pivot restores a roll: torque opposes φ
    below = AddedMass(0.1, (0.0, 0.0, 0.1))
    assert _gravity_torque(default_spec, below, (0.2, 0, 0))[0] < 0


def test_added_mass_slows_the_axis(default_spec):
    m0 = plant_model(default_spec)
    m1 = plant_model(default_spec, PlantOptions(added_masses=(AddedMass(0.05, (0, 0.2, 0)),)))
    i = default_spec.inertia
    assert m1.kappa[0] == pytest.approx(1 / (i.Ixx + 0.05 * 0.2**2))
    assert m1.kappa[0] < m0.kappa[0]


def test_rotor_first_order_response(default_spec):
    p = Plant(default_spec, PlantOptions(noise=False))
    m = p.model
    n = round(m.time_constant / p.Ts)
    for _ in range(n):
        p.step([1.0, 1.0, 1.0, 1.0])
    expected = m.omega_max - (m.omega_max - m.omega_min) * math.exp(-n * p.Ts / m.time_constant)
    np.testing.assert_allclose(p.omega, expected, rtol=1e-6)


def test_disturbance_acts_only_in_its_window(default_spec):
    d = Disturbance((0.1, 0, 0), 0.1, 0.2)
    p = Plant(default_spec, PlantOptions(disturbances=(d,), noise=False))
    assert p.disturbance(0.05)[0] == 0 and p.disturbance(0.15)[0] == 0.1 and p.disturbance(0.2)[0] == 0
    np.testing.assert_array_equal(p.disturbances(np.array([0.05, 0.15, 0.2]))[:, 0], [0.0, 0.1, 0.0])
    hover = (p.model.omega_mean - p.model.omega_min) / (p.model.omega_max - p.model.omega_min)
    p.omega[:] = p.model.omega_mean
    for _ in range(100):  # 0.4 s
        p.step([hover] * 4)
    # impulse 0.1 N·m over 0.1 s into Ixx: p = 0.01/Ixx
    assert p.x[0] == pytest.approx(0.1 * 0.1 / default_spec.inertia.Ixx, rel=1e-3)


def test_sensors_are_quantised_and_clipped(default_spec):
    p = Plant(default_spec, PlantOptions(noise=False), x0=(50.0, 0, 0, 0, 0, 0))  # beyond the gyro range
    gy, ac, _, _ = p.sensors()
    s = default_spec.sensors
    assert gy[0] == min(round(s.gyro.range / s.gyro.resolution), 32767)  # clipped to the range, then int16
    assert ac[2] == round((-s.gravity + s.accel.bias[2]) / s.accel.resolution)


def test_runs_are_deterministic(default_spec):
    core = build_core(default_spec)
    sc = build(default_spec)["level"]
    a = run(default_spec, core, 2.0, sc.reference, sc.plant, sc.x0)
    b = run(default_spec, core, 2.0, sc.reference, sc.plant, sc.x0)
    np.testing.assert_array_equal(a.truth, b.truth)
    np.testing.assert_array_equal(a.rotor, b.rotor)


def test_a_core_built_or_shipped_to_a_worker_leaves_no_directory_behind(default_spec, tmp_path, monkeypatch):
    """``build_core`` without a directory, and a campaign worker loading the core it was shipped,
    each remove their temporary directory once the library is loaded; both libraries still fly,
    and fly the same."""
    import tempfile

    from hil.campaign import flight

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    built = build_core(default_spec)
    image = flight.CoreImage.build(default_spec, "fixed", "game")
    monkeypatch.delitem(flight._LOADED, image.key, raising=False)
    shipped = image.load()
    assert list(tmp_path.iterdir()) == []
    assert built.directory is None and shipped.directory is None
    sc = build(default_spec)["level"]
    a, b = (run(default_spec, c, 1.0, sc.reference, sc.plant, sc.x0) for c in (built, shipped))
    assert np.ptp(a.rotor) > 0
    np.testing.assert_array_equal(a.rotor, b.rotor)


@pytest.fixture(scope="module")
def cores(tmp_path_factory):
    from codegen.spec import load_spec

    spec = load_spec(CONFIGS / "default.toml")
    return spec, {(n, c): build_core(spec, n, c) for n, c in (("fixed", "game"), ("float", "game"), ("fixed", "lqr"))}


@pytest.mark.parametrize("name", ["level", "disturbance"])
def test_scenario_passes_its_criteria(cores, name):
    spec, built = cores
    sc = build(spec)[name]
    tr = run(spec, built[("fixed", "game")], sc.duration, sc.reference, sc.plant, sc.x0)
    m = metrics(sc, tr, spec.control.Ts)
    assert evaluate(sc, {"game": m}) == []
    if name == "level":  # the paper's headline: every attitude within 1° of level in under 3 s
        assert all(m["axes"][ax]["converge_time"] < CRITERIA["level"]["converge_within"] for ax in ("roll", "pitch"))
        # and the times the README and docs/sitl.md print are these
        for doc in (ROOT / "README.md", ROOT / "docs" / "sitl.md"):
            quoted = re.findall(r"(\d+\.\d+) s \((roll|pitch|yaw)\)", doc.read_text())
            assert len(quoted) >= 3, doc
            for value, ax in quoted[:3]:
                assert float(value) == pytest.approx(m["axes"][ax]["converge_time"], abs=0.006), (doc.name, ax)


def test_game_rejects_the_disturbance_better_than_lqr(cores):
    spec, built = cores
    sc = build(spec)["disturbance"]
    peaks = {}
    for ctl in ("game", "lqr"):
        tr = run(spec, built[("fixed", ctl)], 30.0, sc.reference, sc.plant, sc.x0)
        peaks[ctl] = metrics(sc, tr, spec.control.Ts)["axes"]["pitch"]["dist_peak"]
    assert peaks["game"] < peaks["lqr"], peaks


def test_fixed_and_float_builds_fly_the_same(cores):
    """Same plant, same seed: true attitude trajectories agree within 0.05° RMS."""
    spec, built = cores
    sc = build(spec)["level"]
    a = run(spec, built[("fixed", "game")], sc.duration, sc.reference, sc.plant, sc.x0)
    b = run(spec, built[("float", "game")], sc.duration, sc.reference, sc.plant, sc.x0)
    rms = np.rad2deg(np.sqrt(np.mean((a.truth[:, 3:6] - b.truth[:, 3:6]) ** 2, axis=0)))
    assert np.all(rms < 0.05), rms


def _change_indication(tr):
    rows = ["t,roll,pitch,yaw,roll_est,pitch_est,yaw_est,rotor1,rotor2,rotor3,rotor4"]
    for i in range(0, len(tr.t), 25):  # 10 Hz
        vals = [tr.t[i], *np.rad2deg(tr.truth[i, 3:6]), *np.rad2deg(tr.estimate[i, 3:6]), *tr.rotor[i]]
        rows.append(",".join(f"{v:.5f}" for v in vals))
    return "\n".join(rows) + "\n"


def test_change_indication_csv(cores):
    """PX4-style change indication: a deterministic run's states and commands, checked in.

    A change in behaviour shows up as a reviewable diff; update with LQIGDG_UPDATE_GOLDEN=1.
    """
    spec, built = cores
    sc = build(spec)["level"]
    text = _change_indication(run(spec, built[("fixed", "game")], sc.duration, sc.reference, sc.plant, sc.x0))
    if os.environ.get("LQIGDG_UPDATE_GOLDEN") == "1":
        CHANGE.write_text(text)
    import difflib

    want = CHANGE.read_text()
    assert text == want, "".join(list(difflib.unified_diff(want.splitlines(True), text.splitlines(True)))[:60])


def test_sitl_cli_reports_and_exits_nonzero_on_failure(tmp_path):
    cmd = [sys.executable, "-m", "codegen.cli", "sitl"]
    ok = subprocess.run(
        [*cmd, str(CONFIGS / "default.toml"), "--scenario", "level", "--out", str(tmp_path / "ok")],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "ok" / "index.html").exists() and (tmp_path / "ok" / "level.png").stat().st_size > 10000
    slow = (CONFIGS / "default.toml").read_text().replace("Q = [0.05, 2.0, 8.0]", "Q = [0.01, 0.02, 0.001]")
    cfg = tmp_path / "slow.toml"
    cfg.write_text(slow)
    bad = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "sitl", str(cfg), "--scenario", "level", "--out", str(tmp_path / "bad")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 1
    assert "level        FAIL" in bad.stderr and "not within" in bad.stderr


def test_identified_rig_with_default_weights_holds_level():
    """The paper's identified plant (weak yaw: γ2 = 1.3e-6) under a feasible design."""
    text = (CONFIGS / "paper_identified.toml").read_text()
    d = (CONFIGS / "default.toml").read_text()
    text = text[: text.index("[control]")] + d[d.index("[control]") :]
    import tomllib

    from codegen.spec import parse_spec

    spec = parse_spec(tomllib.loads(text), "pif.toml")
    core = build_core(spec)
    sc = build(spec)["level"]
    tr = run(spec, core, 6.0, sc.reference, sc.plant, (0, 0, 0, 5 * DEG, -5 * DEG, 0))
    assert np.all(np.abs(np.rad2deg(tr.truth[-250:, 3:5])) < 1.0)


def test_default_step_size_is_converged(default_spec):
    """h <= 2 ms (2 RK4 steps per 4 ms period) matches 8x finer integration to 1e-6 rad."""
    runs = []
    for sub in (None, 16):
        p = Plant(default_spec, PlantOptions(noise=False, substeps=sub), x0=(0.5, -0.3, 0.2, 0.1, -0.1, 0.3))
        for k in range(500):
            p.step([0.3 + 0.1 * math.sin(0.02 * k), 0.35, 0.3, 0.32])
        runs.append(p.x.copy())
    assert np.abs(runs[0] - runs[1]).max() < 1e-6


def test_builds_are_cached_in_one_place_and_nothing_is_left_in_tmp(tmp_path):
    """Two runs of the same spec build once, into $LQIGDG_CACHE; a run where no cache can be made
    builds in a temporary directory. None of them leaves a directory in the system's temporary
    directory."""
    env = {**os.environ, "LQIGDG_CACHE": str(tmp_path / "cache"), "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    (tmp_path / "file").write_text("")
    for k in range(3):
        if k == 2:
            env["LQIGDG_CACHE"] = str(tmp_path / "file" / "cache")  # not a directory: nothing to write to
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "sitl",
                str(CONFIGS / "default.toml"),
                "--scenario",
                "level",
                "--out",
                str(tmp_path / f"report{k}"),
            ],
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
        )
        assert r.returncode == 0, r.stderr
        assert "1 passed, 0 failed" in r.stdout
        assert len(list((tmp_path / "cache" / "firmware").iterdir())) == 1
        assert len(list((tmp_path / "cache" / "mavlink").iterdir())) == 1
    assert list((tmp_path / "tmp").iterdir()) == []


def test_the_host_core_is_built_once_into_the_cache_and_without_one_where_none_can_be_made(
    default_spec, tmp_path, monkeypatch
):
    """``build_core`` builds the host library once per spec, numeric and controller into
    $LQIGDG_CACHE, and loads it from there with no compiler; a copy goes where a directory is
    asked for. Where no cache can be made it builds in a temporary directory it removes. Every
    one of them flies the same."""
    import tempfile

    from hil.build.cache import core_library
    from hil.build.corelib import CORE_LIBRARY

    monkeypatch.setenv("LQIGDG_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    first = build_core(default_spec)
    builds = tmp_path / "cache" / "firmware"
    assert [d.name for d in builds.iterdir()] == [core_library(default_spec).name]
    path = os.environ["PATH"]
    monkeypatch.setenv("PATH", str(tmp_path / "tmp"))  # no compiler from here on: the cache's build is loaded
    again = build_core(default_spec)
    kept = build_core(default_spec, directory=tmp_path / "kept")
    assert (tmp_path / "kept" / CORE_LIBRARY).is_file() and (tmp_path / "kept" / "core" / "lqg_ekf.c").is_file()
    assert kept.directory == tmp_path / "kept" and first.directory is None and again.directory is None
    with pytest.raises(FileNotFoundError):  # another controller is another build
        build_core(default_spec, controller="lqr")
    monkeypatch.setenv("PATH", path)
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("LQIGDG_CACHE", str(tmp_path / "file" / "cache"))  # not a directory: nothing to write to
    assert core_library(default_spec) is None
    uncached = build_core(default_spec)
    assert list((tmp_path / "tmp").iterdir()) == [] and uncached.directory is None
    sc = build(default_spec)["level"]
    a, b, c, d = (
        run(default_spec, core, 1.0, sc.reference, sc.plant, sc.x0) for core in (first, again, kept, uncached)
    )
    assert np.ptp(a.rotor) > 0
    for other in (b, c, d):
        np.testing.assert_array_equal(a.rotor, other.rotor)
        np.testing.assert_array_equal(a.estimate, other.estimate)


def test_the_mavlink_headers_are_generated_once_and_in_place_where_no_cache_can_be_written(tmp_path, monkeypatch):
    from hil.build.cache import mavlink_cache
    from hil.build.firmware import mavlink_headers

    monkeypatch.setenv("LQIGDG_CACHE", str(tmp_path / "cache"))
    a, b = mavlink_headers(tmp_path / "a"), mavlink_headers(tmp_path / "b")
    shared = mavlink_cache()
    assert [d.name for d in (tmp_path / "cache" / "mavlink").iterdir()] == [shared.name]
    header = Path("common") / "mavlink_msg_hil_sensor.h"
    assert (a / header).read_bytes() == (b / header).read_bytes() == (shared / header).read_bytes()
    assert (a / header).stat().st_ino == (shared / header).stat().st_ino  # linked, not generated again
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("LQIGDG_CACHE", str(tmp_path / "file" / "cache"))  # not a directory: nothing to write to
    assert mavlink_cache() is None
    c = mavlink_headers(tmp_path / "c")
    assert (c / header).read_bytes() == (shared / header).read_bytes()
    assert (c / header).stat().st_ino != (shared / header).stat().st_ino


def test_the_report_opens_each_scenario_with_its_criteria_measured(tmp_path, default_spec):
    """Each criterion is a row (limit, measured value, verdict) that agrees with the metrics; a
    scenario flown by both controllers shows their plots side by side."""
    import html
    import re

    from hil.sim.runs import FOLD_ROWS, run_scenarios, write_report
    from hil.sim.scenarios import checks

    res = run_scenarios(default_spec, ("level", "square", "lqr_compare"), transport="inprocess")
    page = write_report(default_spec, res, tmp_path).read_text()
    folds = 0
    for name, r in res.items():
        ks = checks(r["scenario"], r["metrics"])
        assert ks and [k.failure for k in ks if not k.passed] == r["failures"]
        section = page.split(f"<h2>{name} ")[1].split("<h2>")[0]
        for k in ks:
            cells = r"<td>≤ ([^ ]+) [^<]*</td><td>([^ ]+) [^<]*</td><td[^>]*>(.*?)</td></tr>"
            row = re.search(re.escape(f"<tr><td>{html.escape(k.what)}</td>") + cells, section)
            assert row, k.what
            assert float(row.group(1)) == pytest.approx(k.limit, rel=1e-3)
            assert float(row.group(2)) == pytest.approx(k.value, rel=1e-3, abs=1e-9)
            assert ("pass" in row.group(3)) == k.passed
        folded = re.search(r"<details( open)?><summary>(\d+) criteria", section)
        assert bool(folded) == (len(ks) > FOLD_ROWS)  # a long table folds, and opens when one failed
        assert not folded or (folded.group(1) is not None) == bool(r["failures"])
        folds += bool(folded)
    assert folds  # square's table (five criteria on two axes) is long
    # the square's step criteria carry the design's prediction, which these flights agree with
    from codegen.design import design
    from hil.sim.runs import _check_table

    flown = design(default_spec).flown
    square = page.split("<h2>square ")[1].split("<h2>")[0]
    pred = flown["roll"]["lqg"]["step"]["overshoot_pct"]
    assert square.count(f"<td>{pred:.4g} %</td>") == 4  # the four roll steps
    assert "beyond the prediction's band" not in square
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary["square"]["predicted"]["all_agree"] and len(summary["square"]["predicted"]["criteria"]) == 16
    assert summary["level"]["predicted"]["all_agree"] and len(summary["level"]["predicted"]["criteria"]) == 3
    assert summary["lqr_compare"]["predicted"]["all_agree"]  # every criterion of these scenarios is predicted
    off = {"square": {ax: {**flown[ax]["lqg"]["step"], "overshoot_pct": 60.0} for ax in flown}}  # far from the flight
    flagged = _check_table(res["square"], off)
    assert flagged.count("<b style='color:#d62728'>beyond the prediction's band</b>") == 8  # each overshoot row
    assert "8 beyond the prediction's band" in flagged and flagged.startswith("<details open>")
    # it opens with the verdict, the rig and its hash, and the weights the design used
    passed = sum(not r["failures"] for r in res.values())
    assert re.search(rf"<h1>SITL report: {passed} of 3 passed(; failed: [^<]+)?</h1>", page), page[:300]
    assert f"rig {default_spec.name}, spec sha256 {default_spec.hash}" in page
    for ax, w in default_spec.control.weights.items():
        assert f"<tr><td>{ax}</td><td>{w.q_layout}</td>" in page and f"<td>{w.Rd:g}</td></tr>" in page
    lqr = page.split("<h2>lqr_compare ")[1]
    assert "<img src='lqr_compare.png'" in lqr and "<img src='lqr_compare-lqr.png'" in lqr
    assert (tmp_path / "lqr_compare-lqr.png").stat().st_size > 10000
    assert html.escape("pitch: game's peak deviation, at most LQR's") in lqr


class _Hover:
    """A driver that answers every reading with the same rotor commands."""

    def step(self, *reading):
        return np.full(4, 0.5)


def _fast_flight(spec, seconds):
    """``fly_realtime`` on a clock that its own sleeps advance: an hour's pacing at once."""
    import tracemalloc

    from hil.sim.lockstep import fly_realtime

    now = [0.0]

    def sleep(dt):
        now[0] += dt

    tracemalloc.start()
    rows, worst = fly_realtime(
        _Hover(), spec, seconds, PlantOptions(seed=1), history=1.0, clock=lambda: now[0], sleep=sleep
    )
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return rows, worst, peak


def test_a_long_real_time_flight_keeps_one_second_of_rows_and_constant_memory(default_spec):
    """``sitl --live`` and ``hil --port`` keep the last second: memory does not grow with the flight."""
    short = _fast_flight(default_spec, 20.0)
    long = _fast_flight(default_spec, 120.0)
    per_second = round(1 / default_spec.control.Ts)
    for rows, worst, _ in (short, long):
        assert rows.shape == (per_second, 4) and worst == 0.0
    t = long[0][:, 0]
    assert t[-1] == pytest.approx(120.0) and t[0] == pytest.approx(120.0 - 1 + default_spec.control.Ts)
    # 100 s more of the flight: 25 000 rows of four floats kept would be 2.8 MB as lists
    assert long[2] - short[2] < 200_000, (short[2], long[2])


def test_the_verdict_names_each_failed_scenario():
    from hil.sim.runs import verdict_line as verdict

    ok, bad = {"failures": []}, {"failures": ["roll overshoot 33 % > 30 %"]}
    assert verdict({"level": ok, "square": ok}) == "2 of 2 passed"
    assert verdict({"level": ok, "square": bad, "added_mass": {"failures": ["a", "b"]}}) == (
        "1 of 3 passed; failed: square (1 criterion), added_mass (2 criteria)"
    )


def test_the_steady_state_estimator_flies_all_five_scenarios_on_the_default_rig(tmp_path):
    """The constant-gain filter the Cortex-M0 needs: with its bias learnt within 2 s it meets every
    criterion (learnt in 10 s, it failed level's yaw, square's settling and added_mass's errors)."""
    from codegen.spec import load_spec
    from hil.sim.runs import run_scenarios

    from conftest import variant_text

    (tmp_path / "ss.toml").write_text(variant_text("steady_state", "magnetometer"))
    spec = load_spec(tmp_path / "ss.toml")
    res = run_scenarios(spec, transport="inprocess")
    assert {n: r["failures"] for n, r in res.items() if r["failures"]} == {}
    assert len(res) == 5


def test_a_long_runs_plot_draws_every_lines_extremes_with_fewer_samples_than_pixels():
    """The report's plot of a 105 s run at 250 Hz (the square wave's): each line reduced to its
    extremes over more buckets than the figure has pixel columns, its maximum and minimum and a
    one-sample spike still drawn within its pixel column, and the run's first and last instants too."""
    from hil.sim.inprocess import Trace
    from hil.sim.runs import PLOT_BUCKETS, PLOT_DPI, PLOT_SIZE, drawn_lines

    n = 26250
    rng = np.random.default_rng(40)
    tr = Trace(
        t=np.arange(n) * 0.004,
        truth=rng.normal(0, 0.1, (n, 6)),
        estimate=rng.normal(0, 0.1, (n, 9)),
        reference=np.zeros((n, 3)),
        rotor=0.3 + rng.normal(0, 0.01, (n, 4)),
        u=rng.normal(0, 0.01, (n, 3)),
        integ=np.cumsum(rng.normal(0, 1e-4, (n, 3)), axis=0),
        disturbance=np.zeros((n, 3)),
    )
    tr.rotor[12345, 2] = 0.95  # one period's spike
    t, lines = drawn_lines(tr)
    assert PLOT_BUCKETS > PLOT_SIZE[0] * PLOT_DPI  # more buckets than the whole figure's pixel columns
    assert len(t) <= 2 * PLOT_BUCKETS < n and t[0] == tr.t[0] and t[-1] == tr.t[-1]
    rotor, bucket = lines[4], tr.t[-1] / PLOT_BUCKETS  # a bucket's span, under a pixel column's
    assert bucket < tr.t[-1] / (PLOT_SIZE[0] * PLOT_DPI)
    assert rotor.max() == 0.95 and abs(t[np.argmax(rotor[:, 2])] - tr.t[12345]) <= bucket  # drawn in its column
    for drawn, full in zip(lines[4:], (tr.rotor, tr.integ, tr.u), strict=True):
        assert np.array_equal(drawn.max(axis=0), full.max(axis=0))
        assert np.array_equal(drawn.min(axis=0), full.min(axis=0))
