"""The control step on the emulated MCU: instructions per part, flash and RAM, fixed against float.

QEMU's ``-icount`` makes SysTick count instructions (see ``hil/profile.py``); the M3
(mps2-an385) has no FPU, so its float build is soft-float, while the M4 (mps2-an386) has
one. The last column is the share of a control period the step would take on a 1-IPC core at
``--mhz`` (84 by default, the STM32F401's clock): a lower bound, since real Cortex-M cores
need more than one cycle for loads, branches and divides.

Run: ``.venv/bin/python benchmarks/bench_mcu.py [CONFIG] [--steps N] [--mhz F] [--json FILE]``
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.spec import load_spec
from hil.targets.profile import PARTS, profile

VARIANTS = [("qemu-mps2-an385", "fixed"), ("qemu-mps2-an385", "float"), ("qemu-mps2-an386", "fixed"),
            ("qemu-mps2-an386", "float")]  # fmt: skip


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default="configs/default.toml")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--mhz", type=float, default=84.0)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    spec = load_spec(a.config)
    res = {f"{t}/{n}": profile(spec, t, n, steps=a.steps) for t, n in VARIANTS}
    names = list(res)
    print(f"instructions per control step ({a.steps} steps, -icount; known answer 1002: "
          + ", ".join(f"{r['nop1000']:.1f}" for r in res.values()) + ")")  # fmt: skip
    print(f"{'part':<14}" + "".join(f"{n.replace('qemu-mps2-', ''):>15}" for n in names))
    for part in PARTS:
        print(f"{part:<14}" + "".join(f"{res[n]['instructions'][part]:>15.0f}" for n in names))
    step_us = 1e6 * spec.control.Ts
    full = {n: r["instructions"]["core_step"] + r["instructions"]["mavlink_parse"] + r["instructions"]["mavlink_pack"]
            for n, r in res.items()}  # fmt: skip
    print(f"{'step+MAVLink':<14}" + "".join(f"{full[n]:>15.0f}" for n in names))
    print(f"{'% of period':<14}" + "".join(f"{100 * full[n] / a.mhz / step_us:>14.1f}%" for n in names))
    print(f"{'flash B':<14}" + "".join(f"{r['sizes']['flash']:>15}" for r in res.values()))
    print(f"{'RAM B':<14}" + "".join(f"{r['sizes']['ram']:>15}" for r in res.values()))
    step = {n: r["instructions"]["core_step"] for n, r in res.items()}
    m3 = step["qemu-mps2-an385/float"] / step["qemu-mps2-an385/fixed"]
    m4 = step["qemu-mps2-an386/float"] / step["qemu-mps2-an386/fixed"]
    print(f"core_step float / fixed: M3 (soft-float) {m3:.2f}, M4 (FPU) {m4:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
