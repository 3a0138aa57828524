"""The simulator's ground station on the firmware's ground-station link.

It is the ground-station library's :class:`~groundstation.link.Link` and commands (one code path
for scripts and people), with every failure raised as a :class:`LockstepError` that says how the
firmware ended, if it did.
"""

from pymavlink.dialects.v20 import common as mavlink2

from groundstation import commands
from groundstation.link import Link, LinkLostError

__all__ = ["LockstepError", "SimGroundStation"]


class LockstepError(RuntimeError):
    """The firmware did not answer in time, or answered out of step."""


class SimGroundStation:
    """The ground-station side of one SITL or HIL flight.

    Parameters
    ----------
    device : str
        The link's pymavlink device (``udpin:127.0.0.1:PORT``, or the socket a UART is served on).
    tlog, signing_key
        As :class:`~groundstation.link.Link` takes them.
    timeout : float
        Seconds to wait for any answer.
    exit_note : callable
        ``exit_note()`` gives the text that says how the firmware ended ("" while it runs).
    """

    def __init__(self, device, *, tlog, signing_key, timeout, exit_note):
        self.timeout = timeout
        self._exit_note = exit_note
        self.telemetry = []  # every message the firmware sent to the ground station, in order
        self.link = Link(device, tlog=tlog, signing_key=signing_key)
        self.link.listeners.append(self.telemetry.append)

    def wait_for(self, want):
        """Wait for a message satisfying ``want`` (everything read is kept)."""
        try:
            return self.link.wait_for(want, self.timeout)
        except LinkLostError:
            raise LockstepError(f"no answer from the firmware on the ground-station link{self._exit_note()}") from None

    def send(self, msg):
        self.link.mav.send(msg)

    def send_raw(self, data):
        """Raw bytes to the firmware's ground-station port from the ground station's own address:
        what an attacker who spoofs that address can send (the firmware hears no other address)."""
        self.link.conn.port.sendto(bytes(data), next(iter(self.link.conn.clients)))

    def drain(self):
        """Collect the telemetry that has arrived (non-blocking)."""
        self.link.poll()

    def arm(self, arm=True):
        try:
            commands.arm(self.link, arm, timeout=self.timeout)
        except commands.CommandRefusedError as e:
            raise LockstepError(str(e)) from None
        except LinkLostError:
            raise LockstepError(f"no answer to the arming command{self._exit_note()}") from None

    def set_attitude(self, roll, pitch, yaw):
        """SET_ATTITUDE_TARGET; waits for the echo."""
        try:  # the echo, not one of the streamed ATTITUDE_TARGETs still on their way
            return commands.set_attitude(self.link, roll, pitch, yaw, timeout=self.timeout)
        except LinkLostError:
            raise LockstepError(f"no set-point echo from the firmware{self._exit_note()}") from None
        except commands.CommandRefusedError as e:
            raise LockstepError(str(e)) from None

    def heartbeat(self):
        """A ground-station HEARTBEAT now: in lockstep the link's 1 Hz wall-clock beat is not 1 Hz of firmware time."""
        self.link.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def firmware_port(self):
        """The UDP port the firmware's ground-station socket sends from (and listens on)."""
        return next(iter(self.link.conn.clients))[1]

    def close(self):
        self.link.close()
