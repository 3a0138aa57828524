"""One link that carries both the simulator's and the ground station's messages.

A board with a single UART (the micro:bit's, a NUCLEO's ST-LINK port) talks to the simulator
and the ground station on one byte stream, as PX4's HIL over USB does. The relay reads that
stream in a thread: HIL_ACTUATOR_CONTROLS go to the simulator's driver (:attr:`controls`),
every other message goes, one frame per datagram, to the ground station's UDP address; what the
ground station sends back is written into the stream. Writes from both sides are whole frames
under one lock. The stream is a TCP socket to QEMU in lockstep (:func:`socket_reader`) or a
serial line in real time (:class:`hil.sim.serial_hil.SerialHil`).
"""

import queue
import select
import socket
import threading

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["SharedLinkRelay", "socket_reader"]


def socket_reader(sock):
    """``read()`` of a connected socket for :class:`SharedLinkRelay`: EOFError once it closes."""

    def read():
        data = sock.recv(4096)
        if not data:
            raise EOFError("the board closed the link")
        return data

    return read


class SharedLinkRelay:
    """Relay the stream behind ``fd`` (``read()`` returns what arrived, ``write(data)`` sends)
    between the simulator's driver and a ground station at UDP ``gcs`` (host, port).

    ``controls`` receives each HIL_ACTUATOR_CONTROLS, and ``None`` once the stream failed
    (:attr:`error` says how); ``forwarded`` counts the datagrams passed each way.
    """

    def __init__(self, fd, read, write, gcs):
        self.fd, self._read, self._write, self.gcs = fd, read, write, gcs
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.controls = queue.Queue()
        self.forwarded = {"to_gcs": 0, "from_gcs": 0}
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.error = None
        self._thread = threading.Thread(target=self._route, name="shared-link-relay", daemon=True)
        self._thread.start()

    def send(self, data):
        """Bytes for the board (whole frames)."""
        with self._lock:
            self._write(data)

    def _fail(self, why):
        if not self._stop.is_set():
            self.error = why
            self.controls.put(None)

    def _route(self):
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.fd, self.udp], [], [], 0.05)
                if self.fd in ready:
                    for m in self._parser.parse_buffer(self._read()) or []:
                        if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                            self.controls.put(m)
                        elif m.get_type() != "BAD_DATA":
                            self.udp.sendto(m.get_msgbuf(), self.gcs)
                            self.forwarded["to_gcs"] += 1
                if self.udp in ready:
                    data, _ = self.udp.recvfrom(65535)
                    self.send(data)
                    self.forwarded["from_gcs"] += 1
            except EOFError as e:
                self._fail(str(e))
                return
            except OSError as e:  # serial.SerialException is one
                self._fail(f"the shared link failed: {e.strerror or e}")
                return

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.udp.close()
