"""Flying the identification plan on the SITL firmware and recording it as a lab would: one tlog
per experiment, written by the ground-station library with HIGHRES_IMU and ACTUATOR_OUTPUT_STATUS
streamed at the control rate."""

from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from groundstation import commands

from ..sim.lockstep import MavlinkSitl
from ..sim.plant import PlantOptions
from .plan import DURATION, PLAN, VALIDATION

__all__ = ["IDENTIFICATION_STREAMS", "record_plan"]

IDENTIFICATION_STREAMS = ("HIGHRES_IMU", "ACTUATOR_OUTPUT_STATUS")


def record_plan(
    spec, exe, out_dir, *, seed=1, plant_opts=None, plan=(*PLAN, VALIDATION), duration=DURATION, on_experiment=None
):
    """Fly ``plan`` (the identification plan and its validation flight) on the SITL firmware
    ``exe`` against the nonlinear plant; returns the tlog paths.

    ``plant_opts`` (default: the spec's sensors, noise seeded per experiment) models the rig;
    ``on_experiment(experiment)`` is called before each flight.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    us = round(spec.control.Ts * 1e6)
    paths = []
    for i, e in enumerate(plan):
        if on_experiment is not None:
            on_experiment(e)
        tlog = out / f"exp{e.number}_{e.profile}_{e.axes}.tlog"
        if tlog.exists():
            tlog.unlink()  # this command's own output from an earlier run: replaced whole, never appended
        opts = plant_opts or PlantOptions(seed=seed + i)
        with MavlinkSitl(exe, tlog=tlog) as sim:
            for name in IDENTIFICATION_STREAMS:
                commands.set_message_interval(sim.link, getattr(mav, f"MAVLINK_MSG_ID_{name}"), us)
            sim.run(spec, duration, e.reference(), opts, (0,) * 6)
        paths.append(tlog)
    return paths
