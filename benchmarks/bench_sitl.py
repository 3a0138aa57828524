"""SITL real-time factor (simulated s per wall s) at the rig's rate and at 1 kHz, two transports.

Run: ``.venv/bin/python benchmarks/bench_sitl.py [CONFIG]``. In one run: the MAVLink lockstep
(firmware process, TCP simulator link, UDP ground-station link) with its simulator side compiled
(:mod:`hil.sim.lockstep_kernel`) and exchange by exchange from Python, and the in-process
reference loop (same compiled plant, the generated core called from the compiled loop through
its C entry point); the ratio is what the lockstep costs. The lockstep's simulator and firmware
share one CPU (:meth:`hil.sim.lockstep.MavlinkSitl._share_one_cpu`). In the compiled lockstep the
ground station records its telemetry as it arrives and decodes it when next read, after the run.
"""

import sys
import tempfile
import time
import tomllib

from codegen.spec import load_spec, parse_spec
from hil.build import build_firmware
from hil.sim.inprocess import build_core, run
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import PlantOptions
from hil.sim.scenarios import build

SECONDS = 10.0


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
    for s in (spec, fast):
        inproc, mav, loop = rtf(s)
        print(f"  {1 / s.control.Ts:>5.0f} Hz: MAVLink lockstep {mav:6.1f}x (exchange by exchange {loop:5.1f}x)   "
              f"in-process reference {inproc:6.1f}x   lockstep/in-process = {mav / inproc:.2f}")  # fmt: skip
    sc = build(spec)["disturbance"]
    core = build_core(spec)
    t0 = time.perf_counter()
    run(spec, core, sc.duration, sc.reference, sc.plant, sc.x0)
    print(f"  in-process, the {sc.duration:g} s disturbance scenario a campaign flies: "
          f"{sc.duration / (time.perf_counter() - t0):.0f}x")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])
