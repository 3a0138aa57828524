"""HIL over one serial line: a real board (or QEMU on a pty) in real time.

The board's one link carries both the simulator's and the ground station's traffic, as PX4's
HIL over USB does. :class:`~hil.sim.shared_link.SharedLinkRelay` reads the line: HIL_ACTUATOR_CONTROLS
go to the plant, everything else is forwarded as UDP datagrams to the ground station (``lqigdg gcs``,
QGroundControl, MAVProxy), whose answers are written back to the line.
"""

import queue
import time

import numpy as np
import serial

from .codec import SIM_COMPID, SIM_SYSID, hil_sensor_frame
from .lockstep import LockstepError, fly_realtime
from .shared_link import SharedLinkRelay

__all__ = ["SerialHil"]


class SerialHil:
    """A board on ``device`` at ``baud``, its ground-station traffic forwarded to ``gcs``.

    Parameters
    ----------
    device : str
        Serial device (``/dev/ttyACM0``, or a pty).
    gcs : (host, port)
        Where the board's telemetry goes; the ground station answers to our local port.
    """

    def __init__(self, device, baud=921600, gcs=("127.0.0.1", 14550), timeout=2.0):
        try:
            self.ser = serial.Serial(device, baud, timeout=0)
        except (serial.SerialException, OSError) as e:
            raise LockstepError(f"cannot open {device}: {e}") from None
        self.device, self.timeout, self.gcs = device, timeout, gcs
        self.seq = -1
        self.relay = SharedLinkRelay(self.ser.fileno(), lambda: self.ser.read(4096), self.ser.write, gcs)

    def step(self, time_usec, gyro, accel, mag, encoder=0):
        """Send one HIL_SENSOR and wait for the HIL_ACTUATOR_CONTROLS that answers it."""
        self.seq += 1
        self.relay.send(hil_sensor_frame(self.seq, SIM_SYSID, SIM_COMPID, time_usec, gyro, accel, mag, encoder))
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                m = self.relay.controls.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise LockstepError(f"no HIL_ACTUATOR_CONTROLS from {self.device} for time_usec {time_usec}") from None
            if m is None:
                raise LockstepError(
                    f"no HIL_ACTUATOR_CONTROLS from {self.device} for time_usec {time_usec}: {self.relay.error}"
                )
            if m.time_usec == int(time_usec):
                return np.array(m.controls[:4], dtype=float)

    def run_realtime(self, spec, duration, plant_opts, x0=(0, 0, 0, 0, 0, 0), history=None, stop=None):
        """Fly paced to the wall clock for ``duration`` s, or until the event ``stop`` is set; returns
        the plant's true ``[t, φ, θ, ψ]`` rows (the last ``history`` seconds, None: all) and the worst
        lag (s)."""
        return fly_realtime(self, spec, duration, plant_opts, x0, stop, history=history)

    def close(self):
        self.relay.close()
        self.ser.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
