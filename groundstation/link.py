"""A MAVLink link to the rig: pymavlink connection, heartbeats, loss detection, statistics, tlog.

One code path for scripts, the SITL driver and (later) the dashboard. Single-threaded: call
:meth:`Link.poll` often (it reads what arrived, records it, updates the store and sends the
1 Hz heartbeat) or :meth:`Link.wait_for` to block for a message.

Recording: every message received *and sent* goes to a .tlog in the standard format (an
8-byte big-endian microsecond timestamp before each raw packet), flushed on every write, so a
killed process loses at most the packet being written. This is done here rather than with
``mavutil``'s ``setup_logfile``, which records nothing on UDP links.
"""

import os
import socket
import stat
import struct
import time
from collections import deque
from dataclasses import dataclass, field

from pymavlink import mavutil

from .signature import verify_first
from .store import TelemetryStore

__all__ = ["Link", "LinkLostError", "LinkStats", "printable"]

HEARTBEAT_PERIOD = 1.0
LINK_LOSS_AFTER = 3.5  # s without a vehicle heartbeat (QGroundControl's rule)


NETWORK_SCHEMES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")


def _check_device(device):
    """A network address, or a path that is a serial (character) device: pymavlink's connection
    autodetection would *run* a path containing ``/bin/`` or ending in ``.elf``."""
    if str(device).startswith(NETWORK_SCHEMES):
        scheme, _, address = str(device).partition(":")
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise OSError(f"{device}: wants {scheme}:HOST:PORT with a port from 1 to 65535")
        return
    try:
        mode = os.stat(device).st_mode
    except OSError as e:
        raise OSError(f"cannot open {device}: {e.strerror}") from None
    if not stat.S_ISCHR(mode):
        raise OSError(f"{device} is neither a network address (udpin:HOST:PORT, tcp:HOST:PORT) nor a serial device")


def printable(text):
    """A vehicle's text made safe for a terminal: every control character (an escape sequence's
    ESC among them) shown as ``\\xNN`` instead of being sent to the operator's terminal."""
    return "".join(c if c.isprintable() else f"\\x{ord(c):02x}" for c in str(text))


class LinkLostError(RuntimeError):
    """Nothing arrived from the vehicle in time."""


@dataclass
class LinkStats:
    """Packets, losses from sequence numbers, and rate per message type."""

    received: int = 0
    sent: int = 0
    lost: int = 0
    bad_signature: int = 0  #: messages dropped for a missing or wrong signature
    per_type: dict = field(default_factory=dict)  #: type -> count
    first_time: float | None = None
    last_heartbeat: float | None = None
    _last_seq: dict = field(default_factory=dict)

    def count(self, msg, now):
        self.received += 1
        self.first_time = self.first_time or now
        t = msg.get_type()
        self.per_type[t] = self.per_type.get(t, 0) + 1
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        if key in self._last_seq:
            self.lost += (seq - self._last_seq[key] - 1) % 256
        self._last_seq[key] = seq
        if t == "HEARTBEAT":
            self.last_heartbeat = now

    def rates(self, now):
        """Messages per second of each type since the first packet."""
        span = max(now - (self.first_time or now), 1e-9)
        return {k: v / span for k, v in self.per_type.items()}


class Link:
    """A connection to one vehicle.

    Parameters
    ----------
    device : str
        ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, or a serial device.
    baud : int
        For serial devices.
    tlog : path, optional
        Record every packet received and sent.
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: everything sent is signed, and received messages that
        are unsigned or wrongly signed are dropped (counted in ``stats.bad_signature``).
    """

    def __init__(self, device, *, baud=921600, tlog=None, source_system=255, source_component=190, store=None,
                 signing_key=None):  # fmt: skip
        _check_device(device)
        self.conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                               source_component=source_component, dialect="common",
                                               autoreconnect=True)  # fmt: skip
        self.mav = self.conn.mav
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM:
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # bursts at 1 kHz wait in the kernel
        self.stats = LinkStats()
        self.store = store or TelemetryStore()
        self.target = (1, 1)
        self._next_hb = 0.0
        self.lost = False
        self.events = deque(maxlen=1000)  # (wall time, text): link lost / regained, STATUSTEXT; the newest kept
        self.listeners = []  # callables given every message received
        self._tlog = None
        if tlog is not None:
            try:
                self._tlog = open(tlog, "ab", buffering=0)
            except OSError as e:
                raise OSError(f"cannot open the telemetry log {tlog}: {e.strerror}") from None
        # record what we send: pymavlink calls this hook with each packed buffer
        self.mav.set_send_callback(self._on_send)
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("the signing key must be 32 bytes")
            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True, allow_unsigned_callback=None)
            verify_first(self.mav)  # pymavlink's own check advances the timestamp before it verifies

    # ---- recording ----------------------------------------------------------------------
    def _record(self, raw):
        if self._tlog is not None:
            usec = int(time.time() * 1e6)
            try:
                self._tlog.write(struct.pack(">Q", usec) + bytes(raw))
            except OSError as e:  # disk full, permissions: reported, not swallowed
                raise OSError(f"telemetry log write failed: {e.strerror}") from None

    def _on_send(self, msg, *_):
        self.stats.sent += 1
        self._record(msg.get_msgbuf())

    # ---- traffic ------------------------------------------------------------------------
    def _handle(self, msg):
        now = time.monotonic()
        if msg.get_type() == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                self.stats.bad_signature += 1
            return
        self._record(msg.get_msgbuf())
        self.stats.count(msg, now)
        self.store.add(msg)
        for fn in self.listeners:
            fn(msg)
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() != 190:
            self.target = (msg.get_srcSystem(), msg.get_srcComponent())
            if self.lost:
                self.lost = False
                self.events.append((now, "link regained"))
        elif t == "STATUSTEXT":
            self.events.append((now, printable(msg.text)))

    def poll(self):
        """Read everything that has arrived; send the heartbeat when due; check link loss."""
        out = []
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            self._handle(msg)
            out.append(msg)
        self._housekeeping()
        return out

    def _housekeeping(self):
        now = time.monotonic()
        if now >= self._next_hb:
            self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._next_hb = now + HEARTBEAT_PERIOD
        hb = self.stats.last_heartbeat
        if hb is not None and not self.lost and now - hb > LINK_LOSS_AFTER:
            self.lost = True
            self.events.append((now, "link lost"))

    def wait_for(self, predicate, timeout=5.0):
        """Block until a message satisfying ``predicate`` arrives; returns it.

        Raises
        ------
        LinkLostError
            If none arrives within ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.2, deadline - time.monotonic())))
            if msg is None:
                self._housekeeping()
                continue
            self._handle(msg)
            if predicate(msg):
                return msg
        raise LinkLostError(f"no matching message within {timeout:g} s")

    def close(self):
        self.conn.close()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
