"""The attitude estimate's steady offset on the resting SITL rig, before and after a preflight
calibration (gyro and level), in one lockstep run of the POSIX firmware.

Run: ``.venv/bin/python benchmarks/bench_calibration.py [CONFIG]``. Prints the mean estimated
minus true roll, pitch and yaw (degrees) over 4 s of rest, before and after.
"""

import math
import sys
import tempfile

import numpy as np
from pymavlink.dialects.v20 import common as mav

from codegen.spec import load_spec
from hil.build import build_firmware
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import Plant, PlantOptions


def _rest(sim, plant, seconds, measure=True):
    """Fly the disarmed rig at rest; the mean estimate error [roll, pitch, yaw] (rad)."""
    err = []
    for k in range(round(seconds / plant.spec.control.Ts)):
        if k % 250 == 0:
            sim.gcs_heartbeat()
        plant.step(sim.exchange(plant))
        if measure and k % 5 == 4:
            sim.drain()
            a = next(m for m in reversed(sim.telemetry) if m.get_type() == "ATTITUDE")
            e = np.array([a.roll, a.pitch, a.yaw]) - plant.x[3:6]
            err.append((e + math.pi) % (2 * math.pi) - math.pi)
    sim.drain()
    return np.mean(err, axis=0) if err else None


def main(config="configs/default.toml"):
    spec = load_spec(config)
    with tempfile.TemporaryDirectory() as d, MavlinkSitl(build_firmware(spec, d)) as sim:
        plant = Plant(spec, PlantOptions(seed=3))
        _rest(sim, plant, 2.0, measure=False)  # aligned and settled
        before = _rest(sim, plant, 4.0)
        sim.link.mav.command_long_send(1, 1, mav.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 1, 0, 0, 0, 2, 0, 0)
        _rest(sim, plant, 2.5, measure=False)
        acks = [m for m in sim.telemetry if m.get_type() == "COMMAND_ACK" and m.command == 241]
        if not acks or acks[-1].result != mav.MAV_RESULT_ACCEPTED:
            raise SystemExit("bench_calibration: the calibration did not succeed")
        _rest(sim, plant, 2.0, measure=False)
        after = _rest(sim, plant, 4.0)
    print(f"rig {spec.name}: mean estimate - truth at rest (deg), roll pitch yaw")
    print("  before calibration: " + " ".join(f"{math.degrees(v):+.3f}" for v in before))
    print("  after  calibration: " + " ".join(f"{math.degrees(v):+.3f}" for v in after))


if __name__ == "__main__":
    main(*sys.argv[1:])
