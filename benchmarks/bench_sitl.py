"""SITL real-time factor (simulated s per wall s) at the rig's rate and at 1 kHz, two transports.

Run: ``.venv/bin/python benchmarks/bench_sitl.py [CONFIG]``. In one run: the MAVLink lockstep
(firmware process, TCP simulator link, UDP ground-station link) with its simulator side compiled
(:mod:`hil.sim.lockstep_kernel`) and exchange by exchange from Python, and the in-process
reference loop (same compiled plant, the generated core called from the compiled loop through
its C entry point); the ratio is what the lockstep costs. The lockstep's simulator and firmware
share one CPU (:meth:`hil.sim.lockstep.MavlinkSitl._share_one_cpu`). In the compiled lockstep the
ground station records its telemetry as it arrives and decodes it when next read, after the run.

Last, the floor of any lockstep here: ``socket_round_trip.c`` hands the two messages of one
exchange back and forth between two processes on one CPU with nothing computed. A lockstep period
is at least the in-process period (the same plant and core) plus that floor, so the ratio can
never exceed ``P / (P + floor)`` for the in-process period ``P``; the benchmark prints it.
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


def round_trip_floor_us(exchanges=200000, repeats=3):
    """Microseconds per lockstep exchange with nothing computed: the best of ``repeats`` runs."""
    with tempfile.TemporaryDirectory() as d:
        exe = Path(d) / "socket_round_trip"
        subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", str(HERE / "socket_round_trip.c"),
                        "-o", str(exe)], check=True)  # fmt: skip
        cpu = min(os.sched_getaffinity(0))
        runs = [float(subprocess.run([str(exe), str(exchanges), str(cpu)], capture_output=True, text=True,
                                     check=True).stdout)
                for _ in range(repeats)]  # fmt: skip
    return min(runs)


def rtf(spec):
    sc = build(spec)["level"]
    opts = PlantOptions(seed=1)
    core = build_core(spec)
    run(spec, core, 1.0, sc.reference, opts, sc.x0)  # the compiled plant's first call loads its cache
    t0 = time.perf_counter()
    run(spec, core, SECONDS, sc.reference, opts, sc.x0)
    inproc = SECONDS / (time.perf_counter() - t0)
    exe = build_firmware(spec, tempfile.mkdtemp(prefix="lqigdg_bench_"))
    mav = {}
    for compiled in (True, False):
        with MavlinkSitl(exe) as sim:
            sim.run(spec, 1.0, sc.reference, opts, sc.x0, compiled=compiled)  # armed, the kernels loaded
            t0 = time.perf_counter()
            sim.run(spec, SECONDS, sc.reference, opts, sc.x0, compiled=compiled)
            mav[compiled] = SECONDS / (time.perf_counter() - t0)
    return inproc, mav[True], mav[False]


def main(config="configs/default.toml"):
    spec = load_spec(config)
    text = open(config).read().replace(f"Ts = {spec.control.Ts:g}", "Ts = 0.001")
    fast = parse_spec(tomllib.loads(text), config + " @1kHz")
    print(f"SITL real-time factor ({SECONDS:g} s of the level scenario, 2 cores):")
    periods = {}
    for s in (spec, fast):
        inproc, mav, loop = rtf(s)
        periods[s.control.Ts] = (1e6 * s.control.Ts / inproc, 1e6 * s.control.Ts / mav)
        print(f"  {1 / s.control.Ts:>5.0f} Hz: MAVLink lockstep {mav:6.1f}x (exchange by exchange {loop:5.1f}x)   "
              f"in-process reference {inproc:6.1f}x   lockstep/in-process = {mav / inproc:.2f}")  # fmt: skip
    floor = round_trip_floor_us()
    print(f"  one exchange with nothing computed (socket_round_trip.c, one CPU): {floor:.2f} us")
    for Ts, (p_in, p_mav) in periods.items():
        print(f"  {1 / Ts:>5.0f} Hz: period in-process {p_in:.2f} us, lockstep {p_mav:.2f} us; no lockstep "
              f"can pass {p_in / (p_in + floor):.2f} of the in-process speed here")  # fmt: skip
    sc = build(spec)["disturbance"]
    core = build_core(spec)
    t0 = time.perf_counter()
    run(spec, core, sc.duration, sc.reference, sc.plant, sc.x0)
    print(f"  in-process, the {sc.duration:g} s disturbance scenario a campaign flies: "
          f"{sc.duration / (time.perf_counter() - t0):.0f}x")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])
