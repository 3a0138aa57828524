"""Failsafes of the firmware, each exercised in lockstep SITL against the nonlinear rig."""

import math
import time

import numpy as np
import pytest

from hil.sim.lockstep import MavlinkSitl, plant_reading
from hil.sim.plant import Plant, PlantOptions


def _texts(sim):
    return [m.text for m in sim.telemetry if m.get_type() == "STATUSTEXT"]


def _fly(sim, plant, seconds, *, heartbeat=True, corrupt=None):
    """Lockstep steps; returns the rotor commands and the flags answered to each."""
    steps = round(seconds / plant.spec.control.Ts)
    out = []
    for k in range(steps):
        if heartbeat and k % 250 == 0:
            sim.gcs_heartbeat()
        t, gy, ac, mg, _ = plant_reading(plant)
        if corrupt is not None:
            gy, ac, mg = corrupt(gy, ac, mg)
        cmd = sim.step(t, gy, ac, mg)
        plant.step(cmd)
        out.append(cmd)
        if k % 25 == 0:
            sim.drain()
    sim.drain()
    return np.array(out)


def _quiet_link(sim):
    sim.link._next_hb = math.inf  # only the heartbeats this test sends, on simulated time


def test_ground_station_loss_levels_then_disarms(default_spec, firmware):
    plant = Plant(default_spec, PlantOptions(seed=2))
    with MavlinkSitl(firmware) as sim:
        _quiet_link(sim)
        sim.gcs_heartbeat()
        sim.arm(True)
        sim.set_attitude(0.0, math.radians(10), 0.0)
        _fly(sim, plant, 4.0)  # heartbeats each simulated second
        assert abs(math.degrees(plant.x[4]) - 10) < 1.5
        _fly(sim, plant, 7.0, heartbeat=False)  # lost at 4 s: level hold from 9 s (FS_GCS_T = 5 s)
        assert "failsafe: ground station lost, level hold" in _texts(sim)
        assert abs(math.degrees(plant.x[4])) < 2.0  # back to level
        cmds = _fly(sim, plant, 5.0, heartbeat=False)  # disarm 5 s later (FS_DISARM_T)
        assert "failsafe: disarmed, rotors idle" in _texts(sim)
        assert np.all(cmds[-10:] == 0.0)


@pytest.mark.parametrize(
    ("clock", "gap", "fires"),
    [
        ("wall", "pause", True),  # a real-time simulator silent for 0.8 s on the wall clock
        ("sim", "pause", False),  # a lockstep simulator paused 0.8 s: the vehicle's time paused with it
        ("sim", "time", True),  # a lockstep simulator whose next sample comes 0.8 s of its time later
    ],
)
def test_sensor_stream_loss_is_judged_on_the_clock_the_vehicle_runs_on(default_spec, firmware, clock, gap, fires):
    plant = Plant(default_spec, PlantOptions(seed=2))
    with MavlinkSitl(firmware, clock=clock) as sim:
        sim.arm(True)
        cmds = _fly(sim, plant, 1.0)
        assert np.all(cmds[-1] > 0.05)
        if gap == "pause":
            time.sleep(0.8)  # longer than FS_SENS_T = 0.5 s
        else:
            t, gy, ac, mg, _ = plant_reading(plant)
            sim.step(t + 800_000, gy, ac, mg)
            plant.t += 0.8
        cmds = _fly(sim, plant, 0.1)
        assert ("failsafe: sensor stream lost" in _texts(sim)) is fires
        assert bool(np.all(cmds == 0.0)) is fires
        assert bool(np.all(cmds > 0.0)) is not fires


def test_bad_samples_are_refused_and_leave_the_estimator_untouched(default_spec, firmware):
    """NaN, Inf, out-of-range and repeated samples between the good ones: every good sample is then
    answered exactly as in a clean run, so the bad ones changed nothing."""

    def run(bad):
        plant = Plant(default_spec, PlantOptions(seed=4))
        with MavlinkSitl(firmware) as sim:
            sim.arm(True)
            sim.set_attitude(0.05, 0.0, 0.0)
            out = []
            for k in range(400):
                args = plant_reading(plant)
                if bad and k % 40 == 7:
                    t = args[0] + 500 * ((k // 40) % 2)  # before the good one, or after it
                    gy_, ac_, mg_ = args[1:4]
                    poison = [
                        (np.array([np.nan, 0, 0]), ac_, mg_),
                        (gy_, np.array([0, np.inf, 0]), mg_),
                        (gy_, ac_, np.array([0, 0, 1e6])),
                        (gy_, ac_ * 1e3, mg_),
                    ]
                    sim.step(t, *poison[(k // 40) % 4])
                if bad and k % 50 == 20:
                    sim.step(*args)  # a good sample sent twice: the repeat does not advance time
                cmd = sim.step(*args)
                out.append(cmd)
                plant.step(cmd)
            sim.drain()
            return np.array(out), _texts(sim), [m for m in sim.telemetry if m.get_type() == "SYS_STATUS"]

    clean, _, _ = run(False)
    dirty, texts, status = run(True)
    np.testing.assert_array_equal(dirty, clean)
    assert "sensor sample refused: not finite or out of range" in texts
    # SYS_STATUS of t = 1 s counts what came before step 250: 7 poisoned and 5 repeated samples
    assert status[-1].errors_count2 == 7 + 5


def test_a_diverging_estimator_is_detected_and_the_rotors_go_idle(default_spec, firmware):
    plant = Plant(default_spec, PlantOptions(seed=5))

    def flipped(gy, ac, mg):  # the accelerometer and magnetometer upside down: innovations far outside the gate
        return gy, -ac, -mg

    with MavlinkSitl(firmware) as sim:
        sim.arm(True)
        _fly(sim, plant, 1.0)
        assert not any("failsafe" in t for t in _texts(sim))  # healthy flight: no false alarm
        cmds = _fly(sim, plant, 1.0, corrupt=flipped)
        assert "failsafe: estimator diverged (innovations gated)" in _texts(sim)
        assert np.all(cmds[-10:] == 0.0)
