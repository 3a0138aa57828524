"""The dashboard's data side: one thread owns the link (or a tlog replay), runs queued
commands and set-point profiles, and fills the thread-safe telemetry store.

The browser side never touches the link: it reads the store and :meth:`Backend.health`, and
queues commands with :meth:`Backend.submit`, whose outcome is reported as an event.
"""

import queue
import threading
import time
from collections import deque

from codegen.errors import LqigdgError

from . import commands
from .link import Link, LinkStats
from .store import TelemetryStore
from .tlog import MAX_BYTES, TlogError, TlogReader

__all__ = ["Backend", "Replay"]

GCS_COMPONENT = 190


class Replay:
    """A recorded .tlog played back into a store at ``speed`` times real time.

    It answers :meth:`poll` like a :class:`~groundstation.link.Link`; the messages the ground
    station itself sent (component 190) are skipped, commands are refused.
    """

    POLL_MAX = 2000  #: messages one poll plays: memory stays bounded at any speed

    def __init__(self, path, *, speed=1.0, store=None, max_bytes=MAX_BYTES):
        if not speed > 0:
            raise ValueError(f"replay speed must be positive, got {speed}")
        # streamed: memory does not grow with the file; TlogError (an OSError) names the path and the reason
        self._messages = TlogReader(path, max_bytes=max_bytes).messages()
        self.path, self.speed = str(path), float(speed)
        self.stats = LinkStats()
        self.store = store or TelemetryStore()
        self.events, self.listeners = deque(maxlen=1000), []
        self.lost, self.done, self.target = False, False, (1, 1)
        self.log_time = None  #: tlog timestamp (s) of the newest message played
        self._pending, self._origin = None, None

    def poll(self):
        """The messages due by now, at most :attr:`POLL_MAX` (the rest at the next call)."""
        now = time.monotonic()
        out = []
        while not self.done and len(out) < self.POLL_MAX:
            try:
                msg = self._pending or next(self._messages, None)
            except TlogError as e:  # what was played stays on the page; the rest is refused
                self.done = True
                self.events.append((now, f"replay of {self.path} stopped: {e}"))
                break
            self._pending = None
            if msg is None:
                self.done = True
                self.events.append((now, f"replay of {self.path} finished"))
                break
            if self._origin is None:
                self._origin = (now, msg._timestamp)
            if self._origin[0] + (msg._timestamp - self._origin[1]) / self.speed > now:
                self._pending = msg
                break
            self.log_time = msg._timestamp
            if msg.get_srcComponent() == GCS_COMPONENT:
                continue
            self.stats.count(msg, now)
            self.store.add(msg)
            if msg.get_type() == "STATUSTEXT":
                self.events.append((now, msg.text))
            out.append(msg)
        return out

    def close(self):
        self._messages.close()


class Backend:
    """Owns a :class:`Link` or :class:`Replay` in a thread of its own.

    Parameters
    ----------
    source : Link or Replay
    setpoint_rate : float
        Hz at which a running profile's set-point is sent (only when it changes, or every 0.5 s).
    """

    def __init__(self, source, *, setpoint_rate=20.0):
        self.source = source
        self.store = source.store
        self.replay = isinstance(source, Replay)
        self._queue = queue.Queue()
        self._events = deque(maxlen=1000)  # (wall time, text) of command outcomes and profile starts/stops
        self._profile = None  # (function, t0, duration, label)
        self._period = 1.0 / setpoint_rate
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-link", daemon=True)
        self.error = None  #: an exception that ended the link thread

    # ---- the link thread ----------------------------------------------------------------
    def start(self):
        self._thread.start()
        return self

    def _run(self):
        last_sp, next_sp = None, 0.0
        try:
            while not self._stop.is_set():
                self.source.poll()
                self._run_commands()
                now = time.monotonic()
                if self._profile is not None and now >= next_sp:
                    fn, t0, duration, label = self._profile
                    if now - t0 > duration:
                        self._profile = None
                        self.note(f"profile {label} finished")
                    else:
                        sp = fn(now - t0)
                        if last_sp is None or (sp != last_sp).any() or now - next_sp > 0.5:
                            commands.set_attitude(self.source, *sp, wait_echo=False)
                            last_sp = sp
                        next_sp = now + self._period
                time.sleep(0.001)
        except Exception as e:  # reported on the page and by stop(); the thread must not die silently
            self.error = e
            self.note(f"link thread stopped: {e}")

    def _run_commands(self):
        while True:
            try:
                label, fn = self._queue.get_nowait()
            except queue.Empty:
                return
            try:
                result = fn(self.source)
            except (commands.CommandRefusedError, commands.LinkLostError, ValueError, LqigdgError) as e:
                self.note(f"{label}: FAILED: {e}")
            else:
                self.note(f"{label}: ok" if result is None else f"{label}: {result}")

    def note(self, text):
        """Add an event of the page or the link thread (wall time, text)."""
        self._events.append((time.time(), text))

    # ---- the page's side ----------------------------------------------------------------
    def submit(self, label, fn):
        """Queue ``fn(link)`` for the link thread; its outcome becomes an event."""
        if self.replay:
            self.note(f"{label}: refused, this is a replay")
            return
        self._queue.put((label, fn))

    def start_profile(self, fn, duration, label):
        if self.replay:
            self.note(f"profile {label}: refused, this is a replay")
            return
        self._profile = (fn, time.monotonic(), float(duration), label)
        self.note(f"profile {label} started ({duration:g} s)")

    def stop_profile(self):
        if self._profile is not None:
            self._profile = None
            self.note("profile stopped")

    def events(self):
        """Every event so far, oldest first: ``(wall time, text)``."""
        mono_to_wall = time.time() - time.monotonic()
        link = [(t + mono_to_wall, text) for t, text in list(self.source.events)]
        return sorted(link + list(self._events))

    def health(self):
        """Heartbeat age (s), packets, losses, the link-lost flag and rates per message type (over the
        last seconds: a stream that stopped reads 0)."""
        now = time.monotonic()
        s = self.source.stats
        return {
            "heartbeat_age": None if s.last_heartbeat is None else now - s.last_heartbeat,
            "received": s.received,
            "sent": s.sent,
            "lost": s.lost,
            "link_lost": self.source.lost,
            "rates": s.recent_rates(now),
        }

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.source.close()


def open_source(
    connect=None, *, baud=921600, log=None, replay=None, speed=1.0, signing_key=None, max_log_bytes=MAX_BYTES
):
    """A :class:`Link` to ``connect``, or a :class:`Replay` of ``replay`` (within ``max_log_bytes``)."""
    if replay is not None:
        return Replay(replay, speed=speed, max_bytes=max_log_bytes)
    return Link(connect, baud=baud, tlog=log, signing_key=signing_key)
