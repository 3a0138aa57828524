"""MAVLink lockstep SITL: the simulator owns the clock, the firmware runs as its own process.

The simulator listens on TCP (PX4's port 4560 by default), sends HIL_SENSOR, waits for the
HIL_ACTUATOR_CONTROLS carrying the same ``time_usec``, steps the plant, repeats. Set-points
and arming travel on the ground-station UDP link, and each waits for its echo
(ATTITUDE_TARGET, COMMAND_ACK), so a run is deterministic. Teardown closes the sockets and
ends the firmware process even on an error or Ctrl-C.
"""

import queue
import socket
import time

import numpy as np

from . import lockstep_runs
from .codec import SIM_COMPID, SIM_SYSID, ControlsReader, hil_sensor_frame
from .firmware_process import FirmwareProcess, share_one_cpu
from .plant import Plant
from .shared_link import SharedLinkRelay, socket_reader
from .sim_gcs import LockstepError, SimGroundStation

__all__ = ["LockstepError", "MavlinkSitl", "fly_realtime", "plant_reading"]


def plant_reading(plant):
    """``(time_usec, gyro, accel, mag, encoder)`` of the plant now: its raw counts back to SI, as
    HIL_SENSOR carries them, and the yaw encoder's count (0 without one).

    ``time_usec`` is the plant's time plus 1 µs, so the first sample is not at 0.
    """
    s = plant.spec.sensors
    gy, ac, mg, enc = plant.sensors()
    return round(plant.t * 1e6) + 1, gy * s.gyro.resolution, ac * s.accel.resolution, mg * s.mag.resolution, enc


def fly_realtime(
    driver,
    spec,
    duration,
    plant_opts,
    x0=(0, 0, 0, 0, 0, 0),
    stop=None,
    *,
    history=None,
    clock=time.monotonic,
    sleep=time.sleep,
):
    """Fly ``driver`` (anything with ``step(time_usec, gyro, accel, mag)``) paced to the wall clock.

    The flight lasts ``duration`` s, or ends sooner once the event ``stop`` is set. ``history``
    seconds of the plant's rows are kept (None: all of them), so that a long flight holds constant
    memory. ``clock`` and ``sleep`` pace it (the wall clock's by default).

    Returns the plant's true ``[t, φ, θ, ψ]`` rows (the last ``history`` seconds) and the worst
    lag behind real time (s).
    """
    from collections import deque

    plant = Plant(spec, plant_opts, x0)
    t0 = clock()
    keep = None if history is None else max(1, round(history / spec.control.Ts))
    rows, worst = deque(maxlen=keep), 0.0
    for _ in range(round(duration / spec.control.Ts)):
        if stop is not None and stop.is_set():
            break
        plant.step(driver.step(*plant_reading(plant)))
        rows.append([plant.t, *plant.x[3:6]])
        lag = t0 + plant.t - clock()
        worst = max(worst, -lag)
        if lag > 0:
            sleep(lag)
    return np.array(rows), worst


def _rotor_commands(answer_usec, flags, controls, time_usec):
    """The four rotor commands (0..1) of a HIL_ACTUATOR_CONTROLS that must answer ``time_usec``."""
    if answer_usec != int(time_usec) or not (flags & 1):
        raise LockstepError(f"out of step: got time_usec {answer_usec}, flags {flags}")
    return np.array(controls[:4], dtype=float)


class MavlinkSitl:
    """One firmware process and its two links, usable as a context manager.

    Parameters
    ----------
    exe : path
        The SITL firmware built by :func:`hil.build.build_firmware`.
    timeout : float
        Seconds to wait for any answer of the firmware.
    clock : {"sim", "wall"}
        The POSIX firmware's clock for the sensor-loss failsafe: ``sim`` in lockstep (a paused
        simulator pauses the vehicle), ``wall`` when the simulator runs in real time.
    store : path, optional
        The POSIX firmware's persistent storage (parameters, the newest signing timestamp: its
        files ``STORE.0`` and ``STORE.1``); None, the default, flies a fresh vehicle with none.
    """

    def __init__(
        self,
        exe,
        *,
        sim_port=None,
        gcs_port=None,
        gcs_host="127.0.0.1",
        timeout=5.0,
        tlog=None,
        own_gcs=True,
        launcher=None,
        signing_key=None,
        clock="sim",
        store=None,
    ):
        self.signing_key = signing_key
        self.timeout = timeout
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", sim_port or 0))  # 0: the kernel's pick, held from here on
        self.sim_port = self.server.getsockname()[1]
        self.server.listen(1)
        #: µs added to every HIL_SENSOR's time: a later run on the same firmware starts past the last
        #: one's end (the firmware refuses a clock that does not advance). A run with one flies step by step.
        self.clock_offset_usec = 0
        self.record = None  # set to a list to record every HIL_SENSOR sent: (time_usec, gyro, accel, mag, encoder)
        self.gcs = self.firmware = self.relay = self.sim = None
        self._affinity = None
        self._shared = False
        try:
            self._launch(exe, launcher, own_gcs, gcs_host, gcs_port, tlog, clock, store)
            self.server.settimeout(timeout)
            try:
                self.sim, _ = self.server.accept()
            except TimeoutError:
                raise LockstepError("the firmware did not connect to the simulator") from None
            self.sim.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.sim.settimeout(timeout)
            if self._shared:
                self.relay = SharedLinkRelay(
                    self.sim, socket_reader(self.sim), self.sim.sendall, ("127.0.0.1", self.gcs_port)
                )
            self.seq, self.controls = -1, ControlsReader()  # the simulator link's sequence and unread bytes
            if own_gcs:
                self.await_gcs(lambda m: m.get_type() == "STATUSTEXT")  # the firmware's first word
        except BaseException:
            self.close()
            raise

    def _launch(self, exe, launcher, own_gcs, gcs_host, gcs_port, tlog, clock, store):
        """Open the ground-station side and start the firmware; every port is bound before it is named."""
        pass_fds, gcs_listener, gcs_device, argv = (), None, None, None
        self._share_one_cpu()
        if launcher is not None:  # e.g. QEMU: its ground-station UART listens on a socket bound here and handed over
            gcs_listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            gcs_listener.bind(("127.0.0.1", 0))
            gcs_listener.listen(1)
            pass_fds = (gcs_listener.fileno(),)
            argv, gcs_device = launcher(exe, self.sim_port, gcs_listener.fileno())
            self._shared = gcs_device == "shared"  # one UART for both: the ground station hears it through a relay
            if self._shared:
                gcs_device = None
            else:
                self.gcs_port = gcs_listener.getsockname()[1]
        if gcs_device is None:  # the ground station listens on UDP
            if own_gcs:  # the ground-station library: one code path for scripts and people
                self._open_gcs(f"udpin:127.0.0.1:{gcs_port or 0}", tlog)
                gcs_port = self.link.local_port
            elif gcs_port is None:
                raise ValueError("MavlinkSitl: own_gcs=False needs the gcs_port an outside ground station listens on")
            self.gcs_port = gcs_port
        if argv is None:
            argv = [
                str(exe),
                "--sim",
                f"127.0.0.1:{self.sim_port}",
                "--gcs",
                f"{gcs_host}:{self.gcs_port}",
                "--clock",
                clock,
                "--store",
                "none" if store is None else str(store),
            ]
        try:
            self.firmware = FirmwareProcess(argv, pass_fds, ends_with_link=launcher is None)
        finally:
            if gcs_listener is not None:
                gcs_listener.close()  # QEMU's copy listens on
        if own_gcs and gcs_device is not None:  # connects at once: the listening socket queues it for QEMU
            self._open_gcs(gcs_device, tlog)

    def _share_one_cpu(self):
        """This thread, the ground-station reader it starts and the firmware it launches on one
        CPU (:func:`hil.sim.firmware_process.share_one_cpu`); :meth:`close` restores the thread's
        affinity and frees the CPU for another flight."""
        self._affinity = share_one_cpu()

    def _open_gcs(self, device, tlog):
        self.gcs = SimGroundStation(
            device, tlog=tlog, signing_key=self.signing_key, timeout=self.timeout, exit_note=self.exit_note
        )

    # ---- the parts ----------------------------------------------------------------------
    @property
    def proc(self):
        """The firmware's process (:class:`subprocess.Popen`)."""
        return self.firmware.proc

    @property
    def link(self):
        """The ground station's :class:`~groundstation.link.Link` to the firmware."""
        return self.gcs.link

    @property
    def telemetry(self):
        """Every message the firmware sent to the ground station, in order, up to now.

        Reading it decodes what has arrived: a compiled lockstep run leaves the decoding to the
        next reader (the link's reader thread records every datagram as it comes).
        """
        if self.gcs is None:
            return []
        self.gcs.drain()
        return self.gcs.telemetry

    def exit_note(self):
        """How the firmware ended (``: the firmware exited with 1``), or "" while it runs."""
        return self.firmware.exit_note() if self.firmware is not None else ""

    def stderr(self):
        """What the firmware process wrote to stderr so far (sanitizer reports, for one)."""
        return self.firmware.stderr()

    # ---- the ground-station link (:class:`~hil.sim.sim_gcs.SimGroundStation`) ------------
    def await_gcs(self, want):
        """Wait for a ground-station message satisfying ``want`` (everything read is kept)."""
        return self.gcs.wait_for(want)

    def send_gcs(self, msg):
        self.gcs.send(msg)

    def send_as_gcs(self, data):
        """Raw bytes to the firmware's ground-station port from the ground station's own address."""
        self.gcs.send_raw(data)

    def drain(self):
        """Collect the ground-station telemetry that has arrived (non-blocking)."""
        self.gcs.drain()

    def arm(self, arm=True):
        self.gcs.arm(arm)

    def set_attitude(self, roll, pitch, yaw):
        """SET_ATTITUDE_TARGET through the ground-station library; waits for the echo."""
        return self.gcs.set_attitude(roll, pitch, yaw)

    def gcs_heartbeat(self):
        """A ground-station HEARTBEAT now (in lockstep the link's own beat is wall-clock time)."""
        self.gcs.heartbeat()

    def firmware_gcs_port(self):
        """The UDP port the firmware's ground-station socket sends from (and listens on)."""
        return self.gcs.firmware_port()

    # ---- the simulator link -------------------------------------------------------------
    def step(self, time_usec, gyro, accel, mag, encoder=0):
        """One lockstep exchange; returns the four rotor commands (0..1)."""
        if self.record is not None:
            self.record.append(
                (
                    int(time_usec),
                    tuple(map(float, gyro)),
                    tuple(map(float, accel)),
                    tuple(map(float, mag)),
                    int(encoder),
                )
            )
        self.seq += 1
        frame = hil_sensor_frame(self.seq, SIM_SYSID, SIM_COMPID, time_usec, gyro, accel, mag, encoder)
        if self.relay is not None:
            return self._shared_step(time_usec, frame)
        try:
            self.sim.sendall(frame)
        except OSError as e:
            raise LockstepError(self._closed(e)) from None
        while True:
            try:
                data = self.sim.recv(4096)
            except TimeoutError:
                raise LockstepError(f"no HIL_ACTUATOR_CONTROLS for time_usec {time_usec}{self.exit_note()}") from None
            except OSError as e:
                raise LockstepError(self._closed(e)) from None
            if not data:
                raise LockstepError(f"the firmware closed the simulator link{self.exit_note()}")
            for answer in self.controls.feed(data):
                return _rotor_commands(*answer, time_usec)

    def _shared_step(self, time_usec, frame):
        try:
            self.relay.send(frame)
            m = self.relay.controls.get(timeout=self.timeout)
        except OSError as e:
            raise LockstepError(f"the firmware closed its link ({e.strerror}){self.exit_note()}") from None
        except queue.Empty:
            raise LockstepError(f"no HIL_ACTUATOR_CONTROLS for time_usec {time_usec}{self.exit_note()}") from None
        if m is None:
            raise LockstepError(f"{self.relay.error}{self.exit_note()}")
        return _rotor_commands(m.time_usec, m.flags, m.controls, time_usec)

    def _closed(self, err):
        return f"the firmware closed the simulator link ({err.strerror}){self.exit_note()}"

    def exchange(self, plant):
        """Send the plant's sensors now; returns the rotor commands that answer them."""
        time_usec, *reading = plant_reading(plant)
        return self.step(time_usec + self.clock_offset_usec, *reading)

    def close(self):
        if self.relay is not None:
            self.relay.close()
        for sock in (self.sim, self.server):
            if sock is not None:
                sock.close()
        if self.gcs is not None:
            self.gcs.close()
        if self.firmware is not None:
            self.firmware.close()
        if self._affinity is not None:  # the firmware has ended: its CPU is free for another flight
            self._affinity.release()
            self._affinity = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- whole flights ------------------------------------------------------------------
    def run_realtime(self, spec, duration, plant_opts, x0=(0, 0, 0, 0, 0, 0), stop=None, history=None):
        """Fly paced to the wall clock while an external ground station commands the firmware.

        Returns the plant's true ``[t, φ, θ, ψ]`` rows, the last ``history`` seconds of them (None: all).
        """
        return fly_realtime(self, spec, duration, plant_opts, x0, stop, history=history)[0]

    def replay(self, sensors, setpoints):
        """Arm, then send recorded HIL_SENSOR rows; ``setpoints`` maps a row index to (φ, θ, ψ).

        Returns the rotor commands answered to each row, exactly as received (float32).
        """
        self.arm(True)
        out = []
        for k, row in enumerate(sensors):
            if k % 250 == 0:
                self.gcs_heartbeat()
            if k in setpoints:
                self.set_attitude(*setpoints[k])
            out.append(self.step(*row))
        return np.array(out)

    def run(self, spec, duration, reference, plant_opts, x0=(0, 0, 0, 0, 0, 0), on_progress=None, compiled=True):
        """Lockstep run of a scenario; the same :class:`~hil.sim.inprocess.Trace` as the in-process loop.

        ``compiled`` (the default where the simulator link is this process's own socket): the
        periods between ground-station events run compiled
        (:func:`hil.sim.lockstep_runs.fly_compiled`). Otherwise each period is an exchange from
        Python (:func:`hil.sim.lockstep_runs.fly_stepwise`).
        """
        own = self.relay is None and self.record is None and self.clock_offset_usec == 0
        fly = lockstep_runs.fly_compiled if compiled and own else lockstep_runs.fly_stepwise
        return fly(self, spec, duration, reference, plant_opts, x0, on_progress)
