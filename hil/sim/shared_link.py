"""One link that carries both the simulator's and the ground station's messages, in lockstep.

A board with a single UART (the micro:bit's, a NUCLEO's ST-LINK port) talks to the simulator
and the ground station on one byte stream, as PX4's HIL over USB does. The relay reads that
stream in a thread: HIL_ACTUATOR_CONTROLS go to the lockstep driver, every other message goes,
one frame per datagram, to the ground station's UDP port; what the ground station sends back
is written into the stream. Writes from both sides are whole frames under one lock.
"""

import queue
import select
import socket
import threading

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["SharedLinkRelay"]


class SharedLinkRelay:
    """Relay ``stream`` (a connected socket) between the lockstep driver and a ground station
    listening on UDP ``127.0.0.1:gcs_port``."""

    def __init__(self, stream, gcs_port):
        self.stream = stream
        self.gcs = ("127.0.0.1", gcs_port)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.controls = queue.Queue()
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
            self.stream.sendall(data)

    def _route(self):
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.stream, self.udp], [], [], 0.05)
                if self.stream in ready:
                    data = self.stream.recv(4096)
                    if not data:
                        self.error = "the board closed the link"
                        self.controls.put(None)
                        return
                    for m in self._parser.parse_buffer(data) or []:
                        if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                            self.controls.put(m)
                        elif m.get_type() != "BAD_DATA":
                            self.udp.sendto(m.get_msgbuf(), self.gcs)
                if self.udp in ready:
                    data, _ = self.udp.recvfrom(65535)
                    self.send(data)
            except OSError as e:
                if not self._stop.is_set():
                    self.error = f"the shared link failed: {e.strerror}"
                    self.controls.put(None)
                return

    def close(self):
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.udp.close()
