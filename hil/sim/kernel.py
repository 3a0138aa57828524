"""The plant's integrator and sensors as compiled kernels (numba) over the shared model.

The equations are :mod:`codegen.model`'s scalar cores, compiled here as they are written: this
module adds only what a simulator needs around them (RK4 with a held input, first-order rotors
with speed limits, friction, disturbance windows, added masses, sensor quantisation) and
:func:`fly`, the whole in-process loop with the generated core called through its C entry point.

With ``NUMBA_DISABLE_JIT=1`` the same functions run interpreted: that is the Python plant the
compiled one is tested against.

Array layouts (all float64 unless stated):

* ``y`` (10): ``[p, q, r, φ, θ, ψ, Ω1, Ω2, Ω3, Ω4]``.
* ``prm``: :data:`codegen.model.PARAMETERS`.
* ``fr`` (7): viscous (3), Coulomb (3), Coulomb width.
* ``dist`` (k, 5): ``[τx, τy, τz, t_on, t_off]`` per window.
* ``masses`` (k, 4): ``[m, x, y, z]`` per added point mass.

The rig's arrays travel as two named tuples, :class:`Dynamics` (what the integrator reads) and
:class:`Sensing` (what the sensor model reads), which the compiled functions take as they are.
"""

import signal
import threading
from contextlib import contextmanager
from typing import NamedTuple

import numba
import numpy as np

from codegen import model

__all__ = [
    "Dynamics",
    "Sensing",
    "commanded_moments",
    "derivative",
    "disturbance",
    "disturbances",
    "encoder_count",
    "fly",
    "interrupts_held",
    "sensor_counts",
    "step",
    "step_times",
]

_jit = numba.njit(cache=True, nogil=True)
rotor_moments = _jit(model.rotor_moments)
_rates = _jit(model.body_rates_dot)
_euler = _jit(model.euler_kinematics)
_friction = _jit(model.friction_moment)
_specific_force = _jit(model.specific_force)
_ned_to_body = _jit(model.ned_to_body)
_residual_speed = _jit(model.residual_rotor_speed)

A1, A2, A3, B1, B2, B3, G1, G2, B, D, DCG, OMIN, OMAX, TAU = range(len(model.PARAMETERS))


class Dynamics(NamedTuple):
    """What the integrator reads of the rig and the run (layouts in the module's docstring)."""

    prm: np.ndarray  #: :data:`codegen.model.PARAMETERS`
    fr: np.ndarray  #: friction
    dist: np.ndarray  #: disturbance windows
    masses: np.ndarray  #: added point masses
    g: float  #: gravity, m/s²
    h: float  #: the RK4 substep, s
    substeps: int  #: RK4 substeps per control period


class Sensing(NamedTuple):
    """What the sensor model reads: the nine IMU channels (gyro, accelerometer, magnetometer) as
    vectors, for one noise draw and one quantisation, and the yaw encoder."""

    mis: np.ndarray  #: mounting rotation, body to sensor (3×3)
    bias: np.ndarray  #: (9)
    sigma: np.ndarray  #: white noise σ per reading (9)
    full: np.ndarray  #: range (9)
    lsb: np.ndarray  #: resolution (9)
    field: np.ndarray  #: the magnetic field, NED
    g: float  #: gravity, m/s²
    enc: np.ndarray  #: the yaw encoder's (resolution, noise σ)
    encoder: bool  #: whether the rig has a yaw encoder


@contextmanager
def interrupts_held():
    """Ctrl-C (SIGINT) noted during the block and raised at its end.

    A compiled function's first call in a process loads its machine code from numba's cache
    through a ctypes callback of LLVM, and a KeyboardInterrupt raised inside a ctypes callback is
    printed and dropped: an interrupt then would be lost. Outside the main thread (a Dask
    worker's) signals are not this thread's to handle, and a process that ignores SIGINT (started
    by ``nohup``, or in the background of a non-interactive shell) keeps ignoring it: in both the
    block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda *_: caught.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


@_jit
def disturbance(dist, t):
    """Sum of the disturbance windows active at ``t`` (N·m)."""
    tx = ty = tz = 0.0
    for i in range(dist.shape[0]):
        if dist[i, 3] <= t < dist[i, 4]:
            tx += dist[i, 0]
            ty += dist[i, 1]
            tz += dist[i, 2]
    return tx, ty, tz


@_jit
def disturbances(dist, ts):
    """:func:`disturbance` at each of the times ``ts``: an (n, 3) array, N·m."""
    out = np.empty((ts.shape[0], 3))
    for k in range(ts.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = disturbance(dist, ts[k])
    return out


@_jit
def encoder_count(psi, draw, enc):
    """The yaw encoder's count of ψ with the standard normal ``draw``; ``enc`` = (resolution, noise σ)."""
    return int(np.rint((psi + draw * enc[1]) / enc[0]))


@_jit
def derivative(y, cmd, dyn, tq, out):
    """``ẏ`` into ``out``: rigid body, kinematics and rotor lag toward ``cmd`` (rad/s), under the
    torque ``tq``."""
    prm, fr, masses = dyn.prm, dyn.fr, dyn.masses
    p, q, r, phi, th = y[0], y[1], y[2], y[3], y[4]
    o1, o2, o3, o4 = y[6], y[7], y[8], y[9]
    bd = prm[B] * prm[DCG]
    ux, uy, uz = rotor_moments(bd, prm[D], o1, o2, o3, o4)
    mx = ux + tq[0] + _friction(p, fr[0], fr[3], fr[6])
    my = uy + tq[1] + _friction(q, fr[1], fr[4], fr[6])
    mz = uz + tq[2] + _friction(r, fr[2], fr[5], fr[6])
    if masses.shape[0]:
        fx, fy, fz = _specific_force(phi, th, dyn.g)
        for i in range(masses.shape[0]):  # p × F with the gravity force F = -m f_b
            m, px, py, pz = masses[i, 0], masses[i, 1], masses[i, 2], masses[i, 3]
            mx += -m * (py * fz - pz * fy)
            my += -m * (pz * fx - px * fz)
            mz += -m * (px * fy - py * fx)
    out[0], out[1], out[2] = _rates(
        prm[A1],
        prm[A2],
        prm[A3],
        prm[B1],
        prm[B2],
        prm[B3],
        prm[G1],
        prm[G2],
        bd,
        prm[D],
        p,
        q,
        r,
        mx,
        my,
        mz,
        _residual_speed(o1, o2, o3, o4),
    )
    out[3], out[4], out[5] = _euler(p, q, r, phi, th)
    for i in range(4):
        out[6 + i] = (cmd[i] - y[6 + i]) / prm[TAU]


@_jit
def step(y, rotor_cmd, t, dyn):
    """Advance ``y`` in place by ``dyn.substeps`` RK4 steps of ``dyn.h`` s; returns the new time.

    ``rotor_cmd`` (4) is normalised to [0, 1] and held; the disturbance is held over each
    substep at its value at the substep's start; rotor speeds are clamped to their range after
    each substep and ψ is wrapped to [-π, π) at the end.
    """
    lo, hi, h = dyn.prm[OMIN], dyn.prm[OMAX], dyn.h
    cmd = np.empty(4)
    for i in range(4):
        cmd[i] = lo + min(max(rotor_cmd[i], 0.0), 1.0) * (hi - lo)
    k1, k2, k3, k4, ys, tq = np.empty(10), np.empty(10), np.empty(10), np.empty(10), np.empty(10), np.empty(3)
    for _ in range(dyn.substeps):
        tq[0], tq[1], tq[2] = disturbance(dyn.dist, t)
        derivative(y, cmd, dyn, tq, k1)
        for i in range(10):
            ys[i] = y[i] + h / 2 * k1[i]
        derivative(ys, cmd, dyn, tq, k2)
        for i in range(10):
            ys[i] = y[i] + h / 2 * k2[i]
        derivative(ys, cmd, dyn, tq, k3)
        for i in range(10):
            ys[i] = y[i] + h * k3[i]
        derivative(ys, cmd, dyn, tq, k4)
        for i in range(10):
            y[i] += h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
        for i in range(6, 10):
            y[i] = min(max(y[i], lo), hi)
        t += h
    y[5] = (y[5] + np.pi) % (2 * np.pi) - np.pi
    return t


@_jit
def commanded_moments(cmd, prm):
    """The moments (n, 3), N·m, that normalised rotor commands (n, 4) ask for: eqs (8)-(10) at the
    commanded speeds, as :func:`step` maps commands to speeds."""
    lo, hi = prm[OMIN], prm[OMAX]
    out = np.empty((cmd.shape[0], 3))
    for k in range(cmd.shape[0]):
        o = lo + cmd[k] * (hi - lo)
        out[k, 0], out[k, 1], out[k, 2] = rotor_moments(prm[B] * prm[DCG], prm[D], o[0], o[1], o[2], o[3])
    return out


@_jit
def step_times(n, h, substeps):
    """The times at the start of each of ``n`` control periods, accumulated as :func:`step` does."""
    out = np.empty(n)
    t = 0.0
    for k in range(n):
        out[k] = t
        for _ in range(substeps):
            t += h
    return out


@_jit
def sensor_counts(x, noise, sens, counts):
    """The nine IMU counts of state ``x`` into ``counts`` (int64): gyro, accelerometer, magnetometer.

    Each reading is the truth turned by the mounting rotation ``sens.mis``, plus its bias, plus
    ``noise × sigma`` (``noise``: standard normal draws), clipped to its range, quantised to its
    LSB (round half to even) and saturated to int16.
    """
    mis, bias, sigma, full, lsb, field = sens.mis, sens.bias, sens.sigma, sens.full, sens.lsb, sens.field
    truth = np.empty(9)
    truth[0], truth[1], truth[2] = x[0], x[1], x[2]
    truth[3], truth[4], truth[5] = _specific_force(x[3], x[4], sens.g)
    truth[6], truth[7], truth[8] = _ned_to_body(x[3], x[4], x[5], field[0], field[1], field[2])
    for s in range(3):
        for i in range(3):
            v = mis[i, 0] * truth[3 * s] + mis[i, 1] * truth[3 * s + 1] + mis[i, 2] * truth[3 * s + 2]
            j = 3 * s + i
            v = min(max(v + bias[j] + noise[j] * sigma[j], -full[j]), full[j])
            counts[j] = int(min(max(np.rint(v / lsb[j]), -32768.0), 32767.0))


@_jit
def fly(
    core_step,
    core,
    inp,
    out,
    y,
    t,
    refs,
    noise,
    heading_mag,
    dyn,
    sens,
    log_x,
    log_cmd,
    log_gyro,
    log_est,
    log_u,
    log_integ,
):
    """The in-process lockstep for ``len(refs)`` periods from time ``t``: sensors, the core's step,
    the plant. Returns the time at the end.

    ``core_step`` is the generated ``<p>_core_step`` (ctypes, three pointers), ``core`` its
    state's address, ``inp`` / ``out`` one-record arrays of its input and output structs.
    ``refs`` (n, 3) are the set-points in the core's units, ``noise`` (n, 10) standard normal
    draws (nine IMU channels, then the yaw encoder). Each period logs the plant's state and the
    core's outputs, the rotor commands as float32 as MAVLink carries them.
    """
    counts = np.empty(9, dtype=np.int64)
    cmd = np.empty(4)
    for k in range(refs.shape[0]):
        sensor_counts(y, noise[k], sens, counts)
        rec = inp[0]
        for i in range(3):
            rec["gyro"][i] = counts[i]
            rec["accel"][i] = counts[3 + i]
            rec["ref"][i] = refs[k, i]
            log_gyro[k, i] = counts[i] * sens.lsb[i]
        if heading_mag:
            for i in range(3):
                rec["mag"][i] = counts[6 + i]
        else:
            rec["yaw_counts"] = encoder_count(y[5], noise[k, 9], sens.enc)
        rec["armed"] = 1
        core_step(core, inp.ctypes.data, out.ctypes.data)
        o = out[0]
        for i in range(4):
            cmd[i] = np.float32(o["rotor"][i]) / np.float32(65535.0)
            log_cmd[k, i] = cmd[i]
        for i in range(9):
            log_est[k, i] = o["x"][i]
        for i in range(3):
            log_u[k, i] = o["u"][i]
            log_integ[k, i] = o["integ"][i]
        for i in range(6):
            log_x[k, i] = y[i]
        t = step(y, cmd, t, dyn)
    return t
