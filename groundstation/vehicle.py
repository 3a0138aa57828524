"""The vehicle at a glance, read from its newest HEARTBEAT, SYS_STATUS and GAIN_ID (QGroundControl's toolbar).

Modes are named from :mod:`codegen.modes`, the table the firmware's encoding is rendered from.
"""

from dataclasses import dataclass

from pymavlink import mavutil

from codegen.modes import MAV_TYPE_QUADROTOR, MODES, mode_of

__all__ = ["SENSORS", "VehicleState", "mavproxy_mode_map", "vehicle_state"]

M = mavutil.mavlink

#: SYS_STATUS bit -> the name shown for it
SENSORS = {
    "gyro": M.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    "accel": M.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": M.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "estimate": M.MAV_SYS_STATUS_AHRS,
    "motors": M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    "pre-arm": M.MAV_SYS_STATUS_PREARM_CHECK,
}


@dataclass(frozen=True)
class VehicleState:
    """What the vehicle last said of itself; ``None`` fields: not said yet."""

    armed: bool | None
    mode: str | None  #: a name of :data:`codegen.modes.MODES`, or ``custom_mode N`` for another
    status: str | None  #: MAV_STATE without its prefix: STANDBY, ACTIVE, CRITICAL, …
    sensors: dict  #: name -> "ok", "unhealthy" or "disabled" (absent sensors are left out)
    gains: int | None = None  #: the id of the gain set in force (NAMED_VALUE_INT GAIN_ID)

    @property
    def healthy(self):
        """Every present sensor enabled and healthy (False before any SYS_STATUS)."""
        return bool(self.sensors) and all(v == "ok" for v in self.sensors.values())

    def summary(self):
        """One line: ``ARMED ATTITUDE ACTIVE | gyro ok, accel ok, …``."""
        armed = "?" if self.armed is None else ("ARMED" if self.armed else "disarmed")
        sensors = ", ".join(f"{k} {v}" for k, v in self.sensors.items()) or "no SYS_STATUS yet"
        return f"{armed} {self.mode or '?'} {self.status or '?'} | {sensors}"


def vehicle_state(latest):
    """The :class:`VehicleState` of a store's ``latest`` messages (``{type: message}``)."""
    hb, ss = latest.get("HEARTBEAT"), latest.get("SYS_STATUS")
    armed = mode = status = None
    if hb is not None:
        armed = bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        m = mode_of(hb.custom_mode) if hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
        mode = m.name if m is not None else f"custom_mode {hb.custom_mode}"
        entry = M.enums["MAV_STATE"].get(hb.system_status)
        status = entry.name.removeprefix("MAV_STATE_") if entry is not None else str(hb.system_status)
    sensors = {}
    if ss is not None:
        for name, bit in SENSORS.items():
            if ss.onboard_control_sensors_present & bit:
                enabled = ss.onboard_control_sensors_enabled & bit
                healthy = ss.onboard_control_sensors_health & bit
                sensors[name] = "ok" if enabled and healthy else ("unhealthy" if enabled else "disabled")
    nv = latest.get("NAMED_VALUE_INT")
    gains = nv.value & 0xFFFFFFFF if nv is not None and nv.name == "GAIN_ID" else None
    return VehicleState(armed, mode, status, sensors, gains)


def mavproxy_mode_map():
    """``~/.pymavlink/custom_mode_map.json`` content that makes pymavlink and MAVProxy name this
    vehicle's modes. pymavlink replaces a vehicle type's whole map with the file's, so ArduCopter's
    modes (pymavlink's ``mode_mapping_acm``, numbers below 2¹⁶, which never collide with these)
    are kept in it."""
    names = {str(k): v for k, v in mavutil.mode_mapping_acm.items()}
    names.update({str(m.custom_mode): m.name for m in MODES})
    return {str(MAV_TYPE_QUADROTOR): names}


def install_mode_map(path):
    """Merge :func:`mavproxy_mode_map` into the JSON file ``path`` (``~`` expanded), creating its
    folder; the file is replaced whole by a rename. Entries of other vehicle types, and mode
    numbers of type 2 that are not this vehicle's, are kept.

    Returns ``(path, modes written, other entries kept)``. Raises :class:`~codegen.errors.LqigdgError`
    if the existing file is not a mode map (nothing is written then).
    """
    import json
    import os
    import tempfile
    from pathlib import Path

    from codegen.errors import LqigdgError

    path = Path(path).expanduser()
    ours = mavproxy_mode_map()
    merged = {}
    try:
        text = path.read_text()
    except FileNotFoundError:
        text = ""
    except OSError as e:
        raise LqigdgError(f"mavproxy-modes: cannot read {path}: {e.strerror}") from None
    if text.strip():
        try:
            merged = json.loads(text)
            if not isinstance(merged, dict) or not all(isinstance(v, dict) for v in merged.values()):
                raise ValueError("not an object of objects")
        except ValueError as e:
            raise LqigdgError(f"mavproxy-modes: {path} is not a mode map ({e}); fix or remove it") from None
    kept = sum(len(v) for k, v in merged.items() if k not in ours) + sum(
        1 for k in merged.get(str(MAV_TYPE_QUADROTOR), {}) if k not in ours[str(MAV_TYPE_QUADROTOR)]
    )
    for k, v in ours.items():
        merged[k] = {**merged.get(k, {}), **v}
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "w") as f:
            json.dump(merged, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except OSError as e:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise LqigdgError(f"mavproxy-modes: cannot write {path}: {e.strerror}") from None
    return path, len(ours[str(MAV_TYPE_QUADROTOR)]), kept
