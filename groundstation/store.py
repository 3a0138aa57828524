"""Telemetry store: bounded ring buffers per message type and field, stamped with the
messages' own timestamps (``time_usec``, or ``time_boot_ms`` in µs), never decimated.

Thread-safe: the link thread adds while the dashboard reads windows. Array fields (a
quaternion, ``actuator[32]``) are kept element-wise as ``field0``, ``field1``, ….
``DEBUG_VECT`` is keyed by its name, as ``DEBUG_VECT.INTEG``.
"""

import threading
import time

import numpy as np

__all__ = ["TelemetryStore", "minmax_decimate"]


def _stamp(d):
    if "time_usec" in d:
        return int(d["time_usec"])
    if "time_boot_ms" in d:
        return int(d["time_boot_ms"]) * 1000
    return np.nan


def _numeric(msg):
    """``(names, values)`` of a message's numeric fields, arrays flattened."""
    names, values = [], []
    for f in msg.get_fieldnames():
        v = getattr(msg, f)
        if isinstance(v, bool | int | float):
            names.append(f)
            values.append(v)
        elif isinstance(v, list | tuple) and v and isinstance(v[0], int | float):
            names += [f"{f}{i}" for i in range(len(v))]
            values += list(v)
    return names, values


def _key(msg):
    t = msg.get_type()
    return f"DEBUG_VECT.{msg.name}" if t == "DEBUG_VECT" else t


class _Ring:
    """Up to ``capacity`` rows of ``[t, field…]`` in one float64 array, the newest at ``n - 1``.

    It starts small and doubles while it has not wrapped, as far as its store's byte budget
    allows; from then on the oldest rows give way.
    """

    START_ROWS = 64

    def __init__(self, names, capacity):
        self.col = {"t": 0, **{f: i + 1 for i, f in enumerate(names)}}
        self.capacity = capacity
        self.data = np.full((min(self.START_ROWS, capacity), len(names) + 1), np.nan)
        self.n = 0  # rows ever written

    @property
    def nbytes(self):
        return self.data.nbytes

    def growth(self):
        """Bytes the next doubling would add (0: full size, or wrapped already)."""
        rows = len(self.data)
        if self.n < rows or rows >= self.capacity:
            return 0
        return (min(2 * rows, self.capacity) - rows) * self.data.shape[1] * self.data.itemsize

    def grow(self):
        rows = len(self.data)
        more = np.full((min(2 * rows, self.capacity) - rows, self.data.shape[1]), np.nan)
        self.data = np.concatenate([self.data, more])

    def append(self, row):
        self.data[self.n % len(self.data)] = row
        self.n += 1

    def last(self, count, names):
        cap = len(self.data)
        count = min(count, self.n, cap)
        idx = np.arange(self.n - count, self.n) % cap
        cols = [self.col[f] for f in names]
        return self.data[np.ix_(idx, cols)]


class TelemetryStore:
    """Per message type, the last samples of every numeric field, within a byte budget.

    Parameters
    ----------
    capacity : int
        Samples kept per type at most (the oldest are dropped first).
    max_keys : int
        Distinct keys kept: a peer inventing DEBUG_VECT names cannot grow memory without bound;
        messages under further keys are counted in ``dropped_keys`` and not stored.
    max_bytes : int
        Memory of all the rings together. A ring starts at 64 rows and doubles as its samples
        arrive, up to ``capacity``, while the budget allows; one that cannot grow keeps its
        newest rows. A flood of new message types therefore costs kilobytes, not gigabytes.
    """

    def __init__(self, capacity=60000, max_keys=256, max_bytes=256 << 20):
        self.capacity = capacity
        self.max_keys = max_keys
        self.max_bytes = max_bytes
        self.nbytes = 0  #: bytes held by the rings
        self.dropped_keys = 0
        self._rings = {}
        self.latest = {}  #: key -> the newest message
        self.arrived = {}  #: key -> wall time (time.time) the newest message arrived
        self._lock = threading.Lock()

    def add(self, msg):
        key = _key(msg)
        names, values = _numeric(msg)
        with self._lock:
            ring = self._rings.get(key)
            if ring is None:
                ring = _Ring(names, self.capacity)
                if len(self._rings) >= self.max_keys or self.nbytes + ring.nbytes > self.max_bytes:
                    self.dropped_keys += 1
                    return
                self._rings[key] = ring
                self.nbytes += ring.nbytes
            extra = ring.growth()
            if extra and self.nbytes + extra <= self.max_bytes:
                ring.grow()
                self.nbytes += extra
            self.latest[key] = msg
            self.arrived[key] = time.time()
            ring.append([_stamp(msg.__dict__), *values])

    def count(self, key):
        """Samples ever stored under ``key`` (including those since dropped)."""
        ring = self._rings.get(key)
        return 0 if ring is None else ring.n

    def window(self, key, fields, count=None):
        """The newest ``count`` rows (all kept if None) as ``(t_usec, {field: values})``."""
        with self._lock:
            ring = self._rings.get(key)
            if ring is None or any(f not in ring.col for f in fields):
                return np.array([]), {f: np.array([]) for f in fields}
            block = ring.last(self.capacity if count is None else count, ["t", *fields])
        return block[:, 0], {f: block[:, i + 1] for i, f in enumerate(fields)}

    def since(self, key, fields, seen):
        """Rows written after the first ``seen`` (still kept), atomically with their count.

        Returns
        -------
        (n, t_usec, {field: values})
            ``n`` is the number of rows ever written: pass it as ``seen`` next time.
        """
        with self._lock:
            ring = self._rings.get(key)
            if ring is None or any(f not in ring.col for f in fields):
                return seen, np.array([]), {f: np.array([]) for f in fields}
            n = ring.n
            block = ring.last(n - seen, ["t", *fields])
        return n, block[:, 0], {f: block[:, i + 1] for i, f in enumerate(fields)}

    def series(self, key, field):
        """``(t_usec, values)`` arrays of one field (empty arrays if never seen)."""
        t, v = self.window(key, [field])
        return t, v[field]

    def keys(self):
        with self._lock:
            return list(self._rings)

    def __len__(self):
        with self._lock:
            return sum(min(r.n, len(r.data)) for r in self._rings.values())


def minmax_decimate(t, y, buckets):
    """Reduce samples to at most ``2 * buckets`` points that keep every bucket's extremes.

    Consecutive samples are grouped into ``buckets`` buckets of equal count. Each bucket gives
    two points, at the times of its first and last sample, holding its minimum and maximum in
    the order they occur, so a one-sample spike stays on the plot at any zoom. The columns of
    a 2-D ``y`` share the output times (one data source for several lines).

    Parameters
    ----------
    t : (n,) array
    y : (n,) or (n, k) array
    buckets : int

    Returns
    -------
    (t_out, y_out) : ndarray
        The input itself when it has no more than ``2 * buckets`` samples.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    n = len(t)
    if n <= 2 * buckets:
        return t, y
    flat = y.ndim == 1
    y2 = y[:, None] if flat else y
    size = -(-n // buckets)  # samples per bucket, rounded up
    starts = np.arange(0, n, size)
    ends = np.minimum(starts + size, n) - 1
    lo_v = np.minimum.reduceat(y2, starts, axis=0)
    hi_v = np.maximum.reduceat(y2, starts, axis=0)
    # which extreme comes first: compare the positions of the first min and the first max
    idx = np.arange(n)[:, None]
    big = n + 1
    pos_lo = np.minimum.reduceat(
        np.where(y2 == np.repeat(lo_v, np.diff(np.append(starts, n)), axis=0), idx, big), starts, axis=0
    )
    pos_hi = np.minimum.reduceat(
        np.where(y2 == np.repeat(hi_v, np.diff(np.append(starts, n)), axis=0), idx, big), starts, axis=0
    )
    lo_first = pos_lo <= pos_hi
    first = np.where(lo_first, lo_v, hi_v)
    second = np.where(lo_first, hi_v, lo_v)
    t_out = np.stack([t[starts], t[ends]], axis=1).ravel()
    y_out = np.stack([first, second], axis=1).reshape(-1, y2.shape[1])
    return t_out, (y_out[:, 0] if flat else y_out)
