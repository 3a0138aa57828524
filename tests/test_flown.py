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
