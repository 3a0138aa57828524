"""Logged experiments for identification: CSV files and ground-station tlogs, checked.

A log is rotor commands and gyro rates on the control period's grid. Every refusal names the
file (and the line, where there is one) and says what is wrong; nothing is clipped or resampled
silently.

CSV columns (header row, SI units): ``t`` (s), ``cmd1..cmd4`` (rotor commands 0..1 over
[Ω_min, Ω_max]), ``p, q, r`` (gyro, rad/s).
"""

import csv
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codegen.errors import LqigdgError

__all__ = ["COLUMNS", "MIN_SECONDS", "IdentificationError", "Log", "load_csv", "load_log", "load_tlog"]

COLUMNS = ("t", "cmd1", "cmd2", "cmd3", "cmd4", "p", "q", "r")
MIN_SECONDS = 2.0
MAX_SAMPLES = 1_000_000  #: of each message in one tlog: 66 minutes at 250 Hz


class IdentificationError(LqigdgError):
    """A log that cannot be used, or a fit that cannot be made."""


@dataclass
class Log:
    """One experiment: commands and gyro rates on a uniform time grid."""

    path: str
    t: np.ndarray
    cmd: np.ndarray  #: (n, 4), 0..1
    rates: np.ndarray  #: (n, 3), rad/s
    sha256: str = ""
    notes: list = field(default_factory=list)  #: what was done to the file to make this log (said, never silent)

    @property
    def period(self):
        return float(self.t[1] - self.t[0])


def load_log(path, max_bytes=None):
    """A CSV or tlog by its extension (``.tlog`` in any case, within ``max_bytes``), else refused."""
    suffix = Path(path).suffix.lower()
    if suffix == ".tlog":
        return load_tlog(path, max_bytes)
    if suffix == ".csv":
        return load_csv(path)
    raise IdentificationError(f"{path}: not a log (want .csv or .tlog)")


def _check_commands(p, cmd, line_of):
    bad = np.nonzero(~np.all((cmd >= 0.0) & (cmd <= 1.0), axis=1))[0]
    if len(bad):
        k = int(bad[0])
        raise IdentificationError(
            f"{p}: {line_of(k)}rotor command {cmd[k].max():g} outside 0..1 (commands are "
            "fractions of [Ω_min, Ω_max], not percent); refused, not clipped"
        )


def _check_grid(p, t, what):
    if t[-1] - t[0] < MIN_SECONDS:
        raise IdentificationError(f"{p}: too short ({t[-1] - t[0]:.2f} s < {MIN_SECONDS} s)")
    dt = np.diff(t)
    if np.any(dt <= 0) or np.ptp(dt) > 1e-6 * max(dt.mean(), 1e-9) + 1e-9:
        raise IdentificationError(f"{p}: {what}")


def load_csv(path):
    """Read and check one CSV log.

    Raises
    ------
    IdentificationError
        Naming the file, the line, and what is wrong: not UTF-8, missing columns, a short row,
        a non-number, NaN or Inf, a command outside 0..1, too short, an irregular grid.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise IdentificationError(f"{p}: cannot read: {e.strerror}") from None
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark, as spreadsheets write one, is not a column name
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise IdentificationError(f"{p}: line {line}: not UTF-8 text (byte 0x{raw[e.start]:02x})") from None
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if header is None:
        raise IdentificationError(f"{p}: empty")
    header = [h.strip() for h in header]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise IdentificationError(f"{p}: missing columns {missing} (need {', '.join(COLUMNS)})")
    idx = [header.index(c) for c in COLUMNS]
    rows = []
    for line, row in enumerate(reader, start=2):
        if not row:
            continue
        if len(row) < len(header):
            raise IdentificationError(f"{p}: line {line}: {len(row)} values, the header has {len(header)}")
        try:
            rows.append([float(row[i]) for i in idx])
        except ValueError:
            raise IdentificationError(f"{p}: line {line}: a value is not a number") from None
    if not rows:
        raise IdentificationError(f"{p}: no data rows")
    a = np.array(rows)
    if not np.all(np.isfinite(a)):
        row = int(np.nonzero(~np.all(np.isfinite(a), axis=1))[0][0]) + 2
        raise IdentificationError(f"{p}: line {row}: NaN or Inf")
    _check_commands(p, a[:, 1:5], lambda k: f"line {k + 2}: ")
    _check_grid(p, a[:, 0], "time must increase on a uniform grid")
    return Log(str(p), a[:, 0], a[:, 1:5], a[:, 5:8], hashlib.sha256(raw).hexdigest())


def _longest_uniform_run(t):
    """``(start, stop)`` of the longest run of samples one typical period apart."""
    dt = np.diff(t)
    period = np.median(dt)
    ok = np.abs(dt - period) <= 1e-3 * period + 1e-6
    best, start = (0, 1), 0
    for k, good in enumerate(np.append(ok, False)):
        if not good:
            if k + 1 - start > best[1] - best[0]:
                best = (start, k + 1)
            start = k + 1
    return best


def load_tlog(path, max_bytes=None):
    """A log from a ground-station tlog: HIGHRES_IMU gyro and ACTUATOR_OUTPUT_STATUS commands,
    paired on the firmware's ``time_usec`` (stream both at the control rate to identify:
    ``lqigdg gcs --stream HIGHRES_IMU=RATE --stream ACTUATOR_OUTPUT_STATUS=RATE``).

    The file is streamed (:class:`groundstation.tlog.TlogReader`, within ``max_bytes``, default
    its :data:`~groundstation.tlog.MAX_BYTES`) and at most :data:`MAX_SAMPLES` of each message are
    kept. The longest stretch where the pairs come at one steady period is used; a recording that
    also holds a stretch at other rates (streams changed during it), or that ends in a truncated
    packet, keeps its usable part and says so in :attr:`Log.notes`.

    Raises
    ------
    IdentificationError
        Naming the file: unreadable, over its byte budget, mostly noise, with more samples than
        :data:`MAX_SAMPLES`, without both message types, or too short.
    """
    from pymavlink.dialects.v20 import common

    from groundstation.tlog import MAX_BYTES, TlogError, TlogReader

    p = Path(path)
    imu, act = {}, {}
    wanted = {common.MAVLINK_MSG_ID_HIGHRES_IMU, common.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS}
    try:
        log = TlogReader(p, max_bytes=MAX_BYTES if max_bytes is None else max_bytes)
        for m in log.messages(wanted):
            if m.get_type() == "HIGHRES_IMU":
                imu[m.time_usec] = (m.xgyro, m.ygyro, m.zgyro)
            else:
                act[m.time_usec] = tuple(m.actuator[:4])
            if max(len(imu), len(act)) > MAX_SAMPLES:
                raise IdentificationError(
                    f"{p}: more than {MAX_SAMPLES} samples (over an hour at the control rate): split the recording"
                )
    except TlogError as e:
        raise IdentificationError(str(e)) from None
    except OSError as e:
        raise IdentificationError(f"{p}: cannot read: {e.strerror}") from None
    notes = []
    if log.truncated:
        notes.append(f"{p.name}: the recording ends in a truncated packet; the complete part is used")
    both = sorted(set(imu) & set(act))
    if len(both) < 2:
        raise IdentificationError(
            f"{p}: needs HIGHRES_IMU and ACTUATOR_OUTPUT_STATUS with matching time_usec "
            f"(found {len(imu)} and {len(act)}): stream both at the control rate"
        )
    t = np.array(both, dtype=float) * 1e-6
    a, b = _longest_uniform_run(t)
    if (a, b) != (0, len(t)):
        notes.append(
            f"{p.name}: {t[b - 1] - t[a]:.1f} s of {t[-1] - t[0]:.1f} s used, the longest stretch at one "
            f"rate ({1 / np.median(np.diff(t[a:b])):.4g} Hz)"
        )
    keep = both[a:b]
    t = t[a:b]
    if t[-1] - t[0] < MIN_SECONDS:
        raise IdentificationError(f"{p}: too short at one steady rate ({t[-1] - t[0]:.2f} s < {MIN_SECONDS} s)")
    cmd = np.array([act[k] for k in keep])
    _check_commands(p, cmd, lambda k: f"time_usec {keep[k]}: ")
    return Log(str(p), t, cmd, np.array([imu[k] for k in keep]), log.sha256, notes)
