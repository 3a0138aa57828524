"""MAVLink lockstep SITL: the simulator owns the clock, the firmware runs as its own process.

The simulator listens on TCP (PX4's port 4560 by default), sends HIL_SENSOR, waits for the
HIL_ACTUATOR_CONTROLS carrying the same ``time_usec``, steps the plant, repeats. Set-points
and arming travel on the ground-station UDP link, and each waits for its echo
(ATTITUDE_TARGET, COMMAND_ACK), so a run is deterministic. Teardown closes the sockets and
ends the firmware process even on an error or Ctrl-C.
"""

import functools
import os
import queue
import socket
import subprocess
import tempfile
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from groundstation import commands
from groundstation.link import DECODE_BACKLOG, Link, LinkLostError

from . import kernel, lockstep_kernel
from .codec import ControlsReader, frames, hil_sensor_frame
from .inprocess import Trace
from .plant import Plant
from .shared_link import SharedLinkRelay, socket_reader

__all__ = ["LockstepError", "MavlinkSitl", "fly_segment"]

SIM_SYSID, SIM_COMPID = 200, mavlink2.MAV_COMP_ID_USER1  # the simulator's identity on its link
ATTITUDE, DEBUG_VECT = mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_debug_vect_message


class LockstepError(RuntimeError):
    """The firmware did not answer in time, or answered out of step."""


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
        self._telemetry = []  # every message the firmware sent to the ground station, in order
        #: µs added to every HIL_SENSOR's time: a later run on the same firmware starts past the last
        #: one's end (the firmware refuses a clock that does not advance). A run with one flies step by step.
        self.clock_offset_usec = 0
        self.record = None  # set to a list to record every HIL_SENSOR sent: (time_usec, gyro, accel, mag, encoder)
        self._affinity = None
        self._shared = False
        self._ends_with_link = launcher is None  # the POSIX firmware exits when its link closes; QEMU runs on
        self.relay = None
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
            self._seq, self._controls = -1, ControlsReader()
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
        self._errlog = tempfile.TemporaryFile()  # the firmware's stderr, kept for :meth:`stderr` (a pipe could fill)
        try:
            self.proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=self._errlog, pass_fds=pass_fds)
        finally:
            if gcs_listener is not None:
                gcs_listener.close()  # QEMU's copy listens on
        if own_gcs and gcs_device is not None:  # connects at once: the listening socket queues it for QEMU
            self._open_gcs(gcs_device, tlog)

    def _share_one_cpu(self):
        """Run this thread, the ground-station reader it starts and the firmware it launches (the
        POSIX process, or QEMU and its threads) on one CPU.

        Lockstep is a strict hand-over: one side computes while the other waits. On one CPU a
        hand-over is a context switch; across two it is a cross-CPU wake-up, which on this
        project's virtual machines costs about three times the whole exchange
        (``benchmarks/bench_sitl.py``). QEMU's UART models take a byte at a time, so a period is
        hundreds of hand-overs between its threads and this one (strace counts some 840 futex
        calls a period): on one CPU a QEMU flight takes about half the time
        (``benchmarks/bench_sitl.py --qemu``). The CPU is chosen by process id among those allowed,
        so parallel workers spread out; :meth:`close` restores the thread's affinity.
        """
        if not hasattr(os, "sched_setaffinity"):
            return
        allowed = sorted(os.sched_getaffinity(0))
        self._affinity = set(allowed)
        os.sched_setaffinity(0, {allowed[os.getpid() % len(allowed)]})

    def _open_gcs(self, device, tlog):
        self.link = Link(device, tlog=tlog, signing_key=self.signing_key)
        self.link.listeners.append(self._telemetry.append)

    @property
    def telemetry(self):
        """Every message the firmware sent to the ground station, in order, up to now.

        Reading it decodes what has arrived: a compiled lockstep run leaves the decoding to the
        next reader (the link's reader thread records every datagram as it comes).
        """
        if hasattr(self, "link"):
            self.drain()
        return self._telemetry

    # ---- links --------------------------------------------------------------------------
    def await_gcs(self, want):
        """Wait for a ground-station message satisfying ``want`` (everything read is kept)."""
        try:
            return self.link.wait_for(want, self.timeout)
        except LinkLostError:
            raise LockstepError(f"no answer from the firmware on the ground-station link{self._exit_note()}") from None

    def send_gcs(self, msg):
        self.link.mav.send(msg)

    def send_as_gcs(self, data):
        """Raw bytes to the firmware's ground-station port from the ground station's own address:
        what an attacker who spoofs that address can send (the firmware hears no other address)."""
        self.link.conn.port.sendto(bytes(data), next(iter(self.link.conn.clients)))

    def drain(self):
        """Collect the ground-station telemetry that has arrived (non-blocking)."""
        self.link.poll()

    def arm(self, arm=True):
        try:
            commands.arm(self.link, arm, timeout=self.timeout)
        except commands.CommandRefusedError as e:
            raise LockstepError(str(e)) from None
        except LinkLostError:
            raise LockstepError(f"no answer to the arming command{self._exit_note()}") from None

    def set_attitude(self, roll, pitch, yaw):
        """SET_ATTITUDE_TARGET through the ground-station library; waits for the echo."""
        try:  # the echo, not one of the streamed ATTITUDE_TARGETs still on their way
            return commands.set_attitude(self.link, roll, pitch, yaw, timeout=self.timeout)
        except LinkLostError:
            raise LockstepError(f"no set-point echo from the firmware{self._exit_note()}") from None
        except commands.CommandRefusedError as e:
            raise LockstepError(str(e)) from None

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
        self._seq += 1
        frame = hil_sensor_frame(self._seq, SIM_SYSID, SIM_COMPID, time_usec, gyro, accel, mag, encoder)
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
                raise LockstepError(f"no HIL_ACTUATOR_CONTROLS for time_usec {time_usec}{self._exit_note()}") from None
            except OSError as e:
                raise LockstepError(self._closed(e)) from None
            if not data:
                raise LockstepError(f"the firmware closed the simulator link{self._exit_note()}")
            for answer in self._controls.feed(data):
                return _rotor_commands(*answer, time_usec)

    def _shared_step(self, time_usec, frame):
        try:
            self.relay.send(frame)
            m = self.relay.controls.get(timeout=self.timeout)
        except OSError as e:
            raise LockstepError(f"the firmware closed its link ({e.strerror}){self._exit_note()}") from None
        except queue.Empty:
            raise LockstepError(f"no HIL_ACTUATOR_CONTROLS for time_usec {time_usec}{self._exit_note()}") from None
        if m is None:
            raise LockstepError(f"{self.relay.error}{self._exit_note()}")
        return _rotor_commands(m.time_usec, m.flags, m.controls, time_usec)

    def _closed(self, err):
        return f"the firmware closed the simulator link ({err.strerror}){self._exit_note()}"

    def _exit_note(self):
        """``: the firmware process was killed by signal 9`` and the like, once it has ended."""
        try:
            rc = self.proc.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            return ""
        return f": the firmware process was killed by signal {-rc}" if rc < 0 else f": the firmware exited with {rc}"

    def close(self):
        if getattr(self, "_affinity", None):
            os.sched_setaffinity(0, self._affinity)
            self._affinity = None
        if getattr(self, "relay", None) is not None:
            self.relay.close()
        for s in ("sim", "server"):
            if hasattr(self, s):
                getattr(self, s).close()
        if hasattr(self, "link"):
            self.link.close()
        if getattr(self, "proc", None) is None:
            return
        if self._ends_with_link:  # the POSIX firmware ends by itself, and its sanitizers report then
            try:
                self.proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def stderr(self):
        """What the firmware process wrote to stderr so far (sanitizer reports, for one)."""
        self._errlog.seek(0)
        return self._errlog.read().decode(errors="replace")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _exchange(self, plant):
        """Send the plant's sensors; get the commands."""
        time_usec, *reading = plant_reading(plant)
        return self.step(time_usec + self.clock_offset_usec, *reading)

    def run_realtime(self, spec, duration, plant_opts, x0=(0, 0, 0, 0, 0, 0), stop=None, history=None):
        """Fly paced to the wall clock while an external ground station commands the firmware.

        Returns the plant's true ``[t, φ, θ, ψ]`` rows, the last ``history`` seconds of them (None: all).
        """
        return fly_realtime(self, spec, duration, plant_opts, x0, stop, history=history)[0]

    def firmware_gcs_port(self):
        """The UDP port the firmware's ground-station socket sends from (and listens on)."""
        return next(iter(self.link.conn.clients))[1]

    def gcs_heartbeat(self):
        """A ground-station HEARTBEAT now: in lockstep the link's 1 Hz wall-clock beat is not 1 Hz of firmware time."""
        self.link.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)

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

    # ---- a whole run --------------------------------------------------------------------
    def run(self, spec, duration, reference, plant_opts, x0=(0, 0, 0, 0, 0, 0), on_progress=None, compiled=True):
        """Lockstep run of a scenario; the same :class:`Trace` as the in-process loop.

        ``compiled`` (the default where the simulator link is this process's own socket): the
        periods between ground-station events run in :func:`hil.sim.lockstep_kernel.fly_link`,
        and the estimate and integrators are read from the telemetry by its timestamps after
        the run. Otherwise each period is an exchange of :meth:`step` from Python and the
        telemetry is sampled as it arrives (every 5 periods), as before.
        """
        if compiled and self.relay is None and self.record is None and self.clock_offset_usec == 0:
            return self._run_compiled(spec, duration, reference, plant_opts, x0, on_progress)
        plant = Plant(spec, plant_opts, x0)
        Ts = spec.control.Ts
        self.arm(True)
        last_ref = None
        rows = {k: [] for k in ("t", "truth", "estimate", "reference", "rotor", "u", "integ", "disturbance")}
        est, integ = np.zeros(9), np.zeros(3)
        m = plant.model
        for k in range(round(duration / Ts)):
            t = plant.t
            ref = np.asarray(reference(t), dtype=float)
            if last_ref is None or np.any(ref != last_ref):
                self.set_attitude(*ref)
                last_ref = ref
            if k % round(1.0 / Ts) == 0:  # the ground station's heartbeat, at 1 Hz of simulated time
                self.gcs_heartbeat()
            cmd = self._exchange(plant)
            if on_progress is not None and k % 250 == 0:
                on_progress(k * Ts / duration)
            if k % 5 == 0:  # telemetry streams at 50 Hz: sample and hold
                n0 = len(self._telemetry)
                self.drain()
                att, itg = _estimate_messages(self._telemetry[n0:], [])
                if att:
                    est[:6] = att[-1][1]
                if itg:
                    integ = np.array(itg[-1][1])
            rows["t"].append(t)
            rows["truth"].append(plant.x.copy())
            rows["estimate"].append(est.copy())
            rows["reference"].append(ref)
            rows["rotor"].append(cmd)
            rows["u"].append(m.moments(m.omega_min + cmd * (m.omega_max - m.omega_min)))  # commanded, N·m
            rows["integ"].append(integ.copy())
            rows["disturbance"].append(plant.disturbance(t))
            plant.step(cmd)
        self.drain()
        return Trace(**{kk: np.array(v) for kk, v in rows.items()})

    def _run_compiled(self, spec, duration, reference, plant_opts, x0, on_progress):
        plant = Plant(spec, plant_opts, x0)
        Ts = spec.control.Ts
        n = round(duration / Ts)
        self.arm(True)
        first = len(self._telemetry)
        with kernel.interrupts_held():  # compiled calls: see interrupts_held
            times = kernel.step_times(n, plant.Ts / plant.substeps, plant.substeps)
        refs = np.array([reference(tk) for tk in times], dtype=float).reshape(n, 3)
        beat = round(1.0 / Ts)  # the ground station's heartbeat, at 1 Hz of simulated time
        starts = {*range(0, n, beat), *(1 + np.flatnonzero(np.any(refs[1:] != refs[:-1], axis=1))).tolist()}
        starts = sorted(k for k in starts if k < n)
        noise = plant.draw_noise(n)
        log_t, log_x, log_cmd, log_gyro = np.zeros(n), np.zeros((n, 6)), np.zeros((n, 4)), np.zeros((n, 3))
        rx = np.zeros(65536, dtype=np.uint8)
        rx_len = np.array([len(self._controls.buf)], dtype=np.int64)
        rx[: rx_len[0]] = np.frombuffer(bytes(self._controls.buf), dtype=np.uint8)
        fd, timeout_ms = self.sim.fileno(), max(1, round(1000 * self.timeout))
        for k0, k1 in zip(starts, [*starts[1:], n], strict=True):
            if k0 == 0 or np.any(refs[k0] != refs[k0 - 1]):
                self.set_attitude(*refs[k0])
            if k0 % beat == 0:
                self.gcs_heartbeat()
            logs = (log_t[k0:k1], log_x[k0:k1], log_cmd[k0:k1], log_gyro[k0:k1])
            status, _, self._seq = fly_segment(fd, timeout_ms, self._seq, rx, rx_len, plant, noise[k0:k1], logs)
            if status != lockstep_kernel.OK:
                usec = round(plant.t * 1e6) + 1
                raise LockstepError(
                    {
                        lockstep_kernel.TIMEOUT: f"no HIL_ACTUATOR_CONTROLS for time_usec {usec}",
                        lockstep_kernel.CLOSED: "the firmware closed the simulator link",
                        lockstep_kernel.OUT_OF_STEP: f"out of step at time_usec {usec}",
                    }[status]
                    + self._exit_note()
                )
            if self.link.backlog() > DECODE_BACKLOG // 2:  # decoded before the oldest undecoded would be dropped
                self.drain()
            if on_progress is not None:
                on_progress(k1 / n)
        self._controls.buf = bytearray(rx[: rx_len[0]].tobytes())
        att, itg = _estimate_messages(self._telemetry[first:], self.link.pending())
        est, integ = _held(att, itg, np.rint(log_t * 1e6).astype(np.int64) + 1)
        with kernel.interrupts_held():
            u, dist = kernel.commanded_moments(log_cmd, plant.dynamics.prm), plant.disturbances(log_t)
        return Trace(
            t=log_t, truth=log_x, estimate=est, reference=refs, rotor=log_cmd, u=u, integ=integ, disturbance=dist
        )


def fly_segment(fd, timeout_ms, seq, rx, rx_len, plant, noise, logs):
    """``len(noise)`` lockstep periods of ``plant`` over the simulator link's socket ``fd``, compiled.

    ``rx`` and ``rx_len`` carry the bytes received past the last answer; ``logs`` are the
    ``(t, truth, rotor commands, gyro)`` rows to fill. Advances ``plant.t``; returns ``(status,
    periods done, seq)`` with a status of :mod:`hil.sim.lockstep_kernel`.
    """
    calls = _link_calls()
    with kernel.interrupts_held():  # compiled calls: see interrupts_held
        status, done, plant.t, seq = _fly_link()(
            calls.send,
            calls.recv,
            calls.poll,
            fd,
            timeout_ms,
            seq,
            SIM_SYSID,
            SIM_COMPID,
            lockstep_kernel.CRC_EXTRA,
            rx,
            rx_len,
            plant.y,
            plant.t,
            noise,
            plant.dynamics,
            plant.sensing,
            logs,
        )
    return status, done, seq


@functools.cache
def _link_calls():
    return lockstep_kernel.LinkCalls()


def _fly_link():
    """:func:`~hil.sim.lockstep_kernel.fly_link`'s compiled entry point once it has its one
    signature, else the dispatcher. Called from Python, numba's dispatcher types every argument of
    every call, and a ctypes function argument takes its slow path: about 1.5 ms a call, which a
    reference that changes every period (a chirp) pays once a period. The entry point skips it."""
    global _FLY_LINK_ENTRY
    if _FLY_LINK_ENTRY is not None:
        return _FLY_LINK_ENTRY
    dispatcher = lockstep_kernel.fly_link
    if len(dispatcher.signatures) == 1:  # asking costs some 50 µs, so it is asked until it has one
        _FLY_LINK_ENTRY = dispatcher.overloads[dispatcher.signatures[0]].entry_point
        return _FLY_LINK_ENTRY
    return dispatcher


_FLY_LINK_ENTRY = None  #: the compiled entry point, once :func:`_fly_link` has found it


def _estimate_messages(decoded, pending):
    """``(attitude, integrators)``: ``[(µs, values)]`` of the ATTITUDE and DEBUG_VECT "INTEG"
    messages among the ``decoded`` messages and the raw ``pending`` datagrams (frames whose CRC
    holds; the decoded ones came before the pending ones)."""
    att = [
        (m.time_boot_ms * 1000, (m.rollspeed, m.pitchspeed, m.yawspeed, m.roll, m.pitch, m.yaw))
        for m in decoded
        if m.get_type() == "ATTITUDE"
    ]
    itg = [(m.time_usec, (m.x, m.y, m.z)) for m in decoded if m.get_type() == "DEBUG_VECT" and m.name == "INTEG"]
    for data in pending:
        for msgid, payload in frames(data):
            if msgid == ATTITUDE.id:
                f = ATTITUDE.unpacker.unpack(payload.ljust(ATTITUDE.unpacker.size, b"\0"))
                att.append((f[0] * 1000, (f[4], f[5], f[6], f[1], f[2], f[3])))
            elif msgid == DEBUG_VECT.id:
                f = DEBUG_VECT.unpacker.unpack(payload.ljust(DEBUG_VECT.unpacker.size, b"\0"))
                if f[4].rstrip(b"\0") == b"INTEG":
                    itg.append((f[0], (f[1], f[2], f[3])))
    return att, itg


def _held(att, itg, time_usec):
    """The estimate ``[p q r φ θ ψ 0 0 0]`` and integrators at each period: each period holds the
    last ATTITUDE and DEBUG_VECT "INTEG" stamped at or before its HIL_SENSOR time (ATTITUDE
    carries milliseconds, DEBUG_VECT microseconds)."""
    est, integ = np.zeros((len(time_usec), 9)), np.zeros((len(time_usec), 3))
    for rows, series, width, unit in ((est, att, 6, 1000), (integ, itg, 3, 1)):
        if not series:
            continue
        stamps = np.array([s for s, _ in series], dtype=np.int64)
        values = np.array([v for _, v in series], dtype=float)
        idx = np.searchsorted(stamps, time_usec // unit * unit, side="right") - 1
        ok = idx >= 0
        rows[ok, :width] = values[idx[ok]]
    return est, integ
