"""Whole lockstep flights of a :class:`~hil.sim.lockstep.MavlinkSitl`: exchange by exchange from
Python, or compiled between the ground station's events (:mod:`hil.sim.lockstep_kernel`)."""

import functools

import numpy as np

from groundstation.link import DECODE_BACKLOG

from . import kernel, lockstep_kernel
from .codec import SIM_COMPID, SIM_SYSID
from .inprocess import Trace
from .plant import Plant
from .sim_gcs import LockstepError
from .telemetry_samples import estimate_messages, held

__all__ = ["fly_compiled", "fly_segment", "fly_stepwise"]


def fly_stepwise(sitl, spec, duration, reference, plant_opts, x0=(0, 0, 0, 0, 0, 0), on_progress=None):
    """A scenario flown exchange by exchange from Python (:meth:`MavlinkSitl.exchange`), the
    telemetry sampled as it arrives (every 5 periods); the same :class:`Trace` as the in-process
    loop.

    The firmware streams a period's telemetry after it answers that period's sensors, so a sample
    holds every message up to the previous period's, and the current one's if it came in time:
    the estimate is at most 5 periods late.
    """
    plant = Plant(spec, plant_opts, x0)
    Ts = spec.control.Ts
    sitl.arm(True)
    last_ref = None
    rows = {k: [] for k in ("t", "truth", "estimate", "reference", "rotor", "u", "integ", "disturbance")}
    est, integ = np.zeros(9), np.zeros(3)
    seen = len(sitl.gcs.telemetry)  # what came before is sampled, including what a set-point's echo wait read
    m = plant.model
    for k in range(round(duration / Ts)):
        t = plant.t
        ref = np.asarray(reference(t), dtype=float)
        if last_ref is None or np.any(ref != last_ref):
            sitl.set_attitude(*ref)
            last_ref = ref
        if k % round(1.0 / Ts) == 0:  # the ground station's heartbeat, at 1 Hz of simulated time
            sitl.gcs_heartbeat()
        cmd = sitl.exchange(plant)
        if on_progress is not None and k % 250 == 0:
            on_progress(k * Ts / duration)
        if k % 5 == 0:  # telemetry streams at 50 Hz: sample and hold; all up to the last period's has arrived
            sitl.drain()
            att, itg = estimate_messages(sitl.gcs.telemetry[seen:], [])
            seen = len(sitl.gcs.telemetry)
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
    sitl.drain()
    return Trace(**{kk: np.array(v) for kk, v in rows.items()})


def fly_compiled(sitl, spec, duration, reference, plant_opts, x0=(0, 0, 0, 0, 0, 0), on_progress=None):
    """A scenario flown with the periods between ground-station events in
    :func:`hil.sim.lockstep_kernel.fly_link`; the estimate and integrators are read from the
    telemetry by its timestamps after the run. The simulator link must be this process's own
    socket, with no relay, recording or clock offset."""
    plant = Plant(spec, plant_opts, x0)
    Ts = spec.control.Ts
    n = round(duration / Ts)
    sitl.arm(True)
    first = len(sitl.gcs.telemetry)
    with kernel.interrupts_held():  # compiled calls: see interrupts_held
        times = kernel.step_times(n, plant.dynamics.h, plant.dynamics.substeps)
    refs = np.array([reference(tk) for tk in times], dtype=float).reshape(n, 3)
    beat = round(1.0 / Ts)  # the ground station's heartbeat, at 1 Hz of simulated time
    starts = {*range(0, n, beat), *(1 + np.flatnonzero(np.any(refs[1:] != refs[:-1], axis=1))).tolist()}
    starts = sorted(k for k in starts if k < n)
    noise = plant.draw_noise(n)
    log_t, log_x, log_cmd, log_gyro = np.zeros(n), np.zeros((n, 6)), np.zeros((n, 4)), np.zeros((n, 3))
    rx = np.zeros(65536, dtype=np.uint8)
    rx_len = np.array([len(sitl.controls.buf)], dtype=np.int64)
    rx[: rx_len[0]] = np.frombuffer(bytes(sitl.controls.buf), dtype=np.uint8)
    fd, timeout_ms = sitl.sim.fileno(), max(1, round(1000 * sitl.timeout))
    for k0, k1 in zip(starts, [*starts[1:], n], strict=True):
        if k0 == 0 or np.any(refs[k0] != refs[k0 - 1]):
            sitl.set_attitude(*refs[k0])
        if k0 % beat == 0:
            sitl.gcs_heartbeat()
        logs = (log_t[k0:k1], log_x[k0:k1], log_cmd[k0:k1], log_gyro[k0:k1])
        status, _, sitl.seq = fly_segment(fd, timeout_ms, sitl.seq, rx, rx_len, plant, noise[k0:k1], logs)
        if status != lockstep_kernel.OK:
            usec = round(plant.t * 1e6) + 1
            raise LockstepError(
                {
                    lockstep_kernel.TIMEOUT: f"no HIL_ACTUATOR_CONTROLS for time_usec {usec}",
                    lockstep_kernel.CLOSED: "the firmware closed the simulator link",
                    lockstep_kernel.OUT_OF_STEP: f"out of step at time_usec {usec}",
                }[status]
                + sitl.exit_note()
            )
        if sitl.link.backlog() > DECODE_BACKLOG // 2:  # decoded before the oldest undecoded would be dropped
            sitl.drain()
        if on_progress is not None:
            on_progress(k1 / n)
    sitl.controls.buf = bytearray(rx[: rx_len[0]].tobytes())
    att, itg = estimate_messages(sitl.gcs.telemetry[first:], sitl.link.pending())
    est, integ = held(att, itg, np.rint(log_t * 1e6).astype(np.int64) + 1)
    with kernel.interrupts_held():
        u, dist = kernel.commanded_moments(log_cmd, plant.dynamics.prm), plant.disturbances(log_t)
    return Trace(t=log_t, truth=log_x, estimate=est, reference=refs, rotor=log_cmd, u=u, integ=integ, disturbance=dist)


def fly_segment(fd, timeout_ms, seq, rx, rx_len, plant, noise, logs):
    """``len(noise)`` lockstep periods of ``plant`` over the simulator link's socket ``fd``, compiled.

    ``rx`` and ``rx_len`` carry the bytes received past the last answer; ``logs`` are the
    ``(t, truth, rotor commands, gyro)`` rows to fill. Advances ``plant.t``; returns ``(status,
    periods done, seq)`` with a status of :mod:`hil.sim.lockstep_kernel`.
    """
    calls = _link_calls()
    with kernel.interrupts_held():  # compiled calls: see interrupts_held
        status, done, plant.t, seq = _fly_link()(
            calls.all,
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
