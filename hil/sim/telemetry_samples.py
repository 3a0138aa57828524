"""The firmware's estimate and integrators at each lockstep period, read from its telemetry.

The ground station gets them as ATTITUDE (the attitude and rates, stamped in milliseconds) and
DEBUG_VECT "INTEG" (the integrators, in microseconds), decoded, or still raw when a compiled run
left the decoding for after the run.
"""

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from .codec import frames

__all__ = ["estimate_messages", "held"]

ATTITUDE, DEBUG_VECT = mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_debug_vect_message


def estimate_messages(decoded, pending):
    """``(attitude, integrators)``: ``[(µs, values)]`` of the ATTITUDE and DEBUG_VECT "INTEG"
    messages among the ``decoded`` messages and the raw ``pending`` datagrams (frames whose CRC
    holds; the decoded ones came before the pending ones)."""
    att = [
        (m.time_boot_ms * 1000, (m.rollspeed, m.pitchspeed, m.yawspeed, m.roll, m.pitch, m.yaw))
        for m in decoded
        if m.get_type() == "ATTITUDE"
    ]
    itg = [(m.time_usec, (m.x, m.y, m.z)) for m in decoded if m.get_type() == "DEBUG_VECT" and m.name == "INTEG"]
    for data in pending:
        for msgid, payload in frames(data):
            if msgid == ATTITUDE.id:
                f = ATTITUDE.unpacker.unpack(payload.ljust(ATTITUDE.unpacker.size, b"\0"))
                att.append((f[0] * 1000, (f[4], f[5], f[6], f[1], f[2], f[3])))
            elif msgid == DEBUG_VECT.id:
                f = DEBUG_VECT.unpacker.unpack(payload.ljust(DEBUG_VECT.unpacker.size, b"\0"))
                if f[4].rstrip(b"\0") == b"INTEG":
                    itg.append((f[0], (f[1], f[2], f[3])))
    return att, itg


def held(att, itg, time_usec):
    """The estimate ``[p q r φ θ ψ 0 0 0]`` and integrators at each period: each period holds the
    last ATTITUDE and DEBUG_VECT "INTEG" stamped at or before its HIL_SENSOR time (ATTITUDE
    carries milliseconds, DEBUG_VECT microseconds)."""
    est, integ = np.zeros((len(time_usec), 9)), np.zeros((len(time_usec), 3))
    for rows, series, width, unit in ((est, att, 6, 1000), (integ, itg, 3, 1)):
        if not series:
            continue
        stamps = np.array([s for s, _ in series], dtype=np.int64)
        values = np.array([v for _, v in series], dtype=float)
        idx = np.searchsorted(stamps, time_usec // unit * unit, side="right") - 1
        ok = idx >= 0
        rows[ok, :width] = values[idx[ok]]
    return est, integ
