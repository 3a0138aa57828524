"""The paper's scenarios by name and their pass criteria: plain data, read by the command line
without loading the simulator, by the design (which predicts the criteria it can) and by the
SITL (which measures them)."""

__all__ = [
    "ADDED_MASS_KG",
    "ARM_FORCE",
    "CRITERIA",
    "DISTURBANCE_AXES",
    "LEVEL_START_DEG",
    "SCENARIOS",
    "SQUARE_AXES",
    "level_band",
]

SCENARIOS = ("level", "square", "disturbance", "added_mass", "lqr_compare")

SQUARE_AXES = ("roll", "pitch")  #: the axes the square scenario steps
LEVEL_START_DEG = (10.0, -10.0, 20.0)  #: the level scenario's initial roll, pitch, yaw
ARM_FORCE = 0.5  #: N at the rotor arm: the disturbance scenarios' torque is this times d_cg
DISTURBANCE_AXES = ("roll", "pitch")  #: the axes the disturbance torque acts on, at once
#: added_mass's masses, kg: each split in two at ±d_cg on the axis it names, so that it adds
#: inertia to that axis (and to yaw) without a net gravity torque
ADDED_MASS_KG = {"roll": 0.05, "pitch": 0.1}

#: pass criteria (angles in degrees, times in s)
CRITERIA = {
    "level": {"converge_within": 3.0, "band": 1.0, "yaw_band": 1.5},
    "square": {"settling_max": 5.0, "overshoot_max_pct": 30.0, "ss_error_max": 0.5, "band_frac": 0.02, "band_deg": 0.5},
    "disturbance": {"peak_max": 5.0, "recovery_max": 5.0, "ss_error_max": 0.5, "band": 0.5},
    "added_mass": {
        "settling_max": 5.0,
        "ss_error_max": 0.5,
        "yaw_ss_error_max": 1.5,
        "band_frac": 0.05,
        "band_deg": 1.0,
    },
    "lqr_compare": {"game_peak_not_worse": True},
}


def level_band(axis):
    """The level scenario's band of ``axis``, degrees: yaw's own, or roll's and pitch's."""
    c = CRITERIA["level"]
    return c["yaw_band"] if axis == "yaw" else c["band"]
