"""Commands to the rig over a :class:`~groundstation.link.Link`, each verified by its answer."""

import math

from pymavlink import mavutil

from codegen.modes import MODES

from .attitude import euler_to_quaternion
from .link import LinkLostError

__all__ = [
    "CommandRefusedError",
    "arm",
    "calibrate",
    "get_params",
    "set_attitude",
    "set_message_interval",
    "set_mode",
    "set_param",
    "storage",
]

M = mavutil.mavlink


class CommandRefusedError(RuntimeError):
    """The vehicle answered, and said no."""


def _command(link, command, *params, timeout=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    link.mav.command_long_send(*link.target, command, 0, *p)
    ack = link.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout)
    if ack.result != M.MAV_RESULT_ACCEPTED:
        raise CommandRefusedError(f"command {command} refused: result {ack.result}")
    return ack


def arm(link, armed=True, timeout=3.0):
    """Arm or disarm (MAV_CMD_COMPONENT_ARM_DISARM); raises CommandRefusedError if denied."""
    return _command(link, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0, timeout=timeout)


def set_mode(link, name, timeout=3.0):
    """MAV_CMD_DO_SET_MODE to the mode ``name`` of :data:`codegen.modes.MODES` (ATTITUDE, LEVEL_HOLD)."""
    mode = next((m for m in MODES if m.name == name.upper()), None)
    if mode is None:
        raise ValueError(f"no mode {name!r}; the rig's are {', '.join(m.name for m in MODES)}")
    return _command(
        link,
        M.MAV_CMD_DO_SET_MODE,
        float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
        float(mode.custom_mode),
        timeout=timeout,
    )


def calibrate(link, *, gyro=True, level=True, timeout=10.0, on_progress=None):
    """MAV_CMD_PREFLIGHT_CALIBRATION of the resting, disarmed rig: gyro offsets and/or level.

    Waits for the final COMMAND_ACK; ``on_progress(percent)`` is called for each progress report.
    Returns the offsets the vehicle now uses, ``{CAL_…: value}``.

    Raises
    ------
    CommandRefusedError
        Refused (armed, say) or failed (the rig moved, or is not level); the vehicle's STATUSTEXT says why.
    """
    if not (gyro or level):
        raise ValueError("calibrate what? gyro, level or both")
    n0 = len(link.events)
    offsets = {}

    def final(m):
        t = m.get_type()
        if t == "PARAM_VALUE" and m.param_id.startswith("CAL_"):
            offsets[m.param_id] = m.param_value
        if t != "COMMAND_ACK" or m.command != M.MAV_CMD_PREFLIGHT_CALIBRATION:
            return False
        if m.result == M.MAV_RESULT_IN_PROGRESS:
            if on_progress is not None:
                on_progress(m.progress)
            return False
        return True

    link.mav.command_long_send(
        *link.target, M.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 1.0 if gyro else 0.0, 0, 0, 0, 2.0 if level else 0.0, 0, 0
    )
    ack = link.wait_for(final, timeout)
    if ack.result != M.MAV_RESULT_ACCEPTED:
        why = [text for _, text in list(link.events)[n0:] if "calibration" in text]
        raise CommandRefusedError(why[-1] if why else f"calibration refused: result {ack.result}")
    return offsets


def set_message_interval(link, message_id, interval_us, timeout=3.0):
    """MAV_CMD_SET_MESSAGE_INTERVAL (-1 switches the stream off, 0 restores the default)."""
    return _command(link, M.MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id), float(interval_us), timeout=timeout)


def set_attitude(link, roll, pitch, yaw, *, wait_echo=True, timeout=3.0):
    """SET_ATTITUDE_TARGET; with ``wait_echo`` returns the ATTITUDE_TARGET the vehicle echoes.

    The vehicle also streams ATTITUDE_TARGET, so the echo is the first one that carries the
    requested attitude, or, once the vehicle has said it clamped the request, the next one.

    Raises
    ------
    CommandRefusedError
        The vehicle refused the set-point (its STATUSTEXT says why).
    """
    q = euler_to_quaternion(roll, pitch, yaw)
    link.mav.set_attitude_target_send(0, *link.target, 0x07, q, 0.0, 0.0, 0.0, 0.0)
    if not wait_echo:
        return None
    state = {"clamped": False, "refused": None}

    def echo(m):
        t = m.get_type()
        if t == "STATUSTEXT" and m.text.startswith("set-point"):
            state["clamped"] |= "clamped" in m.text
            if "refused" in m.text:
                state["refused"] = m.text
                return True
        if t != "ATTITUDE_TARGET":
            return False
        return state["clamped"] or abs(sum(a * b for a, b in zip(m.q, q, strict=True))) > 1.0 - 1e-6

    got = link.wait_for(echo, timeout)
    if state["refused"] is not None:
        raise CommandRefusedError(state["refused"])
    return got


STORAGE_ACTIONS = {"read": 0.0, "write": 1.0, "reset": 2.0}


def storage(link, action, timeout=3.0):
    """MAV_CMD_PREFLIGHT_STORAGE: ``read`` the stored parameters, ``write`` those in force, or
    ``reset`` them to the defaults (and store them), as PX4 and ArduPilot take it.

    Raises
    ------
    CommandRefusedError
        Refused: no storage on the board (UNSUPPORTED), armed (TEMPORARILY_REJECTED), or failed.
    """
    return _command(link, M.MAV_CMD_PREFLIGHT_STORAGE, STORAGE_ACTIONS[action], timeout=timeout)


def get_params(link, timeout=3.0):
    """All parameters as ``{name: value}`` (PARAM_REQUEST_LIST)."""
    link.mav.param_request_list_send(*link.target)
    got, count = {}, None
    while count is None or len(got) < count:
        m = link.wait_for(lambda m: m.get_type() == "PARAM_VALUE", timeout)
        got[m.param_id] = m.param_value
        count = m.param_count
    return got


def set_param(link, name, value, *, retries=3, timeout=1.0):
    """PARAM_SET verified by the echoed PARAM_VALUE, retried on silence.

    Raises
    ------
    CommandRefusedError
        The vehicle echoed a different value (it refused this one).
    LinkLostError
        No echo after ``retries`` attempts.
    """
    if not math.isfinite(float(value)):  # NaN would compare unequal to any echo, and pass for accepted
        raise CommandRefusedError(f"{name} = {value} refused: not a finite number (nothing sent)")
    for _ in range(retries):
        link.mav.param_set_send(*link.target, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
        try:
            echo = link.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout)
        except LinkLostError:
            continue
        if not abs(echo.param_value - float(value)) <= 1e-6 * max(1.0, abs(float(value))):
            raise CommandRefusedError(f"{name} = {value} refused; {echo.param_value:g} remains in force")
        return echo.param_value
    raise LinkLostError(f"no PARAM_VALUE echo for {name} after {retries} attempts")
