"""The loop that flies (codegen.design.flown) against an independent method: the generated core
(float build) flying the nonlinear rig in-process, a step small enough to leave the rotors in
their range, on five rigs unlike each other. The sensors' biases are zeroed: they leave a steady
offset (docs/sitl.md) that the linear loop does not model."""

import math
import re

import numpy as np
import pytest

from codegen.design import design
from codegen.design.analysis import response_metrics
from codegen.spec import load_spec
from hil.sim.inprocess import build_core, run
from hil.sim.plant import PlantOptions

from conftest import CONFIGS

pytestmark = pytest.mark.xdist_group("flown")

STEP_DEG = 2.0
T_ON = 3.0  #: s of level before the step: the estimator has aligned and settled

#: rig name -> substitutions in configs/default.toml
RIGS = {
    "slow motors": {
        "time_constant = 0.05 ": "time_constant = 0.1 ",
        "omega_max_rpm = 6000.0": "omega_max_rpm = 4500.0",
    },
    "light": {"Ixx = 0.02839": "Ixx = 0.01987", "Iyy = 0.03066": "Iyy = 0.02146", "Izz = 0.0439": "Izz = 0.03073"},
    "heavy": {"Ixx = 0.02839": "Ixx = 0.04259", "Iyy = 0.03066": "Iyy = 0.04599", "Izz = 0.0439": "Izz = 0.06585"},
    "100 Hz": {"Ts = 0.004 ": "Ts = 0.01 "},
    "500 Hz": {"Ts = 0.004 ": "Ts = 0.002 "},
}


def _rig(tmp_path, name):
    text = (CONFIGS / "default.toml").read_text()
    for old, new in RIGS[name].items():
        assert old in text, old
        text = text.replace(old, new)
    text = re.sub(r"(?m)^bias = \[[^\]]*\]", "bias = [0.0, 0.0, 0.0]", text)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return load_spec(path)


def _flown_step(spec, core, i):
    amp = math.radians(STEP_DEG)

    def ref(t):
        return np.array([amp if (t >= T_ON and j == i) else 0.0 for j in range(3)])

    tr = run(spec, core, T_ON + 8.0, ref, PlantOptions(seed=1, noise=False), (0, 0, 0, 0, 0, 0))
    k0 = int(np.searchsorted(tr.t, T_ON - 1e-9))
    return response_metrics(tr.truth[k0:, 3 + i] / amp, spec.control.Ts)


@pytest.mark.parametrize("name", RIGS)
def test_the_printed_step_of_the_loop_that_flies_is_the_generated_cores_on_the_rig(tmp_path, name):
    spec = _rig(tmp_path, name)
    d = design(spec)
    core = build_core(spec, "float", "game", directory=tmp_path / "core")
    for i, ch in enumerate(("roll", "pitch")):
        flown = _flown_step(spec, core, i)
        lqg = d.flown[ch]["lqg"]["step"]
        assert abs(flown["overshoot_pct"] - lqg["overshoot_pct"]) < 1.0, (ch, flown, lqg)
        assert flown["settling_time_2pct"] == pytest.approx(lqg["settling_time_2pct"], rel=0.05), (ch, flown, lqg)


def test_the_rotor_lag_moves_the_printed_margins_and_step_where_the_design_model_cannot(tmp_path):
    """The design model of the default rig and of the slow-motor rig are the same (the paper's
    model has no lag); the loop that flies is not: a slower rotor costs phase and adds overshoot."""
    fast, slow = design(load_spec(CONFIGS / "default.toml")), design(_rig(tmp_path, "slow motors"))
    for ch in ("roll", "pitch", "yaw"):
        assert fast.channels[ch].analysis["step"] == slow.channels[ch].analysis["step"]
        f, s = fast.flown[ch]["lqg"], slow.flown[ch]["lqg"]
        assert s["margins"]["phase_margin_deg"] < f["margins"]["phase_margin_deg"] - 10.0
        assert s["step"]["overshoot_pct"] > f["step"]["overshoot_pct"] + 8.0
        # the lag costs phase against the design model's margin, which has none
        assert f["margins"]["phase_margin_deg"] < fast.channels[ch].analysis["margins"]["phase_margin_deg"] - 20.0


def _lqigdg(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "codegen.cli", *args], capture_output=True, text=True, timeout=300)


def test_the_design_warns_before_building_what_will_fail_and_names_the_weights_that_pass(tmp_path):
    """The slow-motor rig: the paper's model predicts 19 % overshoot, the loop that flies 28 %, and
    the square flown with those gains overshoots 32.6 % (criterion 30 %). The design says so, names
    the integral weights predicted to pass, ``--strict`` refuses, and with the weights it named
    the square passes."""
    from hil.sim.scenarios import build, evaluate, metrics

    slow = _rig(tmp_path, "slow motors")
    text = (CONFIGS / "default.toml").read_text()
    for old, new in RIGS["slow motors"].items():
        text = text.replace(old, new)
    (tmp_path / "slow.toml").write_text(text)  # with the default rig's sensor biases, as the issue flew it
    r = _lqigdg("design", str(tmp_path / "slow.toml"))
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if line.startswith("lqigdg: warning: square:")]
    assert len(warnings) == 2 and "roll overshoot predicted 28.2 %" in warnings[0], r.stderr
    named = dict(re.findall(r"\[control\.(\w+)\] Q = \[([^\]]+)\]", r.stderr))
    assert set(named) == {"roll", "pitch"}
    strict = _lqigdg("design", str(tmp_path / "slow.toml"), "--strict")
    assert strict.returncode == 2 and len(strict.stderr.splitlines()) == 1 and "--strict: square: roll" in strict.stderr
    gen = _lqigdg("generate", str(tmp_path / "slow.toml"), "-o", str(tmp_path / "out"), "--strict")
    assert gen.returncode == 2 and not (tmp_path / "out").exists()  # nothing written
    tuned = text
    for ch, q in named.items():
        tuned = re.sub(rf"(\[control\.{ch}\][^\n]*\n)Q = \[[^\]]*\]", rf"\g<1>Q = [{q}]", tuned)
    assert tuned.count("Q = [0.05, 2.0, 8.0]") == 1  # yaw keeps its weights
    (tmp_path / "tuned.toml").write_text(tuned)
    assert _lqigdg("design", str(tmp_path / "tuned.toml"), "--strict").returncode == 0
    # the square, flown: the spec's weights fail it, the named ones pass it
    for path, fails in ((tmp_path / "slow.toml", True), (tmp_path / "tuned.toml", False)):
        spec = load_spec(path)
        sc = build(spec)["square"]
        tr = run(spec, build_core(spec, directory=tmp_path / path.stem), sc.duration, sc.reference, sc.plant, sc.x0)
        failures = evaluate(sc, {"game": metrics(sc, tr, spec.control.Ts)})
        assert bool(failures) == fails, failures
    assert slow.control.weights["roll"].Q[2, 2] == 8.0


def test_a_rig_the_prediction_passes_builds_without_a_word():
    r = _lqigdg("design", str(CONFIGS / "default.toml"), "--strict")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


@pytest.mark.parametrize("name", ["default", *RIGS])
def test_the_flown_scenarios_are_within_the_stated_bands_of_the_prediction(tmp_path, name):
    """Every scenario as the SITL flies it (large steps and tilts, the sensors' biases, added_mass's
    masses): every criterion the design predicts within its band of
    :data:`codegen.design.predict.TOLERANCE`. The bands are what these six rigs gave; a rig
    beyond them fails here."""
    from hil.sim.runs import _predictions
    from hil.sim.scenarios import build, checks, metrics

    text = (CONFIGS / "default.toml").read_text()
    for old, new in RIGS.get(name, {}).items():
        text = text.replace(old, new)
    (tmp_path / "rig.toml").write_text(text)
    spec = load_spec(tmp_path / "rig.toml")
    predicted = _predictions(spec)
    cores = {ctl: build_core(spec, controller=ctl, directory=tmp_path / ctl) for ctl in ("game", "lqr")}
    for sc in (build(spec)[n] for n in ("square", "level", "disturbance", "lqr_compare", "added_mass")):
        res = {}
        for ctl in sc.controllers:
            tr = run(spec, cores[ctl], sc.duration, sc.reference, sc.plant, sc.x0)
            res[ctl] = metrics(sc, tr, spec.control.Ts)
        ks = [k for k in checks(sc, res, predicted) if k.predicted is not None]
        assert ks and all(k.agrees for k in ks), [(k.what, k.value, k.predicted) for k in ks if not k.agrees]


def test_a_slow_loop_is_warned_of_the_level_criterion_it_may_miss(tmp_path):
    """Gentle weights: the loop that flies takes 2.1 s to bring yaw within 1.5° of level, and the
    flights ran up to 55 % longer than predicted, against the 3 s allowed: a warning names it."""
    text = (CONFIGS / "default.toml").read_text().replace("Q = [0.05, 2.0, 8.0]", "Q = [0.02, 0.5, 1.0]")
    (tmp_path / "gentle.toml").write_text(text)
    r = _lqigdg("design", str(tmp_path / "gentle.toml"))
    assert r.returncode == 0 and "lqigdg: warning: level: yaw time to level predicted 2.09 s" in r.stderr, r.stderr
    assert _lqigdg("design", str(tmp_path / "gentle.toml"), "--strict").returncode == 2
