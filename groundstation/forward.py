"""Forwarding the vehicle's link to other ground stations (MAVProxy's ``--out``).

Every message the vehicle sends is passed on, as received (signature included), to each peer;
what a peer sends goes to the vehicle unchanged, so a signed vehicle still refuses a peer
without the key. Each peer's socket is connected: the kernel binds it to the address the route
to the peer leaves from (127.0.0.1 for a local one) and delivers datagrams from that peer only.
"""

import select
import socket
import threading

__all__ = ["Forwarder"]


class Forwarder:
    """Forward ``link`` to UDP ``peers`` (``[(host, port), …]``) until :meth:`close`.

    ``to_peers`` and ``from_peers`` count the datagrams passed each way.
    """

    def __init__(self, link, peers):
        self.link = link
        self.socks = []
        for host, port in peers:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.connect((host, port))
            except OSError as e:
                s.close()
                self.close()
                raise OSError(f"cannot forward to {host}:{port}: {e.strerror}") from None
            self.socks.append(s)
        self.to_peers = self.from_peers = 0
        self._closing = False
        link.listeners.append(self._to_peers)
        self._thread = threading.Thread(target=self._from_peers, name="lqigdg-forward", daemon=True)
        self._thread.start()

    def _to_peers(self, msg):
        buf = msg.get_msgbuf()
        for s in self.socks:
            try:
                s.send(buf)
                self.to_peers += 1
            except OSError:  # a peer not listening (yet): ICMP refused, try again with the next message
                pass

    def _from_peers(self):
        while not self._closing:
            ready, _, _ = select.select(self.socks, [], [], 0.2)
            for s in ready:
                try:
                    data = s.recv(65535)
                except OSError:
                    continue
                self.link.send_raw(data)
                self.from_peers += 1

    def close(self):
        self._closing = True
        if getattr(self, "_thread", None) is not None:
            self._thread.join(timeout=1.0)
        if self._to_peers in self.link.listeners:
            self.link.listeners.remove(self._to_peers)
        for s in self.socks:
            s.close()
