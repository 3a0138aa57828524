"""Serial budget: do the chosen MAVLink messages and rates fit a serial link at a baud rate?

Each message is counted at its full MAVLink 2 frame (10-byte header, the whole payload with
extensions, 2-byte CRC, plus 13 bytes when signed): MAVLink 2 truncates trailing zero bytes,
so real frames are never longer. A UART with 8N1 framing moves ``baud / 10`` bytes a second;
the budget keeps ``headroom`` of it free for jitter and retransmitted parameters.
"""

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

__all__ = ["BudgetError", "Stream", "check_budget", "firmware_streams", "format_budget", "frame_bytes", "serial_budget"]

HEADER, CRC, SIGNATURE = 10, 2, 13


class BudgetError(ValueError):
    """The streams do not fit the link."""


def frame_bytes(msg_name, signed=False):
    """Longest MAVLink 2 frame of ``msg_name`` (e.g. ``"HIL_SENSOR"``), in bytes."""
    cls = getattr(mav, f"MAVLink_{msg_name.lower()}_message")
    return HEADER + cls.unpacker.size + CRC + (SIGNATURE if signed else 0)


@dataclass(frozen=True)
class Stream:
    """One message type on one link direction at a rate."""

    link: str  #: "sim" or "gcs"
    direction: str  #: "up" (to the vehicle) or "down" (from it)
    message: str
    rate_hz: float


def firmware_streams(spec, params=None, setpoint_hz=20.0):
    """What the firmware and its peers send, at the control rate and the stream-rate parameters.

    Parameters
    ----------
    params : dict, optional
        Overrides of the ``SR_*`` parameters (Hz); defaults are the firmware's.
    """
    from codegen.params import parameters

    p = {q.name: q.default for q in parameters(spec)}
    p.update(params or {})
    fs = 1.0 / spec.control.Ts
    att, imu, servo = p["SR_ATTITUDE"], p["SR_IMU"], p["SR_SERVO"]
    return [
        Stream("sim", "up", "HIL_SENSOR", fs),
        Stream("sim", "down", "HIL_ACTUATOR_CONTROLS", fs),
        Stream("gcs", "down", "HEARTBEAT", 1.0),
        Stream("gcs", "down", "SYS_STATUS", 1.0),
        Stream("gcs", "down", "ATTITUDE", att),
        Stream("gcs", "down", "ATTITUDE_TARGET", att),
        Stream("gcs", "down", "DEBUG_VECT", att),
        Stream("gcs", "down", "HIGHRES_IMU", imu),
        Stream("gcs", "down", "SERVO_OUTPUT_RAW", servo),
        Stream("gcs", "down", "ACTUATOR_OUTPUT_STATUS", servo),
        Stream("gcs", "up", "HEARTBEAT", 1.0),
        Stream("gcs", "up", "SET_ATTITUDE_TARGET", setpoint_hz),
    ]


def serial_budget(streams, baud=921600, links=2, signed=False, headroom=0.2):
    """Bytes per second on each link direction against what the baud rate carries.

    Parameters
    ----------
    links : int
        2: "sim" and "gcs" on their own UARTs; 1: both share one.

    Returns
    -------
    dict
        ``{(link, direction): {"bytes_per_s", "capacity", "fits", "streams": [(message, B/s)]}}``;
        with one link, the key's link is ``"shared"``.
    """
    if baud <= 0:
        raise ValueError(f"baud rate must be positive, got {baud}")
    capacity = baud / 10.0 * (1.0 - headroom)
    out = {}
    for s in streams:
        key = (s.link if links == 2 else "shared", s.direction)
        row = out.setdefault(key, {"bytes_per_s": 0.0, "capacity": capacity, "streams": []})
        b = frame_bytes(s.message, signed) * s.rate_hz
        row["bytes_per_s"] += b
        row["streams"].append((s.message, b))
    for row in out.values():
        row["fits"] = row["bytes_per_s"] <= row["capacity"]
    return out


def check_budget(budget):
    """Raise :class:`BudgetError` naming every link direction that does not fit, and its biggest streams."""
    bad = []
    for (link, direction), row in sorted(budget.items()):
        if not row["fits"]:
            top = sorted(row["streams"], key=lambda x: -x[1])[:3]
            names = ", ".join(f"{m} {b:.0f} B/s" for m, b in top)
            bad.append(
                f"{link} link {direction}: {row['bytes_per_s']:.0f} B/s > {row['capacity']:.0f} B/s usable "
                f"(largest: {names})"
            )
    if bad:
        raise BudgetError("serial budget exceeded: " + "; ".join(bad))


def format_budget(budget, baud):
    lines = [f"serial budget at {baud} baud (8N1, 20 % headroom kept):"]
    for (link, direction), row in sorted(budget.items()):
        pct = 100 * row["bytes_per_s"] / row["capacity"]
        lines.append(
            f"  {link:<6} {direction:<4} {row['bytes_per_s']:9.0f} B/s of {row['capacity']:.0f} "
            f"({pct:5.1f} %) {'ok' if row['fits'] else 'DOES NOT FIT'}"
        )
    return "\n".join(lines)
