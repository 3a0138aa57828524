"""Headless ground station: connect, optionally arm, play a profile, record, summarise."""

import contextlib
import math
import signal
import sys
import threading
import time

from pymavlink import mavutil

from codegen.cli import ProgressBar

from . import commands
from .forward import Forwarder
from .link import Link, is_autopilot_heartbeat, printable
from .vehicle import vehicle_state

__all__ = ["run_headless"]


@contextlib.contextmanager
def _forwarding(link, peers):
    fwd = Forwarder(link, peers) if peers else None
    try:
        yield fwd
    finally:
        if fwd is not None:
            fwd.close()


def _verified(err, failure, command, *args, **kw):
    """``command(*args, **kw)``'s answer (True when it has none), or None, with ``failure: why``
    on ``err``, when the vehicle refused it or did not answer."""
    try:
        answer = command(*args, **kw)
    except (commands.CommandRefusedError, commands.LinkLostError) as e:
        print(f"{failure}: {e}", file=err)
        return None
    return True if answer is None else answer


@contextlib.contextmanager
def _ends_on_sigterm():
    """An event set by SIGTERM while the block runs (main thread only): the session then ends as
    its ``--duration`` would, with its summary."""
    ended = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield ended
        return
    previous = signal.signal(signal.SIGTERM, lambda *_: ended.set())
    try:
        yield ended
    finally:
        signal.signal(signal.SIGTERM, previous)


class _Watch:
    """What the vehicle says during the session, printed as it comes, and what makes it a failure:
    a failsafe, a disarm the session did not ask for, a refused set-point of its profile, a lost link.

    A link listener: every message the link decodes passes through :meth:`__call__`.
    """

    def __init__(self, link, err, t0, *, armed_by_us, sends_setpoints):
        self.link, self.err, self.t0 = link, err, t0
        self.armed_by_us, self.sends_setpoints = armed_by_us, sends_setpoints
        self.failures, self.armed, self.lost, self.disarming = [], None, False, False

    def _event(self, text):
        print(f"[{time.monotonic() - self.t0:7.1f} s] {text}", file=self.err, flush=True)

    def _fail(self, why):
        if why not in self.failures:
            self.failures.append(why)

    def __call__(self, msg):
        t = msg.get_type()
        if t == "STATUSTEXT":
            text = printable(msg.text)
            self._event(text)
            if text.startswith("failsafe:"):
                self._fail(f"the vehicle failsafed ({text})")
            elif text.startswith("set-point refused") and self.sends_setpoints:
                self._fail(f"the vehicle refused the profile's set-points ({text})")
        elif is_autopilot_heartbeat(msg):
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if self.armed and not armed and self.armed_by_us and not self.disarming:
                self._fail("the vehicle disarmed itself")
            self.armed = armed

    def check_link(self):
        if self.link.lost != self.lost:
            self.lost = self.link.lost
            self._event("link lost" if self.lost else "link regained")
            if self.lost:
                self._fail("the link to the vehicle was lost")


def _tune(link, err, tuner, tunes, even_armed):
    """Design ``tunes`` for the vehicle's build, upload, verify; False (said on ``err``) if it failed."""
    from codegen.errors import LqigdgError

    from .tuning import apply_tunes

    try:
        done = _verified(err, "tune failed", apply_tunes, link, tuner, tunes, even_armed=even_armed)
    except LqigdgError as e:
        print(f"tune refused: {e}", file=err)
        return False
    if done is None:
        return False
    flying, proposal = done
    for axis in tunes:
        s = proposal.predicted(flying.controller)[axis]
        step, pm = s["step"], s["margins"]["phase_margin_deg"]
        print(
            f"tuned {axis}: {tuner.weights(axis)}; predicted step {step['overshoot_pct']:.1f} % overshoot, "
            f"settles in {step['settling_time_2pct']:.2f} s, phase margin {pm:.1f}°",
            file=err,
        )
    print(f"gains: set {flying.gains.set_id:08x} -> {proposal.gains.set_id:08x} in force", file=err)
    return True


def _summary(link, out, signing_key):
    now = time.monotonic()
    s = link.stats
    print(f"packets received {s.received}, sent {s.sent}, lost {s.lost} (from sequence numbers)", file=out)
    if signing_key is not None:
        print(f"dropped for a missing or wrong signature: {s.bad_signature}", file=out)
    for k, v in sorted(s.rates(now).items()):
        print(f"  {k:<22} {v:8.1f} /s", file=out)
    att = link.store.latest.get("ATTITUDE")
    if att is not None:
        deg = [math.degrees(x) for x in (att.roll, att.pitch, att.yaw)]
        print(f"last attitude: roll {deg[0]:.2f}° pitch {deg[1]:.2f}° yaw {deg[2]:.2f}°", file=out)
    link.poll()
    print(f"vehicle: {vehicle_state(link.store.latest).summary()}", file=out)
    for _, text in link.events:
        print(f"event: {text}", file=out)


# size: the headless session in the order it runs (connect, wait, arm, fly, report); its keywords are the CLI's
def run_headless(
    device,
    *,
    baud=921600,
    log=None,
    profile=None,
    duration=10.0,
    arm=False,
    rate=20.0,
    out=sys.stdout,
    err=sys.stderr,
    signing_key=None,
    calibrate=(),
    mode=None,
    forward=(),
    streams=(),
    tuner=None,
    tunes=None,
    tune_armed=False,
):
    """Run for ``duration`` s; returns an exit status: 0, or 1 when a command was refused, the link
    was lost, the vehicle failsafed or disarmed itself after the session armed it, or it refused
    the profile's set-points. Each failure is named on ``err`` at the end; what the vehicle says
    (STATUSTEXT) and the link's losses are printed on ``err`` as they happen.

    ``calibrate`` (any of ``"gyro"``, ``"level"``) runs a preflight calibration first; ``mode``
    (a name of :data:`codegen.modes.MODES`) is selected before arming; ``forward`` lists UDP
    ``(host, port)`` peers the link is passed on to (:class:`~groundstation.forward.Forwarder`);
    ``streams`` is ``[(message id, interval µs)]`` asked of the vehicle first. ``tunes``
    (``{axis: weights}``) are designed by ``tuner`` (:class:`~groundstation.tuning.Tuner`) and put in
    force before the mode and the arming (while armed in ATTITUDE only with ``tune_armed``).
    """
    status = 0
    with Link(device, baud=baud, tlog=log, signing_key=signing_key) as link, _forwarding(link, forward):
        try:
            link.wait_for(is_autopilot_heartbeat, timeout=10.0)
        except commands.LinkLostError:
            print(f"no vehicle heartbeat on {device} within 10 s", file=err)
            return 1
        print(f"vehicle {link.target[0]}/{link.target[1]} on {device}", file=err)
        watch = _Watch(link, err, time.monotonic(), armed_by_us=arm, sends_setpoints=profile is not None)
        link.listeners.append(watch)
        for msg_id, interval in streams:
            if not _verified(
                err,
                f"stream {msg_id} at {1e6 / interval:g} Hz refused",
                commands.set_message_interval,
                link,
                msg_id,
                interval,
            ):
                return 1
        if calibrate:
            bar = ProgressBar(err, "calibration")
            offsets = _verified(
                err,
                "calibration failed",
                commands.calibrate,
                link,
                gyro="gyro" in calibrate,
                level="level" in calibrate,
                on_progress=lambda p: bar.update(p / 100.0),
            )
            if offsets is None:
                bar.done("failed")
                return 1
            bar.done(", ".join(f"{k} {v:+.4f}" for k, v in sorted(offsets.items())))
        if tunes and not _tune(link, err, tuner, tunes, tune_armed):
            return 1
        if mode is not None and not _verified(err, f"mode {mode} refused", commands.set_mode, link, mode):
            return 1
        if arm and not _verified(err, "arm failed", commands.arm, link, True):
            return 1
        watch.armed = True if arm else watch.armed  # acknowledged: a later heartbeat that says disarmed is news
        t0 = time.monotonic()
        period, next_sp, last = 1.0 / rate, t0, None
        bar = ProgressBar(err, "profile" if profile is not None else "recording")
        with _ends_on_sigterm() as ended:
            try:
                while (now := time.monotonic()) - t0 < duration and not ended.is_set():
                    link.poll()
                    watch.check_link()
                    if profile is not None and now >= next_sp:
                        sp = profile(now - t0)
                        if last is None or (sp != last).any() or now - next_sp > 0.5:
                            commands.set_attitude(link, *sp, wait_echo=False)
                            last = sp
                        next_sp = now + period
                    bar.update((now - t0) / duration)
                    time.sleep(0.002)
            except KeyboardInterrupt:
                bar.done(f"interrupted after {time.monotonic() - t0:.1f} s")
                _summary(link, out, signing_key)
                raise
        bar.done(f"{duration:g} s" if not ended.is_set() else f"ended by SIGTERM after {time.monotonic() - t0:.1f} s")
        watch.disarming = True
        if arm and watch.armed is not False and not _verified(err, "disarm failed", commands.arm, link, False):
            status = 1
        _summary(link, out, signing_key)
        watch.check_link()
        for why in watch.failures:
            print(f"failed: {why}", file=err)
        if watch.failures:
            status = 1
    return status
