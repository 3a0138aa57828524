"""Telemetry logs (.tlog) read as files, streamed, within a byte budget.

A .tlog is a sequence of records: an 8-byte big-endian microsecond timestamp, then one MAVLink
packet. :class:`TlogReader` reads it in chunks of :data:`CHUNK` bytes, so memory does not grow
with the file, and yields only the records whose frame is whole, of a known message and whose
checksum holds; anything else is skipped up to the next byte that can start a frame and counted.
A file over its byte budget is refused before it is read, and one that is mostly noise is refused
with the count of the records that made sense.

A log path is only ever opened as a file. ``mavutil.mavlink_connection`` treats a path containing
``/bin/`` or ending in ``.elf`` as a SITL program and *runs* it; :func:`open_tlog` (pymavlink's
own log reader, for the tools that want it) never goes through that autodetection.
"""

import hashlib
import os
import stat

from pymavlink import mavutil
from pymavlink.dialects.v20 import common

from .link import _checksum_holds

__all__ = ["CHUNK", "MAX_BYTES", "NOISE_CHECK_BYTES", "TlogError", "TlogReader", "open_tlog"]

MAX_BYTES = 1 << 30  #: 1 GiB by default (a day at the control rate is ~0.6 GiB); raise it with --max-log-bytes
CHUNK = 1 << 20  #: bytes read at a time
NOISE_CHECK_BYTES = 4 << 20  #: the records must make sense in at least half of the first this many bytes
RECORD_MAX = 8 + 280  #: the longest record: its stamp and a signed MAVLink 2 frame of 255 payload bytes
MIN_SENSE = 0.5  #: the share of the bytes, in records that make sense, below which a log is noise


class TlogError(OSError):
    """A path that is not a readable telemetry log, or not within its budget."""


def _checked(path, max_bytes):
    p = os.fspath(path)
    try:
        st = os.stat(p)
    except OSError as e:
        raise TlogError(f"{p}: cannot read: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise TlogError(f"{p}: not a regular file")
    if st.st_size > max_bytes:
        raise TlogError(f"{p}: {st.st_size} bytes, over the {max_bytes} byte limit (raise it with --max-log-bytes)")
    with open(p, "rb") as f:
        head = f.read(10)
    if len(head) == 0:
        raise TlogError(f"{p}: empty")
    if len(head) < 10 or head[8] not in (0xFD, 0xFE):
        raise TlogError(f"{p}: not a telemetry log (an 8-byte timestamp, then a MAVLink packet)")
    return p, st.st_size


def open_tlog(path, max_bytes=MAX_BYTES):
    """pymavlink's log reader of the regular file ``path``, checked to start like a tlog.

    Raises
    ------
    TlogError
        Naming the path: missing, not a regular file, over ``max_bytes``, empty, or not a tlog.
    """
    p, _ = _checked(path, max_bytes)
    mavutil.set_dialect("common")
    try:
        return mavutil.mavlogfile(p, notimestamps=False)
    except OSError as e:
        raise TlogError(f"{p}: cannot read: {e.strerror}") from None


def _frame_size(buf, i):
    """``(size, body_end, msgid)`` of the frame starting at ``buf[i]``, or None if it cannot start one;
    ``size`` may run past the buffer."""
    stx, n = buf[i], len(buf)
    if stx == 0xFD and i + 10 <= n:
        body_end = i + 10 + buf[i + 1]
        msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
        return body_end + 2 - i + (13 if buf[i + 2] & 1 else 0), body_end, msgid
    if stx == 0xFE and i + 6 <= n:
        body_end = i + 6 + buf[i + 1]
        return body_end + 2 - i, body_end, buf[i + 5]
    return None


class TlogReader:
    """The records of a tlog, streamed; the counts of what made sense once they are read.

    Parameters
    ----------
    path : path
        A regular file.
    max_bytes : int
        Its budget: a larger file is refused before it is read.

    Raises
    ------
    TlogError
        Missing, not a regular file, over ``max_bytes``, empty, or not starting like a tlog.
    """

    def __init__(self, path, *, max_bytes=MAX_BYTES):
        self.path, self.size = _checked(path, max_bytes)
        self.records = 0  #: records that made sense
        self.record_bytes = 0  #: their bytes, stamps included
        self.truncated = False  #: the file ends inside a record
        self.sha256 = None  #: of the whole file, once it has been read to its end
        self._mav = None

    def _noise(self, seen):
        return TlogError(
            f"{self.path}: mostly noise: {self.records} records ({self.record_bytes} of {seen} bytes) "
            "make sense as MAVLink"
        )

    def frames(self, msgids=None):
        """Yield ``(usec, msgid, frame bytes)`` of each record that makes sense (of ``msgids`` only,
        if given), in order.

        Raises
        ------
        TlogError
            The file is mostly noise (less than half its bytes in records that make sense), said as
            soon as the first :data:`NOISE_CHECK_BYTES` show it, or at the end.
        """
        digest, buf, done, consumed = hashlib.sha256(), bytearray(), False, 0
        with open(self.path, "rb") as f:
            while True:
                if not done and len(buf) < 2 * CHUNK:
                    chunk = f.read(CHUNK)
                    digest.update(chunk)
                    done = not chunk
                    buf += chunk
                i, n = 0, len(buf)
                while i + 10 <= n:
                    if not done and i + RECORD_MAX > n:
                        break  # a record from here may reach into the next chunk
                    found = _frame_size(buf, i + 8)
                    if found is not None:
                        size, body_end, msgid = found
                        end = i + 8 + size
                        if end <= n and _checksum_holds(buf, i + 8, body_end, msgid):
                            self.records += 1
                            self.record_bytes += 8 + size
                            if msgids is None or msgid in msgids:
                                yield int.from_bytes(buf[i : i + 8], "big"), msgid, bytes(buf[i + 8 : end])
                            i = end
                            continue
                    # no record here: the next byte that can start a frame, 8 bytes of stamp before it
                    nxt = [k for k in (buf.find(b"\xfd", i + 9), buf.find(b"\xfe", i + 9)) if k >= 0]
                    i = min(nxt) - 8 if nxt else max(i + 1, n - 8 if done else n - RECORD_MAX)
                consumed += i
                del buf[:i]
                if consumed >= NOISE_CHECK_BYTES and self.record_bytes < MIN_SENSE * consumed and consumed < self.size:
                    raise self._noise(consumed)
                if (done and len(buf) < 10) or (done and i == 0):
                    break
        self.truncated = len(buf) > 0
        self.sha256 = digest.hexdigest()
        if self.record_bytes < MIN_SENSE * self.size:
            raise self._noise(self.size)

    def messages(self, msgids=None):
        """Yield each record that makes sense (of ``msgids`` only, if given) as a pymavlink message
        with its ``_timestamp`` (s), in order; raises as :meth:`frames`."""
        if self._mav is None:
            self._mav = common.MAVLink(None)
            self._mav.robust_parsing = True
        for usec, _, frame in self.frames(msgids):
            try:
                msg = self._mav.decode(bytearray(frame))
            except Exception:
                continue
            msg._timestamp = usec * 1e-6
            yield msg
