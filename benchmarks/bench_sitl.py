"""SITL real-time factor: simulated seconds per wall second, at the rig's rate and at 1 kHz.

Run: ``.venv/bin/python benchmarks/bench_sitl.py [CONFIG]``. Today this measures the in-process
lockstep (plant in Python, generated core through ctypes) — the reference loop that the
MAVLink lockstep of issue 4 will be compared with in the same run.
"""

import sys
import time

from codegen.spec import load_spec
from hil.loop import build_core, run
from hil.plant import PlantOptions
from hil.scenarios import build


def rtf(spec, seconds=10.0):
    core = build_core(spec)
    sc = build(spec)["level"]
    t0 = time.perf_counter()
    run(spec, core, seconds, sc.reference, PlantOptions(seed=1), sc.x0)
    wall = time.perf_counter() - t0
    return seconds / wall, wall / round(seconds / spec.control.Ts) * 1e6


def main(config="configs/default.toml"):
    spec = load_spec(config)
    text = open(config).read().replace(f"Ts = {spec.control.Ts:g}", "Ts = 0.001")
    import tomllib

    from codegen.spec import parse_spec

    fast = parse_spec(tomllib.loads(text), config + " @1kHz")
    for s in (spec, fast):
        f, us = rtf(s)
        print(f"in-process lockstep at {1 / s.control.Ts:.0f} Hz: real-time factor {f:.1f}x ({us:.0f} µs per period)")


if __name__ == "__main__":
    main(*sys.argv[1:])
