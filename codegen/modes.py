"""The vehicle's flight modes and their HEARTBEAT encoding, declared once.

The firmware's mode enum is rendered from :data:`MODES`; the ground station names the modes it
sees with :func:`mode_of`. ``custom_mode`` follows PX4's layout (main mode in bits 16–23, sub
mode in bits 24–31, bits 0–15 zero), with each mode given the PX4 mode nearest in meaning, so
MAVSDK and QGroundControl, which read any non-ArduPilot autopilot's custom mode that way, name
them. pymavlink and MAVProxy name a generic autopilot's modes only from
``~/.pymavlink/custom_mode_map.json`` (``lqigdg mavproxy-modes`` prints one).
"""

from dataclasses import dataclass

__all__ = ["MAV_TYPE_QUADROTOR", "MODES", "SELECTABLE", "Mode", "mode_of"]

MAV_TYPE_QUADROTOR = 2  #: the type the firmware's HEARTBEAT carries (MAVProxy's mode map is keyed by it)


@dataclass(frozen=True)
class Mode:
    """One flight mode: its name, the PX4 mode it is encoded as, and what it means on the rig."""

    name: str
    px4_main: int
    px4_sub: int
    px4_name: str  #: what MAVSDK calls it
    selectable: bool  #: a ground station may choose it (SET_MODE, MAV_CMD_DO_SET_MODE)
    meaning: str

    @property
    def custom_mode(self):
        """HEARTBEAT ``custom_mode`` (exact as a float: bits 0–15 are zero)."""
        return self.px4_main << 16 | self.px4_sub << 24


MODES = (
    Mode("STANDBY", 4, 1, "READY", False, "disarmed, rotors idle; arming enters the selected mode"),
    Mode("ATTITUDE", 6, 0, "OFFBOARD", True, "armed, flying the ground station's attitude set-points"),
    Mode("LEVEL_HOLD", 4, 3, "HOLD", True, "armed, holding roll and pitch level at the yaw it had; set-points refused"),
    Mode("FAILSAFE", 4, 6, "LAND", False, "disarmed by a failsafe, rotors idle, latched until armed again"),
)
SELECTABLE = tuple(m for m in MODES if m.selectable)


def mode_of(custom_mode):
    """The :class:`Mode` a HEARTBEAT's ``custom_mode`` encodes, or None."""
    return next((m for m in MODES if m.custom_mode == custom_mode), None)
