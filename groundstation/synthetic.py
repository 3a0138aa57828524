"""A synthetic vehicle: HIGHRES_IMU and ATTITUDE at a chosen rate, HEARTBEAT at 1 Hz, over UDP.

For the ingest benchmark and tests, and for trying a ground station with no rig::

    python -m groundstation.synthetic --port 14550 --rate 1000 --duration 10
"""

import argparse
import math
import socket
import time

from pymavlink.dialects.v20 import common as mav

__all__ = ["send_stream"]


def send_stream(port, rate, duration, host="127.0.0.1"):
    """Send ``rate`` HIGHRES_IMU + ATTITUDE pairs per second for ``duration`` s, paced in 1 ms slots.

    Returns
    -------
    int
        Pairs sent (``round(rate * duration)``).
    """
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
    total = round(rate * duration)

    def put(msg):
        sock.sendto(msg.pack(m), (host, port))
        m.seq = (m.seq + 1) % 256  # pack() alone does not advance the sequence number

    t0 = time.monotonic()
    sent, next_hb = 0, t0
    while sent < total:
        now = time.monotonic()
        if now >= next_hb:
            put(mav.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3))
            next_hb += 1.0
        due = min(total, int((now - t0) * rate) + 1)
        while sent < due:
            t_us = int(sent * 1e6 / rate)
            x = math.sin(2 * math.pi * sent / rate)
            imu = mav.MAVLink_highres_imu_message(
                t_us, 0.1 * x, 0.0, -9.81, x, 0.5 * x, 0.0, 0.2, 0.0, 0.4, 0, 0, 0, 0, 0x1FFF, 0
            )
            att = mav.MAVLink_attitude_message(t_us // 1000, 0.1 * x, 0.05 * x, 0.0, x, 0.5 * x, 0.0)
            put(imu)
            put(att)
            sent += 1
        time.sleep(max(0.0, t0 + sent / rate - time.monotonic()))
    sock.close()
    return sent


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=14550)
    p.add_argument("--rate", type=float, default=1000.0, help="pairs per second")
    p.add_argument("--duration", type=float, default=10.0, help="seconds")
    a = p.parse_args(argv)
    print(send_stream(a.port, a.rate, a.duration, a.host))


if __name__ == "__main__":
    main()
