"""Benchmark of the generated core: operations per step, Cortex-M3 size, host time fixed vs float.

Run: ``.venv/bin/python benchmarks/bench_core.py [CONFIG]``. Times are measured in one run and
compared as a ratio; absolute host nanoseconds say little about an MCU (``benchmarks/bench_mcu.py`` counts
instructions on an emulated Cortex-M).
"""

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from codegen.fixedpoint.bitexact import operations_per_call
from codegen.generate import generate_files
from codegen.render import write
from codegen.render.context import operations_text
from codegen.spec import load_spec
from hil.build.toolchain import CORE_WARNINGS, TOOLCHAINS

HERE = Path(__file__).resolve().parent
M3 = TOOLCHAINS["cortex-m3"]


def arm_size(core, opt, out):
    objs = []
    for c in sorted(core.glob("*.c")):
        o = out / f"{c.stem}{opt}.o"
        subprocess.run([M3.cc, *M3.cflags, *CORE_WARNINGS, opt, "-c", str(c), "-o", str(o)], check=True)
        objs.append(str(o))
    rows = subprocess.run(["arm-none-eabi-size", "-t", *objs], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in rows.stdout.strip().splitlines()[-1].split()[:3])
    return text, data, bss


def host_ns(core, out, n=200000, repeats=5):
    exe = out / "driver"
    srcs = [str(HERE / "core_driver.c"), *sorted(str(c) for c in core.glob("*.c"))]
    subprocess.run(["gcc", "-std=c99", "-O2", f"-I{core}", *srcs, "-o", str(exe), "-lm"], check=True)
    runs = [
        float(subprocess.run([str(exe), str(n)], capture_output=True, text=True, check=True).stdout.split()[0])
        for _ in range(repeats)
    ]
    return min(runs)


def main(config="configs/default.toml"):
    spec = load_spec(config)
    if shutil.which("arm-none-eabi-gcc") is None:
        sys.exit("arm-none-eabi-gcc missing: run `make sysdeps`")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for numeric in ("fixed", "float"):
            d = Path(tmp) / numeric
            files, plan = generate_files(spec, numeric)
            write(d, files)
            core = d / "core"
            results[numeric] = {
                "size_Os": arm_size(core, "-Os", d),
                "size_O2": arm_size(core, "-O2", d),
                "host_ns": host_ns(core, d),
            }
        ops = operations_per_call(plan)
    print(f"rig {spec.name!r}: {config}")
    print("operations per call (counted by the bit-exact model; every scalar accepted):")
    for k, v in ops.items():
        print(f"  {k:<8} {operations_text(v)}")
    print("Cortex-M3 (arm-none-eabi-gcc, text / data / bss bytes):")
    for numeric, r in results.items():
        print(
            f"  {numeric:<6} -Os {r['size_Os'][0]:>6} / {r['size_Os'][1]} / {r['size_Os'][2]}"
            f"    -O2 {r['size_O2'][0]:>6} / {r['size_O2'][1]} / {r['size_O2'][2]}"
        )
    f, fl = results["fixed"]["host_ns"], results["float"]["host_ns"]
    print(
        f"host time per step (gcc -O2, best of 5 x 200k steps): fixed {f:.0f} ns, float {fl:.0f} ns, "
        f"fixed/float = {f / fl:.2f}"
    )
    return results


if __name__ == "__main__":
    main(*sys.argv[1:])
