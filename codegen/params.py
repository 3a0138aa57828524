"""Parameters a user may tune live over MAVLink, declared once (PX4 style).

The firmware shell's table, its defaults and limits, and the ground station's view of them
are all rendered from :func:`parameters`.
"""

import math
from dataclasses import dataclass

__all__ = ["Param", "parameters"]


@dataclass(frozen=True)
class Param:
    """One live-tunable parameter (MAVLink name at most 16 characters)."""

    name: str
    unit: str
    minimum: float
    maximum: float
    default: float
    description: str


def parameters(spec):
    """The parameter table of a rig."""
    tilt = math.degrees(spec.codegen.tilt_limit)
    rate = 1.0 / spec.control.Ts
    return [
        Param("ATT_LIM_ROLL", "deg", 0.0, tilt, tilt, "largest roll set-point accepted; larger ones are clamped"),
        Param("ATT_LIM_PITCH", "deg", 0.0, tilt, tilt, "largest pitch set-point accepted; larger ones are clamped"),
        Param("SR_ATTITUDE", "Hz", 0.0, rate, 50.0, "ATTITUDE and ATTITUDE_TARGET stream rate (0: off)"),
        Param("SR_IMU", "Hz", 0.0, rate, 50.0, "HIGHRES_IMU stream rate (0: off)"),
        Param("SR_SERVO", "Hz", 0.0, rate, 10.0, "SERVO_OUTPUT_RAW stream rate (0: off)"),
        Param("FS_GCS_T", "s", 0.0, 60.0, 5.0, "ground-station heartbeat lost this long: level hold (0: off)"),
        Param("FS_DISARM_T", "s", 0.0, 60.0, 5.0, "then, still lost this much longer: disarm"),
        Param(
            "FS_SENS_T",
            "s",
            0.05,
            5.0,
            0.5,
            "no valid sensor sample this long (the simulator's clock in lockstep, else the board's): rotors idle",
        ),
        Param(
            "FS_EKF_REJ",
            "1/step",
            0.0,
            9.0,
            1.5,
            "mean innovations rejected per step (0.5 s) above which the "
            "estimator counts as diverged: rotors idle (0: off)",
        ),
        *(
            Param(
                f"CAL_GYRO_{a}",
                "rad/s",
                -0.5,
                0.5,
                0.0,
                f"gyro {a} offset, subtracted before the estimator (set by MAV_CMD_PREFLIGHT_CALIBRATION, gyro)",
            )
            for a in "XYZ"
        ),
        *(
            Param(
                f"CAL_ACC_{a}",
                "m/s^2",
                -2.0,
                2.0,
                0.0,
                f"accelerometer {a} offset, subtracted before the estimator "
                "(set by MAV_CMD_PREFLIGHT_CALIBRATION, level: the rig at rest and level)",
            )
            for a in "XYZ"
        ),
    ]
