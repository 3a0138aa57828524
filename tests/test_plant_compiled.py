"""The compiled plant (numba) against the same source interpreted, friction and the IMU's mounting."""

import json
import math
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from codegen.errors import SpecError
from codegen.spec import parse_spec
from hil.sim.plant import Plant, PlantOptions

from conftest import CONFIGS

ROOT = CONFIGS.parent

FLY_ALL = """
import json, sys
import numpy as np
from codegen.spec import load_spec
from hil.sim.inprocess import build_core, run
from hil.sim.scenarios import build
spec, seconds = load_spec(sys.argv[1]), float(sys.argv[2])
cores, out = {}, {}
for name, sc in build(spec).items():
    for ctl in sc.controllers:
        core = cores.get(ctl) or cores.setdefault(ctl, build_core(spec, "fixed", ctl))
        out[f"{name}/{ctl}"] = run(spec, core, min(sc.duration, seconds), sc.reference, sc.plant, sc.x0).truth.tolist()
json.dump(out, sys.stdout)
"""

#: the compiled and the interpreted plant run the same operations in the same order: they agree to
#: this (rad, rad/s) over every scenario; measured: bit for bit
TOLERANCE = 1e-9

#: each scenario flown this long (s), or whole if shorter: past every kind of event the plant meets
#: (the added masses' steps from 2 s, the square wave's rise at 5 s and its 40° swing at 30 s,
#: the disturbance torque from 20 s); the rest of the longer ones repeats them
SECONDS = 35.0


def _fly_all(jit):
    env = {**os.environ, "NUMBA_DISABLE_JIT": "0" if jit else "1"}
    r = subprocess.run(
        [sys.executable, "-c", FLY_ALL, str(CONFIGS / "default.toml"), str(SECONDS)],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    return {k: np.array(v) for k, v in json.loads(r.stdout).items()}


def test_compiled_plant_matches_the_interpreted_one_over_the_five_scenarios():
    compiled, interpreted = _fly_all(True), _fly_all(False)
    assert set(compiled) == {
        "level/game",
        "square/game",
        "disturbance/game",
        "added_mass/game",
        "lqr_compare/game",
        "lqr_compare/lqr",
    }
    for k, a in compiled.items():
        assert a.shape == interpreted[k].shape
        assert np.max(np.abs(a - interpreted[k])) <= TOLERANCE, k


def _spec(extra="", sensors_extra=""):
    text = (CONFIGS / "default.toml").read_text().replace("gravity = 9.80665", "gravity = 9.80665\n" + sensors_extra)
    return parse_spec(tomllib.loads(text + "\n" + extra), "friction.toml")


def _spin_down(spec, p0, seconds):
    """Roll rate after ``seconds`` with balanced rotors (no moment), noise off."""
    plant = Plant(spec, PlantOptions(noise=False), x0=(p0, 0, 0, 0, 0, 0))
    plant.omega[:] = plant.model.omega_mean
    hover = (plant.model.omega_mean - plant.model.omega_min) / (plant.model.omega_max - plant.model.omega_min)
    for _ in range(round(seconds / plant.Ts)):
        plant.step([hover] * 4)
    return plant.x[0]


def test_viscous_friction_decays_a_spin_exponentially():
    c = 0.002  # N·m·s/rad
    spec = _spec("[friction]\nviscous = [0.002, 0.0, 0.0]\ncoulomb = [0.0, 0.0, 0.0]\n")
    ixx = spec.inertia.Ixx
    assert _spin_down(spec, 0.5, 2.0) == pytest.approx(0.5 * math.exp(-c / ixx * 2.0), rel=1e-6)


def test_coulomb_friction_decelerates_at_a_constant_rate_and_stops():
    c = 0.001  # N·m
    spec = _spec("[friction]\nviscous = [0.0, 0.0, 0.0]\ncoulomb = [0.001, 0.0, 0.0]\ncoulomb_width = 0.001\n")
    ixx = spec.inertia.Ixx
    # far from rest the smoothed sign is 1 to within tanh(100): p falls by c/I per second
    assert _spin_down(spec, 0.5, 1.0) == pytest.approx(0.5 - c / ixx, rel=1e-6)
    assert abs(_spin_down(spec, 0.5, 20.0)) < 0.01  # then it stops and stays (0.5 / (c/I) = 14 s)


def test_the_frictionless_stand_does_not_slow_down():
    assert _spin_down(_spec(), 0.5, 2.0) == pytest.approx(0.5, rel=1e-9)


def test_the_imu_mounting_rotates_every_reading():
    yaw = 0.1
    spec = _spec(sensors_extra=f"misalignment = [0.0, 0.0, {yaw}]")
    x0 = (0.3, -0.2, 0.1, 0.2, -0.1, 0.4)
    mounted = Plant(spec, PlantOptions(noise=False), x0=x0)
    level = Plant(_spec(), PlantOptions(noise=False), x0=x0)
    s = spec.sensors
    c, si = math.cos(yaw), math.sin(yaw)
    turn = np.array([[c, si, 0], [-si, c, 0], [0, 0, 1]])  # body to sensor: Rz(yaw)ᵀ
    got, ref = mounted.sensors(), level.sensors()
    for i, (lsb, bias) in enumerate(
        ((s.gyro.resolution, s.gyro.bias), (s.accel.resolution, s.accel.bias), (s.mag.resolution, s.mag.bias))
    ):
        truth = ref[i] * lsb - bias  # the unrotated reading, within one LSB
        np.testing.assert_allclose(got[i] * lsb - bias, turn @ truth, atol=2 * lsb)
    assert not np.array_equal(got[0], ref[0])


@pytest.mark.parametrize(
    ("extra", "sensors_extra", "message"),
    [
        ("[friction]\nviscous = [-0.1, 0.0, 0.0]\ncoulomb = [0.0, 0.0, 0.0]\n", "", "friction.viscous: must be >= 0"),
        ("[friction]\nviscous = [0.0, 0.0, 0.0]\n", "", "friction.coulomb: missing key"),
        ("[friction]\nviscous = [0, 0, 0]\ncoulomb = [0, 0, 0]\ncoulomb_width = 0\n", "", "coulomb_width: must be > 0"),
        ("[friction]\nviscous = [0, 0, 0]\ncoulomb = [0, 0, 0]\nstiction = 1\n", "", "friction.stiction: unknown key"),
        ("", "misalignment = [0.0, 2.0, 0.0]", "sensors.misalignment: must be within ±π/2"),
        ("", "misalignment = [0.0, 0.0]", "sensors.misalignment: wrong shape"),
    ],
)
def test_bad_friction_and_mounting_are_refused(extra, sensors_extra, message):
    with pytest.raises(SpecError, match=message.replace("[", r"\[")):
        _spec(extra, sensors_extra)


def test_an_interrupt_during_compiled_calls_is_raised_once_they_end(sigint_default):
    """numba loads cached machine code through a ctypes callback, which would drop a KeyboardInterrupt."""
    import os
    import signal

    from hil.sim import kernel

    done = []
    with pytest.raises(KeyboardInterrupt):
        with kernel.interrupts_held():
            os.kill(os.getpid(), signal.SIGINT)  # delivered to this thread before kill returns
            done.append(kernel.step_times(3, 0.002, 2)[-1])
    assert done == [pytest.approx(0.008)]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_process_that_ignores_interrupts_keeps_ignoring_them_in_compiled_calls():
    """Started under ``nohup`` (SIGINT ignored), a SIGINT during the block raises nothing."""
    import os
    import signal

    from hil.sim import kernel

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with kernel.interrupts_held():
            os.kill(os.getpid(), signal.SIGINT)
            t = kernel.step_times(3, 0.002, 2)[-1]
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
    assert t == pytest.approx(0.008)
