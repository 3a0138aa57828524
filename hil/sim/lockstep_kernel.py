"""The lockstep's simulator side compiled: plant, HIL_SENSOR out, HIL_ACTUATOR_CONTROLS in, over the socket.

:func:`fly_link` runs a stretch of lockstep periods without returning to Python: the plant and
its sensors (:mod:`hil.sim.kernel`), the HIL_SENSOR frame, the C library's ``send``, ``poll`` and
``recv`` on the simulator link's socket, and the search of the byte stream for the answer. The
frames are those of :mod:`hil.sim.codec`, whose Python functions stay the reference: the test
suite checks this module's bytes against them, and a compiled run against a Python one period by
period. The message ids, CRC extras and wire layouts come from pymavlink.
"""

import ctypes

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from . import kernel
from .codec import ALL_FIELDS, CONTROLS, SENSOR

__all__ = ["CRC_EXTRA", "LinkCalls", "fly_link", "hil_sensor_into", "next_controls"]

_jit = numba.njit(cache=True, nogil=True)

#: CRC extra of every message id pymavlink knows (-1: unknown), for checking frames of any message
CRC_EXTRA = np.full(max(mavlink2.mavlink_map) + 1, -1, dtype=np.int16)
for _id, _cls in mavlink2.mavlink_map.items():
    CRC_EXTRA[_id] = _cls.crc_extra

SENSOR_ID, SENSOR_EXTRA, SENSOR_SIZE = SENSOR.id, SENSOR.crc_extra, SENSOR.unpacker.size
CONTROLS_ID, CONTROLS_SIZE = CONTROLS.id, CONTROLS.unpacker.size
POLLIN, POLLOUT = 0x001, 0x004
SOL_SOCKET, SO_RCVLOWAT = 1, 18  #: Linux's: the bytes a TCP socket holds before poll calls it readable
MSG_DONTWAIT = 0x40
#: what :func:`fly_link` returns as its status
OK, TIMEOUT, CLOSED, OUT_OF_STEP = 0, 1, 2, 3


class LinkCalls:
    """The C library's ``send``, ``recv``, ``poll`` and ``setsockopt``, typed for calls from compiled
    code; :attr:`all` is the tuple :func:`fly_link` takes."""

    def __init__(self):
        libc = ctypes.CDLL(None)
        self.send, self.recv, self.poll, self.setsockopt = libc.send, libc.recv, libc.poll, libc.setsockopt
        for f in (self.send, self.recv):
            f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
            f.restype = ctypes.c_ssize_t
        self.poll.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_int]
        self.poll.restype = ctypes.c_int
        self.setsockopt.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_uint32]
        self.setsockopt.restype = ctypes.c_int
        self.all = (self.send, self.recv, self.poll, self.setsockopt)


@_jit
def _crc(buf, start, end, extra):
    """MAVLink's X.25 CRC (CRC-16/MCRF4XX) of ``buf[start:end]`` and the CRC extra."""
    crc = 0xFFFF
    for i in range(start, end + 1):
        b = np.int64(buf[i]) if i < end else np.int64(extra)
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@_jit
def _copy(dst, at, src, start, n):
    """``dst[at : at + n] = src[start : start + n]``, element by element: a slice assignment
    would compile numba's shape-mismatch error and its string formatting, some 4 s of a cold
    compile."""
    for i in range(n):
        dst[at + i] = src[start + i]


@_jit
def hil_sensor_into(out, seq, sysid, compid, time_usec, gyro, accel, mag, encoder):
    """The HIL_SENSOR frame of :func:`hil.sim.codec.hil_sensor_frame` into ``out`` (uint8); returns its length."""
    pay = np.zeros(SENSOR_SIZE, dtype=np.uint8)
    _copy(pay, 0, np.array([time_usec], dtype=np.uint64).view(np.uint8), 0, 8)
    f = np.zeros(13, dtype=np.float32)
    for i in range(3):
        f[i] = accel[i]
        f[3 + i] = gyro[i]
        f[6 + i] = mag[i] / 100.0
    f[11] = encoder  # pressure_alt: the yaw encoder's count
    _copy(pay, 8, f.view(np.uint8), 0, 52)
    _copy(pay, 60, np.array([ALL_FIELDS], dtype=np.uint32).view(np.uint8), 0, 4)
    n = SENSOR_SIZE
    while n > 1 and pay[n - 1] == 0:
        n -= 1
    out[0] = 0xFD
    out[1] = n
    out[2] = 0
    out[3] = 0
    out[4] = seq & 0xFF
    out[5] = sysid
    out[6] = compid
    out[7] = SENSOR_ID & 0xFF
    out[8] = (SENSOR_ID >> 8) & 0xFF
    out[9] = SENSOR_ID >> 16
    _copy(out, 10, pay, 0, n)
    crc = _crc(out, 1, 10 + n, SENSOR_EXTRA)
    out[10 + n] = crc & 0xFF
    out[11 + n] = crc >> 8
    return 12 + n


@_jit
def next_controls(buf, length, crc_extra, controls):
    """The first HIL_ACTUATOR_CONTROLS in ``buf[:length]``, as :class:`hil.sim.codec.ControlsReader` finds it.

    Returns ``(consumed, found, time_usec, flags)``; ``controls`` (16) receives its controls.
    Bytes up to ``consumed`` are done with; an incomplete frame at the end is left.
    """
    i = 0
    while i < length:
        b = buf[i]
        if b != 0xFD and b != 0xFE:
            i += 1
            continue
        if b == 0xFE:  # MAVLink 1: never ours, stepped over once its CRC holds
            if length - i < 8 or length - i < 8 + buf[i + 1]:
                return i, False, np.uint64(0), np.uint64(0)
            crc_at = i + 6 + buf[i + 1]
            msgid = np.int64(buf[i + 5])
            good = crc_extra[msgid] >= 0 and (buf[crc_at] | (np.int64(buf[crc_at + 1]) << 8)) == _crc(
                buf, i + 1, crc_at, crc_extra[msgid]
            )
            i = crc_at + 2 if good else i + 1
            continue
        if length - i < 10:
            return i, False, np.uint64(0), np.uint64(0)
        n, incompat = np.int64(buf[i + 1]), buf[i + 2]
        end = i + 10 + n + 2 + (13 if incompat & 1 else 0)
        if end > length:
            return i, False, np.uint64(0), np.uint64(0)
        msgid = np.int64(buf[i + 7]) | (np.int64(buf[i + 8]) << 8) | (np.int64(buf[i + 9]) << 16)
        crc_at = i + 10 + n
        known = msgid < crc_extra.shape[0] and crc_extra[msgid] >= 0
        if not known or (buf[crc_at] | (np.int64(buf[crc_at + 1]) << 8)) != _crc(buf, i + 1, crc_at, crc_extra[msgid]):
            i += 1
            continue
        if msgid != CONTROLS_ID:
            i = end
            continue
        pay = np.zeros(CONTROLS_SIZE, dtype=np.uint8)
        _copy(pay, 0, buf, i + 10, min(n, CONTROLS_SIZE))
        t = pay[0:8].copy().view(np.uint64)[0]
        flags = pay[8:16].copy().view(np.uint64)[0]
        _copy(controls, 0, pay[16:80].copy().view(np.float32), 0, 16)
        return end, True, t, flags
    return length, False, np.uint64(0), np.uint64(0)


@_jit
def _wait(poll, pfd, fd, events, timeout_ms):
    pfd[0] = fd
    pfd[1] = events
    return poll(pfd.ctypes.data, 1, timeout_ms) > 0


@_jit
def frame_shortfall(buf, length):
    """How many more bytes :func:`next_controls` needs before it can move on in ``buf[:length]`` (at least 1).

    It leaves ``buf`` empty or starting at a frame's first byte. Empty, the buffer lacks the
    shortest frame's 8 bytes (MAVLink 1, no payload); a MAVLink 2 frame first lacks its 10-byte
    header, then the payload, checksum and signature the header names. Never more than the search
    needs, so a wait for them is never a wait for bytes that may not come.
    """
    if length == 0:
        return 8
    if buf[0] == 0xFE:
        return max(1, 8 + np.int64(buf[1]) - length) if length >= 2 else 8 - length
    if buf[0] != 0xFD:
        return 1
    if length < 10:
        return 10 - length
    return max(1, 12 + np.int64(buf[1]) + (13 if buf[2] & 1 else 0) - length)


@_jit
def _wait_bytes(poll, setsockopt, pfd, fd, want, lowat, timeout_ms):
    """Wait until ``fd`` holds ``want`` bytes: a TCP socket's SO_RCVLOWAT (``lowat[0]``, its value
    now) makes poll wait for them, so that a UART's byte-by-byte stream (QEMU's) wakes the
    simulator about three times a frame, not once a byte. False: none came in ``timeout_ms``."""
    if want != lowat[0]:
        lowat[0] = want
        setsockopt(fd, SOL_SOCKET, SO_RCVLOWAT, lowat.ctypes.data, 4)
    return _wait(poll, pfd, fd, POLLIN, timeout_ms)


@_jit
def fly_link(calls, fd, timeout_ms, seq, sysid, compid, crc_extra, rx, rx_len, y, t, noise, dyn, sens, logs):
    """``len(noise)`` lockstep periods over the simulator link's socket ``fd``, from time ``t``.

    ``calls`` are the C library's ``(send, recv, poll, setsockopt)`` (:class:`LinkCalls`).

    Each period: the plant's sensors (:class:`~hil.sim.kernel.Sensing` ``sens``; ``noise``: (n, 10)
    standard normal draws, the yaw encoder's last), their HIL_SENSOR
    (sequence ``seq`` on), the answering HIL_ACTUATOR_CONTROLS with the same ``time_usec``, the
    plant's step (:class:`~hil.sim.kernel.Dynamics` ``dyn``), logged into ``logs`` = ``(t, truth,
    rotor commands, gyro)`` rows. ``rx`` (uint8) and ``rx_len`` (one int64) carry the bytes received past an answer
    from one call to the next. Returns ``(status, periods done, t, seq)``; status is :data:`OK`,
    or :data:`TIMEOUT` (no answer within ``timeout_ms``), :data:`CLOSED` or :data:`OUT_OF_STEP`.
    The socket's SO_RCVLOWAT is 1 again on return, as Python's calls on it expect.
    """
    lowat = np.ones(1, dtype=np.int32)
    out = _periods(
        calls, lowat, fd, timeout_ms, seq, sysid, compid, crc_extra, rx, rx_len, y, t, noise, dyn, sens, logs
    )
    if lowat[0] != 1:
        lowat[0] = 1
        calls[3](fd, SOL_SOCKET, SO_RCVLOWAT, lowat.ctypes.data, 4)
    return out


# size: one numba-compiled loop: the simulator's whole lockstep exchange without a return to Python per step
@_jit
def _periods(calls, lowat, fd, timeout_ms, seq, sysid, compid, crc_extra, rx, rx_len, y, t, noise, dyn, sens, logs):
    """:func:`fly_link`'s periods; ``lowat`` (one int32) is the socket's SO_RCVLOWAT as they leave it."""
    send, recv, poll, setsockopt = calls
    log_t, log_x, log_cmd, log_gyro = logs
    lsb = sens.lsb
    counts = np.empty(9, dtype=np.int64)
    gy, ac, mg = np.empty(3), np.empty(3), np.empty(3)
    tx = np.empty(300, dtype=np.uint8)
    pfd = np.zeros(2, dtype=np.int32)
    controls = np.zeros(16, dtype=np.float32)
    cmd = np.empty(4)
    for k in range(noise.shape[0]):
        kernel.sensor_counts(y, noise[k], sens, counts)
        for i in range(3):
            gy[i] = counts[i] * lsb[i]
            ac[i] = counts[3 + i] * lsb[3 + i]
            mg[i] = counts[6 + i] * lsb[6 + i]
            log_gyro[k, i] = gy[i]
        time_usec = np.int64(np.rint(t * 1e6)) + 1
        seq += 1
        count = kernel.encoder_count(y[5], noise[k, 9], sens.enc) if sens.encoder else 0
        n = hil_sensor_into(tx, seq, sysid, compid, time_usec, gy, ac, mg, float(count))
        sent = 0
        while sent < n:  # a full socket buffer (-1, EAGAIN) waits once for room
            w = send(fd, tx.ctypes.data + np.uint64(sent), n - sent, 0)
            if w < 0:
                if not _wait(poll, pfd, fd, POLLOUT, timeout_ms):
                    return TIMEOUT, k, t, seq
                w = send(fd, tx.ctypes.data + np.uint64(sent), n - sent, 0)
            if w <= 0:
                return CLOSED, k, t, seq
            sent += w
        while True:
            used, found, answer, flags = next_controls(rx, rx_len[0], crc_extra, controls)
            rest = rx_len[0] - used
            _copy(rx, 0, rx, used, rest)  # forward: each byte is read before any write reaches it
            rx_len[0] = rest
            if found:
                break
            if rx_len[0] == rx.shape[0]:
                rx_len[0] = 0  # a full buffer with no frame in it: noise
            want = frame_shortfall(rx, rx_len[0])
            if not _wait_bytes(poll, setsockopt, pfd, fd, want, lowat, timeout_ms):
                return TIMEOUT, k, t, seq
            got = recv(fd, rx.ctypes.data + np.uint64(rx_len[0]), rx.shape[0] - rx_len[0], MSG_DONTWAIT)
            if got <= 0:
                return CLOSED, k, t, seq
            rx_len[0] += got
        if np.int64(answer) != time_usec or (flags & np.uint64(1)) == 0:
            return OUT_OF_STEP, k, t, seq
        log_t[k] = t
        for i in range(4):
            cmd[i] = controls[i]
            log_cmd[k, i] = controls[i]
        for i in range(6):
            log_x[k, i] = y[i]
        t = kernel.step(y, cmd, t, dyn)
    return OK, noise.shape[0], t, seq
