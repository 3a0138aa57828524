"""Telemetry logs (.tlog) opened as files, never through pymavlink's connection autodetection.

``mavutil.mavlink_connection`` treats a path containing ``/bin/`` or ending in ``.elf`` as a
SITL program and *runs* it; a log path given by a user must only ever be read. A .tlog is a
sequence of an 8-byte big-endian microsecond timestamp followed by one MAVLink packet.
"""

import os
import stat

from pymavlink import mavutil

__all__ = ["TlogError", "open_tlog"]


class TlogError(OSError):
    """A path that is not a readable telemetry log."""


def open_tlog(path):
    """A pymavlink log reader of the regular file ``path``, checked to start like a tlog.

    Raises
    ------
    TlogError
        Naming the path: missing, not a regular file, empty, or not a tlog.
    """
    p = os.fspath(path)
    try:
        st = os.stat(p)
    except OSError as e:
        raise TlogError(f"{p}: cannot read: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise TlogError(f"{p}: not a regular file")
    with open(p, "rb") as f:
        head = f.read(10)
    if len(head) == 0:
        raise TlogError(f"{p}: empty")
    if len(head) < 10 or head[8] not in (0xFD, 0xFE):
        raise TlogError(f"{p}: not a telemetry log (an 8-byte timestamp, then a MAVLink packet)")
    mavutil.set_dialect("common")
    try:
        return mavutil.mavlogfile(p, notimestamps=False)
    except OSError as e:
        raise TlogError(f"{p}: cannot read: {e.strerror}") from None
