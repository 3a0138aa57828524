"""Telemetry store: bounded ring buffers per message type and field, stamped with the
messages' own timestamps (``time_usec``, or ``time_boot_ms`` in µs), never decimated."""

from collections import deque

import numpy as np

__all__ = ["TelemetryStore"]


def _stamp(msg):
    d = msg.__dict__
    if "time_usec" in d:
        return int(d["time_usec"])
    if "time_boot_ms" in d:
        return int(d["time_boot_ms"]) * 1000
    return None


class TelemetryStore:
    """Per message type, the last ``capacity`` samples of every numeric field.

    Parameters
    ----------
    capacity : int
        Samples kept per type (the oldest are dropped first).
    """

    def __init__(self, capacity=60000):
        self.capacity = capacity
        self.buffers = {}  # type -> {"t": deque, field: deque}
        self.latest = {}

    def add(self, msg):
        t = msg.get_type()
        self.latest[t] = msg
        buf = self.buffers.get(t)
        fields = [f for f in msg.get_fieldnames() if isinstance(getattr(msg, f), int | float)]
        if buf is None:
            buf = {"t": deque(maxlen=self.capacity), **{f: deque(maxlen=self.capacity) for f in fields}}
            self.buffers[t] = buf
        buf["t"].append(_stamp(msg))
        for f in fields:
            if f in buf:
                buf[f].append(getattr(msg, f))

    def series(self, msg_type, field):
        """``(t_usec, values)`` arrays of one field (empty arrays if never seen)."""
        buf = self.buffers.get(msg_type)
        if buf is None or field not in buf:
            return np.array([]), np.array([])
        return np.array(buf["t"], dtype=float), np.array(buf[field], dtype=float)

    def __len__(self):
        return sum(len(b["t"]) for b in self.buffers.values())
