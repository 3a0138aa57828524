"""The simulator's side of the lockstep link: HIL_SENSOR out, HIL_ACTUATOR_CONTROLS in (MAVLink 2).

At hundreds of exchanges per simulated second pymavlink's general encoder and per-byte parser
were half of the simulator's time. This codec handles just these two messages with one
``struct`` each and pymavlink's own X.25 CRC and message definitions (ids, CRC extras, wire
layouts). :mod:`hil.sim.lockstep_kernel` writes the same two messages in compiled code, with the
CRC and the field offsets written out again because numba cannot call pymavlink; the tests check
both codecs byte for byte against pymavlink.
"""

import struct

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

__all__ = ["SIM_COMPID", "SIM_SYSID", "ControlsReader", "frames", "hil_sensor_frame"]

SIM_SYSID, SIM_COMPID = 200, mavlink2.MAV_COMP_ID_USER1  # the simulator's identity on its link
SENSOR = mavlink2.MAVLink_hil_sensor_message
CONTROLS = mavlink2.MAVLink_hil_actuator_controls_message
STX = 0xFD  # MAVLink 2
STX_V1 = 0xFE
HEADER = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
SIGNED = 0x01  # incompat flag: 13 signature bytes follow the CRC
SIGNATURE = 13
ALL_FIELDS = 0x1FFF  # HIL_SENSOR.fields_updated: accel, gyro, mag and the six air-data fields


def _crc(frame_body, crc_extra):
    c = x25crc(frame_body)
    c.accumulate(bytes((crc_extra,)))
    return c.crc


def hil_sensor_frame(seq, sysid, compid, time_usec, gyro, accel, mag, encoder=0):
    """One HIL_SENSOR frame of SI readings (rad/s, m/s², µT; MAVLink carries gauss), all fields valid.

    ``encoder`` is the yaw encoder's count, carried in ``pressure_alt`` (a stand has no altitude;
    a float holds every count up to 2²⁴ exactly): 0 on a rig without one. The payload's trailing
    zero bytes are cut, as MAVLink 2 requires (at least one byte stays).
    """
    payload = (
        SENSOR.unpacker.pack(
            int(time_usec),
            float(accel[0]),
            float(accel[1]),
            float(accel[2]),
            float(gyro[0]),
            float(gyro[1]),
            float(gyro[2]),
            float(mag[0]) / 100.0,
            float(mag[1]) / 100.0,
            float(mag[2]) / 100.0,
            0.0,
            0.0,
            float(encoder),
            0.0,
            ALL_FIELDS,
            0,
        ).rstrip(b"\0")
        or b"\0"
    )
    msgid = SENSOR.id
    body = bytes((len(payload), 0, 0, seq & 0xFF, sysid, compid, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
    body += payload
    return bytes((STX,)) + body + struct.pack("<H", _crc(body, SENSOR.crc_extra))


class ControlsReader:
    """Finds HIL_ACTUATOR_CONTROLS in a byte stream that may hold other frames and noise.

    :meth:`feed` returns ``(time_usec, flags, controls)`` of each complete frame whose CRC
    holds; valid frames of other messages are stepped over, and a byte that starts no valid
    frame (unknown id, wrong CRC) is dropped so the reader finds the next one.
    """

    def __init__(self):
        self.buf = bytearray()
        self.bad_crc = 0

    def feed(self, data):
        buf = self.buf
        buf += data
        out = []
        i = 0
        while True:
            j = _next_start(buf, i)
            if j < 0:
                i = len(buf)
                break
            i = j
            frame = _frame_at(buf, i)
            if frame is None:  # not all there yet
                break
            msgid, start, crc_at, end, holds = frame
            if not holds:
                self.bad_crc += buf[i] == STX
                i += 1
                continue
            if buf[i] == STX and msgid == CONTROLS.id:  # a MAVLink 1 frame is never ours
                payload = bytes(buf[start:crc_at]).ljust(CONTROLS.unpacker.size, b"\0")
                f = CONTROLS.unpacker.unpack(payload)  # wire order: time_usec, flags, controls[16], mode
                out.append((f[0], f[1], f[2:18]))
            i = end
        del buf[:i]
        return out


def _frame_at(buf, i):
    """The MAVLink 1 or 2 frame whose STX is ``buf[i]``: ``(msgid, payload start, CRC offset, end,
    CRC holds)``, or None while it is not all in ``buf``."""
    n = len(buf)
    if buf[i] == STX_V1:
        if n - i < 8 or n - i < 8 + buf[i + 1]:
            return None
        crc_at = i + 6 + buf[i + 1]
        msgid, start, end = buf[i + 5], i + 6, crc_at + 2
    else:
        if n - i < HEADER:
            return None
        crc_at, start = i + HEADER + buf[i + 1], i + HEADER
        end = crc_at + 2 + (SIGNATURE if buf[i + 2] & SIGNED else 0)
        if end > n:
            return None
        msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
    return msgid, start, crc_at, end, _crc_holds(buf, i, crc_at, msgid)


def _crc_holds(buf, start, crc_at, msgid):
    """True if the frame at ``start`` is of a known message and its CRC (at ``crc_at``) holds."""
    known = mavlink2.mavlink_map.get(msgid)
    return known is not None and struct.unpack_from("<H", buf, crc_at)[0] == _crc(
        bytes(buf[start + 1 : crc_at]), known.crc_extra
    )


def _next_start(buf, i):
    a, b = buf.find(STX, i), buf.find(STX_V1, i)
    if a < 0:
        return b
    return a if b < 0 else min(a, b)


def frames(data):
    """``(msgid, payload)`` of each whole MAVLink frame in ``data`` whose CRC holds (v1 or v2, signed or not)."""
    i = 0
    while (j := _next_start(data, i)) >= 0:
        frame = _frame_at(data, j)
        if frame is None:
            return
        msgid, start, crc_at, end, holds = frame
        if holds:
            yield msgid, bytes(data[start:crc_at])
        i = end if holds else j + 1
