"""A MAVLink link to the rig: pymavlink connection, heartbeats, loss detection, statistics, tlog.

One code path for scripts, the SITL driver and the dashboard's backend. On ``udpin`` a reader
thread of its own receives and records every datagram as it arrives; decoding, the store, the
1 Hz heartbeat and every send happen in the caller's thread, in :meth:`Link.poll` (call it
often) or :meth:`Link.wait_for` (blocks for a message).

Recording: every message received *and sent* goes to a .tlog in the standard format (an
8-byte big-endian microsecond timestamp before each raw packet), flushed on every write, so a
killed process loses at most the packet being written. This is done here rather than with
``mavutil``'s ``setup_logfile``, which records nothing on UDP links.
"""

import ctypes
import errno
import os
import socket
import stat
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from pymavlink import mavutil

from .signature import verify_first
from .store import TelemetryStore

__all__ = ["Link", "LinkLostError", "LinkStats", "is_autopilot_heartbeat", "printable", "whole_frames"]

HEARTBEAT_PERIOD = 1.0
LINK_LOSS_AFTER = 3.5  # s without a vehicle heartbeat (QGroundControl's rule)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux: SO_RCVBUF past rmem_max, for root
DECODE_BACKLOG = 50_000  # datagrams waiting to be decoded, at most (about 5 s at 10 000 a second)


NETWORK_SCHEMES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")


def _network_address(device):
    """``(host, port)`` of ``scheme:HOST:PORT``; ``udpin:HOST:0`` listens on a port the kernel picks."""
    scheme, _, address = str(device).partition(":")
    host, _, port = address.rpartition(":")
    lowest = 0 if scheme == "udpin" else 1
    if not host or not port.isdigit() or not lowest <= int(port) < 65536:
        raise OSError(f"{device}: wants {scheme}:HOST:PORT with a port from 1 to 65535")
    return host, int(port)


def _check_device(device):
    """A network address, or a path that is a serial (character) device: pymavlink's connection
    autodetection would *run* a path containing ``/bin/`` or ending in ``.elf``."""
    if str(device).startswith(NETWORK_SCHEMES):
        _network_address(device)
        return
    try:
        mode = os.stat(device).st_mode
    except OSError as e:
        raise OSError(f"cannot open {device}: {e.strerror}") from None
    if not stat.S_ISCHR(mode):
        raise OSError(f"{device} is neither a network address (udpin:HOST:PORT, tcp:HOST:PORT) nor a serial device")


def _disconnect(sock):
    """Dissolve a UDP socket's association (connect to AF_UNSPEC): it hears every sender again."""
    libc = ctypes.CDLL(None, use_errno=True)
    unspec = (ctypes.c_ubyte * 16)()  # a sockaddr whose family is AF_UNSPEC (0)
    if libc.connect(sock.fileno(), unspec, ctypes.c_uint(16)) != 0 and ctypes.get_errno() != errno.EAFNOSUPPORT:
        raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))


def _refuse_if_bound(device):
    """Refuse a UDP port another program holds: pymavlink binds with SO_REUSEADDR, which would
    share it silently and split the vehicle's stream between two ground stations."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(_network_address(device))
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            raise OSError(f"{device}: address in use (another ground station holds the port?)") from None
        raise OSError(f"{device}: {e.strerror}") from None
    finally:
        probe.close()


def _checksum_holds(data, start, body_end, msgid):
    """MAVLink's CRC-16/MCRF4XX over a frame's header and payload and its message's CRC_EXTRA."""
    entry = mavutil.mavlink.mavlink_map.get(msgid)
    if entry is None or body_end + 2 > len(data):
        return False
    crc = mavutil.mavlink.x25crc(bytes(data[start + 1 : body_end]) + bytes((entry.crc_extra,)))
    return crc.crc == data[body_end] | data[body_end + 1] << 8


def whole_frames(data):
    """The MAVLink 1 and 2 frames of ``data`` that are whole, of a known message, and whose
    checksum holds, in order; a false start byte costs only itself (the scan goes on from the
    byte after it)."""
    out, i, n = [], 0, len(data)
    while i + 1 < n:
        if data[i] == 0xFD and i + 10 <= n:
            body_end = i + 10 + data[i + 1]
            size = body_end + 2 - i + (13 if data[i + 2] & 1 else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif data[i] == 0xFE and i + 6 <= n:
            body_end = i + 6 + data[i + 1]
            size = body_end + 2 - i
            msgid = data[i + 5]
        else:
            i += 1
            continue
        if i + size <= n and _checksum_holds(data, i, body_end, msgid):
            out.append(bytes(data[i : i + size]))
            i += size
        else:
            i += 1
    return out


def is_autopilot_heartbeat(msg):
    """A HEARTBEAT from a vehicle's autopilot: not a ground station's, not from a component that
    is no autopilot (MAV_AUTOPILOT_INVALID)."""
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.get_srcComponent() != 190
        and msg.type != mavutil.mavlink.MAV_TYPE_GCS
        and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID
    )


def printable(text):
    """A vehicle's text made safe for a terminal: every control character (an escape sequence's
    ESC among them) shown as ``\\xNN`` instead of being sent to the operator's terminal."""
    return "".join(c if c.isprintable() else f"\\x{ord(c):02x}" for c in str(text))


class LinkLostError(RuntimeError):
    """Nothing arrived from the vehicle in time."""


RATE_WINDOW = 2.0  #: seconds over which the dashboard's message rates are measured


@dataclass
class LinkStats:
    """Packets, losses from sequence numbers, and rate per message type."""

    received: int = 0
    sent: int = 0
    lost: int = 0
    bad_signature: int = 0  #: messages dropped for a missing or wrong signature
    foreign: int = 0  #: udpin: datagrams dropped for coming from another address than the vehicle's
    undecoded: int = 0  #: udpin: datagrams recorded but dropped undecoded (decoding fell behind)
    per_type: dict = field(default_factory=dict)  #: type -> count
    first_time: float | None = None
    last_heartbeat: float | None = None  #: the vehicle's (its autopilot's), not any sender's
    _last_seq: dict = field(default_factory=dict)
    _snapshots: list = field(default_factory=list)

    def count(self, msg, now):
        self.received += 1
        if self.first_time is None:
            self.first_time = now
        t = msg.get_type()
        self.per_type[t] = self.per_type.get(t, 0) + 1
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        if key in self._last_seq:
            self.lost += (seq - self._last_seq[key] - 1) % 256
        self._last_seq[key] = seq

    def rates(self, now):
        """Messages per second of each type since the first packet."""
        span = max(now - (now if self.first_time is None else self.first_time), 1e-9)
        return {k: v / span for k, v in self.per_type.items()}

    def recent_rates(self, now, window=RATE_WINDOW):
        """Messages per second of each type over about the last ``window`` seconds, 0 for a type
        that stopped: each call keeps a snapshot of the counts, the rate is against the newest
        snapshot at least ``window`` old (or the oldest kept)."""
        self._snapshots.append((now, dict(self.per_type)))
        while len(self._snapshots) > 2 and self._snapshots[1][0] <= now - window:
            self._snapshots.pop(0)
        then, counts = self._snapshots[0]
        if now - then <= 0:
            return dict.fromkeys(self.per_type, 0.0)
        return {k: (v - counts.get(k, 0)) / (now - then) for k, v in self.per_type.items()}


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

    def __init__(
        self, device, *, baud=921600, tlog=None, source_system=255, source_component=190, store=None, signing_key=None
    ):
        _check_device(device)
        if str(device).startswith("udpin:"):
            _refuse_if_bound(device)
        self.conn = mavutil.mavlink_connection(
            device,
            baud=baud,
            source_system=source_system,
            source_component=source_component,
            dialect="common",
            autoreconnect=True,
        )
        self.mav = self.conn.mav
        self.vehicle_address = None  #: udpin: the address the vehicle's first message came from
        self._datagram_from = None
        self._reader = None
        self._tlog_lock = threading.Lock()
        self._tlog_usec = 0  # the last stamp written: a log's stamps never go back, even if the clock does
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM:
            try:  # bursts (and floods) wait in the kernel; past rmem_max where the process may
                port.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 1 << 24)
            except OSError:
                port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        self.stats = LinkStats()
        self.store = store or TelemetryStore()
        self.target = (1, 1)
        self._next_hb = 0.0
        self.lost = False
        self.events = deque(maxlen=1000)  # (wall time, text): link lost / regained, STATUSTEXT; the newest kept
        self.listeners = []  # callables given every message received
        self._tlog = None
        if tlog is not None:
            if os.path.isfile(tlog) and os.path.getsize(tlog) > 0:
                self.conn.close()
                raise OSError(
                    f"the telemetry log {tlog} already holds a recording: a new one never goes into it "
                    "(choose another name)"
                )
            try:
                self._tlog = open(tlog, "ab", buffering=0)
            except OSError as e:
                raise OSError(f"cannot open the telemetry log {tlog}: {e.strerror}") from None
        # record what we send: pymavlink calls this hook with each packed buffer
        self.mav.set_send_callback(self._on_send)
        self._write_lock = threading.Lock()  # the link's own sends and forwarded ones never interleave
        raw_write = self.conn.write

        def write(buf):
            with self._write_lock:
                return raw_write(buf)

        self.conn.write = write
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("the signing key must be 32 bytes")
            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True, allow_unsigned_callback=None)
            verify_first(self.mav)  # pymavlink's own check advances the timestamp before it verifies
        if getattr(self.conn, "udp_server", False):
            self._start_reader()

    @property
    def local_port(self):
        """The local port of a network link (the one the kernel picked for ``udpin:HOST:0``)."""
        return self.conn.port.getsockname()[1]

    # ---- udpin: a reader thread records every datagram, the parser decodes at its own pace ------
    def _start_reader(self):
        """Raw recording apart from decoding: a thread reads the socket as fast as datagrams come,
        writes each of the vehicle's to the tlog, and queues it; pymavlink's parser takes them from
        the queue. Decoding may fall behind (the oldest undecoded are dropped, ``stats.undecoded``);
        the recording does not."""
        self._datagrams = deque(maxlen=DECODE_BACKLOG)
        self._arrived = threading.Event()
        self._closing = False
        self._reader_error = None
        self.conn.recv = self._next_datagram
        self.conn.select = self._arrived.wait
        self._reader = threading.Thread(target=self._read_datagrams, name="lqigdg-udp-reader", daemon=True)
        self._reader.start()

    def _read_datagrams(self):
        port = self.conn.port
        port.settimeout(0.2)
        while not self._closing:
            try:
                data, addr = port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
            except TimeoutError:
                continue
            except OSError as e:
                if self._closing:
                    return
                if e.errno == errno.ECONNREFUSED:
                    continue
                self._reader_error = f"the link's socket failed: {e.strerror}"
                self._arrived.set()
                return
            if addr != self.vehicle_address and self.vehicle_address is not None and not self.lost:
                self.stats.foreign += 1  # answered by no one, recorded by no one
                continue
            try:
                self._record_datagram(data)
            except OSError as e:  # "telemetry log write failed: No space left on device"
                self._reader_error = str(e)
                self._arrived.set()
                return
            if len(self._datagrams) == self._datagrams.maxlen:
                self.stats.undecoded += 1
            self._datagrams.append((data, addr))
            self._arrived.set()

    def pending(self):
        """The datagrams received and recorded but not decoded yet, oldest first (raw bytes).

        Empty unless the link reads datagrams (udpin). :meth:`poll` decodes them in this order.
        """
        if self._reader is None:
            return []
        return [data for data, _ in list(self._datagrams)]

    def backlog(self):
        """How many recorded datagrams wait to be decoded (0 unless the link reads datagrams)."""
        return 0 if self._reader is None else len(self._datagrams)

    def _next_datagram(self, n=None):
        """pymavlink's ``recv`` on udpin: the next queued datagram (b"" when none is waiting).

        Until the vehicle's first message the ground station talks to no one, then to that
        address alone; datagrams from any other address are dropped by the reader (pymavlink
        answers every address that ever sent one). Once the link is lost, the next vehicle to
        speak (a restarted one) is taken instead."""
        if self._reader_error is not None:
            raise OSError(self._reader_error)
        try:
            data, addr = self._datagrams.popleft()
        except IndexError:
            self._arrived.clear()
            if self._datagrams:  # one arrived between the pop and the clear
                self._arrived.set()
            return b""
        self._datagram_from = addr
        return data

    def _record_datagram(self, data):
        """Each whole MAVLink frame of a datagram whose checksum holds, behind one timestamp (the
        tlog's format); anything else in it is not recorded, so the log stays readable whatever a
        flood sends."""
        for frame in whole_frames(data):
            self._record(frame)

    # ---- recording ----------------------------------------------------------------------
    def _record(self, raw):
        if self._tlog is not None:
            try:
                with self._tlog_lock:  # stamped under the lock: the reader and the sender write in turn, in order
                    usec = self._tlog_usec = max(int(time.time() * 1e6), self._tlog_usec)
                    self._tlog.write(struct.pack(">Q", usec) + bytes(raw))
            except OSError as e:  # disk full, permissions: reported, not swallowed
                raise OSError(f"telemetry log write failed: {e.strerror}") from None

    def send_raw(self, data):
        """Whole MAVLink frames (a forwarded peer's datagram) to the vehicle, recorded as sent."""
        self._record_datagram(data)
        self.conn.write(bytes(data))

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
        if self._reader is None:  # on udpin the reader recorded the datagram already
            self._record(msg.get_msgbuf())
        self.stats.count(msg, now)
        self.store.add(msg)
        for fn in self.listeners:
            fn(msg)
        t = msg.get_type()
        vehicle_beat = is_autopilot_heartbeat(msg)
        searching = (self.vehicle_address is None or self.lost) and self._datagram_from is not None
        if searching and not vehicle_beat:  # answered, as pymavlink answers every sender, but not locked onto
            self.conn.clients.add(self._datagram_from)
        if searching and vehicle_beat:
            # the vehicle's first heartbeat (correctly signed, if signing): whoever else spoke first is not it
            self.vehicle_address = self._datagram_from
            self.conn.clients = {self._datagram_from}
            self.conn.clients_last_alive = {self._datagram_from: time.time()}
            if self._reader is not None and not self._closing:  # the kernel now drops every other sender's datagrams
                self.conn.port.connect(self.vehicle_address)
        if vehicle_beat and (self.vehicle_address is None or self._datagram_from == self.vehicle_address):
            self.stats.last_heartbeat = now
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
            if self._reader is not None:
                _disconnect(self.conn.port)  # hear whoever speaks next: a restarted vehicle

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
        if self._reader is not None:
            self._closing = True
            self._reader.join(timeout=1.0)
        self.conn.close()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
