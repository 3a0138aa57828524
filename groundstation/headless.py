"""Headless ground station: connect, optionally arm, play a profile, record, summarise."""

import math
import sys
import time

from codegen.cli import ProgressBar

from . import commands
from .link import Link

__all__ = ["run_headless"]


def run_headless(device, *, baud=921600, log=None, profile=None, duration=10.0, arm=False, rate=20.0,
                 out=sys.stdout, err=sys.stderr, signing_key=None):  # fmt: skip
    """Run for ``duration`` s; returns an exit status (0 ok, 1 link lost or a command refused)."""
    status = 0
    with Link(device, baud=baud, tlog=log, signing_key=signing_key) as link:
        try:
            link.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() != 190, timeout=10.0)
        except commands.LinkLostError:
            print(f"no vehicle heartbeat on {device} within 10 s", file=err)
            return 1
        print(f"vehicle {link.target[0]}/{link.target[1]} on {device}", file=err)
        if arm:
            try:
                commands.arm(link, True)
            except (commands.CommandRefusedError, commands.LinkLostError) as e:
                print(f"arm failed: {e}", file=err)
                return 1
        t0 = time.monotonic()
        period, next_sp, last = 1.0 / rate, t0, None
        bar = ProgressBar(err, "profile" if profile is not None else "recording")
        while (now := time.monotonic()) - t0 < duration:
            link.poll()
            if profile is not None and now >= next_sp:
                sp = profile(now - t0)
                if last is None or (sp != last).any() or now - next_sp > 0.5:
                    commands.set_attitude(link, *sp, wait_echo=False)
                    last = sp
                next_sp = now + period
            bar.update((now - t0) / duration)
            time.sleep(0.002)
        bar.done(f"{duration:g} s")
        if arm:
            try:
                commands.arm(link, False)
            except (commands.CommandRefusedError, commands.LinkLostError) as e:
                print(f"disarm failed: {e}", file=err)
                status = 1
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
        for _, text in link.events:
            print(f"event: {text}", file=out)
        if link.lost:
            status = 1
    return status
