"""SITL real-time factor (simulated s per wall s) at the rig's rate and at 1 kHz, two transports.

Run: ``.venv/bin/python benchmarks/bench_sitl.py [CONFIG] [--qemu]``. In one run: the MAVLink lockstep
(firmware process, TCP simulator link, UDP ground-station link) with its simulator side compiled
(:mod:`hil.sim.lockstep_kernel`) and exchange by exchange from Python, and the in-process
reference loop (same compiled plant, the generated core called from the compiled loop through
its C entry point); the ratio is what the lockstep costs. The lockstep's simulator and firmware
share one CPU (:meth:`hil.sim.lockstep.MavlinkSitl._share_one_cpu`). In the compiled lockstep the
ground station records its telemetry as it arrives and decodes it when next read, after the run.

Last, the floor of any lockstep here: ``socket_round_trip.c`` hands the two messages of one
exchange back and forth between two processes on one CPU with nothing computed, over TCP and over
a Unix-domain socket pair, and times one telemetry datagram's send. A lockstep period is at least
the in-process period ``P`` (the same plant and core), plus one exchange, plus the sends of the
telemetry the firmware emits in a period, so the ratio can never pass
``P / (P + exchange + telemetry · send)``; the benchmark prints it for both sockets.

With ``--qemu``, the same lockstep with the firmware on the emulated Cortex-M3 (QEMU's
``mps2-an385``), its threads and the simulator on one CPU as :class:`MavlinkSitl` runs them, and
left to the scheduler across every CPU: the ratio is what sharing one CPU saves a HIL flight.
"""

import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from codegen.spec import load_spec, parse_spec
from hil.build import build_firmware
from hil.sim.inprocess import build_core, run
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import PlantOptions
from hil.sim.scenarios import build

SECONDS = 10.0
HERE = Path(__file__).resolve().parent


def link_floors_us(repeats=3):
    """``socket_round_trip.c``'s figures, the best of ``repeats`` runs each, in microseconds: one
    exchange over TCP and over a Unix-domain socket pair, and one telemetry datagram sent."""
    with tempfile.TemporaryDirectory() as d:
        exe = Path(d) / "socket_round_trip"
        subprocess.run(
            [
                "gcc",
                "-std=c99",
                "-O2",
                "-Wall",
                "-Wextra",
                "-Werror",
                str(HERE / "socket_round_trip.c"),
                "-o",
                str(exe),
            ],
            check=True,
        )
        cpu = str(min(os.sched_getaffinity(0)))
        n = {"tcp": 200000, "unix": 200000, "udp": 100000}
        return {
            mode: min(
                float(
                    subprocess.run(
                        [str(exe), mode, str(n[mode]), cpu], capture_output=True, text=True, check=True
                    ).stdout
                )
                for _ in range(repeats)
            )
            for mode in n
        }


def rtf(spec):
    sc = build(spec)["level"]
    opts = PlantOptions(seed=1)
    core = build_core(spec)
    run(spec, core, 1.0, sc.reference, opts, sc.x0)  # the compiled plant's first call loads its cache
    t0 = time.perf_counter()
    run(spec, core, SECONDS, sc.reference, opts, sc.x0)
    inproc = SECONDS / (time.perf_counter() - t0)
    with tempfile.TemporaryDirectory(prefix="lqigdg_bench_") as d:
        exe = build_firmware(spec, d)
        mav = {}
        for compiled in (True, False):
            with MavlinkSitl(exe) as sim:
                sim.run(spec, 1.0, sc.reference, opts, sc.x0, compiled=compiled)  # armed, the kernels loaded
                before = len(sim.telemetry)
                t0 = time.perf_counter()
                sim.run(spec, SECONDS, sc.reference, opts, sc.x0, compiled=compiled)
                mav[compiled] = SECONDS / (time.perf_counter() - t0)
                if compiled:  # the messages the firmware sent the ground station, in the run the ceiling bounds
                    sent = len(sim.telemetry) - before
    return inproc, mav[True], mav[False], sent * spec.control.Ts / SECONDS


def qemu_rtf(spec, target="qemu-mps2-an385", repeats=3):
    """The level scenario's real-time factor on ``target`` in QEMU, the best of ``repeats`` flights
    each: ``(one CPU, every CPU)``."""
    from hil.targets.qemu import qemu_launcher

    sc = build(spec)["level"]
    shared = MavlinkSitl._share_one_cpu
    best = {}
    with tempfile.TemporaryDirectory(prefix="lqigdg_bench_") as d:
        exe = build_firmware(spec, d, target=target)
        try:
            for mode in ("one CPU", "every CPU"):
                if mode == "every CPU":
                    MavlinkSitl._share_one_cpu = lambda self: None
                for _ in range(repeats):
                    with MavlinkSitl(exe, launcher=qemu_launcher(target), timeout=15) as sim:
                        t0 = time.perf_counter()
                        sim.run(spec, sc.duration, sc.reference, sc.plant, sc.x0)
                        best[mode] = max(best.get(mode, 0.0), sc.duration / (time.perf_counter() - t0))
        finally:
            MavlinkSitl._share_one_cpu = shared
    return best["one CPU"], best["every CPU"]


def main_qemu(config="configs/default.toml"):
    one, every = qemu_rtf(load_spec(config))
    print(
        f"HIL on QEMU's mps2-an385, the level scenario: {one:.2f}x real time with QEMU and the simulator "
        f"on one CPU, {every:.2f}x across every CPU (one CPU / every CPU = {one / every:.2f})"
    )


def main(config="configs/default.toml"):
    spec = load_spec(config)
    text = open(config).read().replace(f"Ts = {spec.control.Ts:g}", "Ts = 0.001")
    fast = parse_spec(tomllib.loads(text), config + " @1kHz")
    print(f"SITL real-time factor ({SECONDS:g} s of the level scenario, 2 cores):")
    periods = {}
    for s in (spec, fast):
        inproc, mav, loop, telemetry = rtf(s)
        periods[s.control.Ts] = (1e6 * s.control.Ts / inproc, 1e6 * s.control.Ts / mav, telemetry)
        print(
            f"  {1 / s.control.Ts:>5.0f} Hz: MAVLink lockstep {mav:6.1f}x (exchange by exchange {loop:5.1f}x)   "
            f"in-process reference {inproc:6.1f}x   lockstep/in-process = {mav / inproc:.2f}"
        )
    floor = link_floors_us()
    print(
        f"  with nothing computed (socket_round_trip.c, one CPU): one exchange {floor['tcp']:.2f} us over TCP, "
        f"{floor['unix']:.2f} us over a Unix socket pair; one telemetry datagram sent "
        f"{floor['udp']:.2f} us"
    )
    for Ts, (p_in, p_mav, telemetry) in periods.items():
        least = {m: p_in + floor[m] + telemetry * floor["udp"] for m in ("tcp", "unix")}
        print(
            f"  {1 / Ts:>5.0f} Hz: a period in-process {p_in:.2f} us, in lockstep {p_mav:.2f} us; with "
            f"{telemetry:.2f} telemetry messages a period, no lockstep can pass {p_in / least['tcp']:.2f} (TCP) "
            f"or {p_in / least['unix']:.2f} (Unix socket) of the in-process speed"
        )
    sc = build(spec)["disturbance"]
    core = build_core(spec)
    t0 = time.perf_counter()
    run(spec, core, sc.duration, sc.reference, sc.plant, sc.x0)
    print(
        f"  in-process, the {sc.duration:g} s disturbance scenario a campaign flies: "
        f"{sc.duration / (time.perf_counter() - t0):.0f}x"
    )


if __name__ == "__main__":
    args = sys.argv[1:]
    (main_qemu if "--qemu" in args else main)(*(a for a in args if a != "--qemu"))
