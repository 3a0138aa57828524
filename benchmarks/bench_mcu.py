"""The control step on the emulated MCU: instructions per part, flash and RAM, fixed against float.

QEMU's ``-icount`` makes SysTick count instructions (see ``hil/profile.py``); the M3
(mps2-an385) has no FPU, so its float build is soft-float, while the M4 (mps2-an386) has
one. The last column is the share of a control period the step would take on a 1-IPC core at
``--mhz`` (84 by default, the STM32F401's clock): a lower bound, since real Cortex-M cores
need more than one cycle for loads, branches and divides.

The STM32F405/F205 and the Cortex-M0 (micro:bit) follow: the M0 with the full EKF and with the
steady-state estimator at 250 Hz, and with the full EKF at 50 Hz (``configs/microbit.toml``),
each as a share of a 16 MHz nRF51 and a 48 MHz STM32F0 period.

Run: ``.venv/bin/python benchmarks/bench_mcu.py [CONFIG] [--steps N] [--mhz F] [--json FILE]``
"""

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.spec import load_spec
from hil.targets.profile import PARTS, profile

VARIANTS = [
    ("qemu-mps2-an385", "fixed"),
    ("qemu-mps2-an385", "float"),
    ("qemu-mps2-an386", "fixed"),
    ("qemu-mps2-an386", "float"),
]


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
    print(
        f"instructions per control step ({a.steps} steps, -icount; known answer 1002: "
        + ", ".join(f"{r['nop1000']:.1f}" for r in res.values())
        + ")"
    )
    print(f"{'part':<14}" + "".join(f"{n.replace('qemu-mps2-', ''):>15}" for n in names))
    for part in PARTS:
        print(f"{part:<14}" + "".join(f"{res[n]['instructions'][part]:>15.0f}" for n in names))
    step_us = 1e6 * spec.control.Ts
    full = {
        n: r["instructions"]["core_step"] + r["instructions"]["mavlink_parse"] + r["instructions"]["mavlink_pack"]
        for n, r in res.items()
    }
    print(f"{'step+MAVLink':<14}" + "".join(f"{full[n]:>15.0f}" for n in names))
    print(f"{'% of period':<14}" + "".join(f"{100 * full[n] / a.mhz / step_us:>14.1f}%" for n in names))
    print(f"{'% of 72 MHz':<14}" + "".join(f"{100 * full[n] / 72.0 / step_us:>14.1f}%" for n in names))
    print(f"{'flash B':<14}" + "".join(f"{r['sizes']['flash']:>15}" for r in res.values()))
    print(f"{'RAM B':<14}" + "".join(f"{r['sizes']['ram']:>15}" for r in res.values()))
    step = {n: r["instructions"]["core_step"] for n, r in res.items()}
    m3 = step["qemu-mps2-an385/float"] / step["qemu-mps2-an385/fixed"]
    m4 = step["qemu-mps2-an386/float"] / step["qemu-mps2-an386/fixed"]
    print(f"core_step float / fixed: M3 (soft-float) {m3:.2f}, M4 (FPU) {m4:.2f}")
    others = _other_parts(a.steps, a.config)
    others["1khz"] = _one_khz(a.steps, a.config)
    others["steady_state"] = _steady_state(a.steps, a.config)
    others["unproven"] = _unproven(spec, a.steps, res["qemu-mps2-an385/fixed"])
    others["stack"] = _stack(spec)
    others["cycles"] = _cycles(spec, a.config)
    if a.json:
        Path(a.json).write_text(json.dumps({**res, **others}, indent=1))


def _stack(spec):
    """The core's worst stack depth from ``<p>_core_step`` on the M3, fixed: each function's frame
    from GCC's ``-fcallgraph-info=su`` and the deepest path through the call graph (the core has
    no recursion: a cycle would raise)."""
    import re
    import subprocess
    import tempfile

    from codegen.generate import generate_files
    from codegen.render import write
    from hil.build.toolchain import CORE_WARNINGS, TOOLCHAINS

    tc = TOOLCHAINS["cortex-m3"]
    frames, calls = {}, {}
    with tempfile.TemporaryDirectory() as d:
        files, plan = generate_files(spec, "fixed")
        write(d, files)
        core = Path(d) / "core"
        for c in sorted(core.glob("*.c")):
            subprocess.run(
                [
                    tc.cc,
                    *CORE_WARNINGS,
                    tc.core_optimisation("fixed"),
                    *tc.cflags,
                    "-fstack-usage",
                    "-fcallgraph-info=su",
                    "-c",
                    str(c),
                    "-o",
                    str(c.with_suffix(".o")),
                ],
                check=True,
                cwd=core,
            )
            text = c.with_suffix(".ci").read_text()
            for name, size in re.findall(r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes', text):
                frames[name] = int(size)
            for a, b in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
                calls.setdefault(a, set()).add(b)

    def depth(f, path=()):
        if f in path:
            raise RuntimeError(f"recursion in the core: {' -> '.join((*path, f))}")
        below = [depth(g, (*path, f)) for g in calls.get(f, ())]
        worst = max(below, key=lambda x: x[0], default=(0, ()))
        return frames.get(f, 0) + worst[0], (f, *worst[1])

    total, chain = depth(f"{plan.prefix}_core_step")
    chain = [f.rsplit(":", 1)[-1] for f in chain]  # a static function's title carries its file
    print(
        f"\ncore stack, M3 fixed: {total} B worst, along {' -> '.join(chain)} "
        "(library helpers such as memset and memcpy not counted)"
    )
    return {"bytes": total, "path": list(chain)}


def _variant(config, old, new, label):
    """The rig of ``config`` with the text ``old`` replaced by ``new`` (which must be there)."""
    import tomllib

    from codegen.spec import parse_spec

    text = Path(config).read_text()
    if old not in text:
        raise SystemExit(f"{config}: no {old!r} to make the {label} variant from")
    return parse_spec(tomllib.loads(text.replace(old, new)), f"{config} ({label})")


def _steady_state(steps, config):
    """The default rig with the steady-state estimator (a constant gain) on the M3, fixed."""
    spec = _variant(config, 'kind = "ekf"', 'kind = "steady_state"', "steady-state estimator")
    r = profile(spec, "qemu-mps2-an385", "fixed", steps=steps)
    ins = r["instructions"]
    print(
        f"\nsteady-state estimator, M3 fixed: core step {ins['core_step']:.0f} (predict {ins['ekf_predict']:.0f}, "
        f"update {ins['ekf_update']:.0f}, mixer {ins['mixer']:.0f}), flash {r['sizes']['flash']} B"
    )
    return r


def _unproven(spec, steps, proven):
    """The M3 fixed step when no covariance proof holds: the predict and every rank-one update
    saturating, entry by entry (each step starts with no bound on P~)."""
    r = profile(spec, "qemu-mps2-an385", "fixed", steps=steps, unproven=True)
    ins, was = r["instructions"], proven["instructions"]
    print(
        f"\nworst step, M3 fixed (no covariance proof holds): core step {ins['core_step']:.0f} "
        f"(predict {ins['ekf_predict']:.0f}, update {ins['ekf_update']:.0f}), against {was['core_step']:.0f} "
        f"with the proofs"
    )
    return r


def _one_khz(steps, config):
    """The default rig's 1 kHz variant (Ts = 1 ms) on the M3, fixed: its share of a 72 MHz
    Cortex-M3 and an 84 MHz STM32F401 at one instruction per cycle."""
    fast = _variant(config, "Ts = 0.004", "Ts = 0.001", "1 kHz")
    r = profile(fast, "qemu-mps2-an385", "fixed", steps=steps)
    ins = r["instructions"]
    total = ins["core_step"] + ins["mavlink_parse"] + ins["mavlink_pack"]
    print(
        f"\n1 kHz variant, M3 fixed: core step {ins['core_step']:.0f}, with MAVLink {total:.0f} instructions: "
        f"{100 * total / 72e3:.1f} % of a 72 MHz Cortex-M3, {100 * total / 84e3:.1f} % of an 84 MHz STM32F401 "
        f"(flash {r['sizes']['flash']} B)"
    )
    return r


def _cycles(spec, config):
    """Cycles of the core step on a Cortex-M3, best and worst case (:mod:`hil.targets.cycles`), at the
    rig's rate and for its 1 kHz variant, as a share of a 72 MHz Cortex-M3 and an 84 MHz STM32F401."""
    from statistics import mean

    from hil.targets.cycles import call_costs, trace_profile_image

    p = spec.codegen.prefix
    out = {}
    print("\ncycle estimate, M3 fixed: Cortex-M3 timings on QEMU's executed instructions, zero-wait-state memory")
    for label, s in (("default", spec), ("1 kHz", _variant(config, "Ts = 0.004", "Ts = 0.001", "1 kHz"))):
        blocks, runs = trace_profile_image(s, "qemu-mps2-an385", "fixed", steps=12)
        nop = call_costs(blocks, runs, "nop1000", "main")[0]
        calls = call_costs(blocks, runs, f"{p}_core_step", "main", exclude=(f"{p}_profile_mark", f"{p}_board_ticks"))
        steady = calls[1:]  # the first step aligns instead of predicting
        n, best, worst = (mean(getattr(c, k) for c in steady) for k in ("instructions", "best", "worst"))
        rate = 1.0 / s.control.Ts
        share = ", ".join(
            f"{100 * best * rate / (mhz * 1e6):.1f}-{100 * worst * rate / (mhz * 1e6):.1f} % of {mhz} MHz"
            for mhz in (72, 84)
        )
        print(
            f"  {label} ({rate:.0f} Hz): core step {n:.0f} instructions, {best:.0f}-{worst:.0f} cycles "
            f"({best / n:.2f}-{worst / n:.2f} per instruction): {share}; known answer {nop.instructions} "
            f"instructions, {nop.best}-{nop.worst} cycles (1001, 1002-1004)"
        )
        out[label] = {"instructions": n, "best": best, "worst": worst}
    return out


#: the other emulated parts: (target, numeric, config) and the clocks whose period share is printed
M0_CLOCKS = {"nRF51 16 MHz": 16, "STM32F0 48 MHz": 48}
OTHER_PARTS = [
    ("qemu-netduinoplus2", "fixed", None, None, {"STM32F405 168 MHz": 168}),
    ("qemu-netduinoplus2", "float", None, None, {"STM32F405 168 MHz": 168}),
    ("qemu-netduino2", "fixed", None, None, {"STM32F205 120 MHz": 120}),
    ("qemu-microbit", "fixed", None, None, M0_CLOCKS),
    ("qemu-microbit", "fixed", None, "steady_state", M0_CLOCKS),
    ("qemu-microbit", "fixed", "configs/microbit.toml", None, M0_CLOCKS),
]


def _other_parts(steps, config):
    """The STM32 parts and the Cortex-M0: the step with its MAVLink work, and its share of a
    control period on the named parts' clocks at one instruction per cycle (a lower bound)."""
    print("\nthe other emulated parts: core step + MAVLink parse, pack and telemetry per control step")
    out = {}
    for target, numeric, cfg, estimator, clocks in OTHER_PARTS:
        spec = load_spec(cfg or config)
        if estimator is not None:
            spec = replace(spec, estimator=replace(spec.estimator, kind=estimator))
        r = profile(spec, target, numeric, steps=steps)
        ins = r["instructions"]
        total = ins["core_step"] + ins["mavlink_parse"] + ins["mavlink_pack"] + ins["telemetry"]
        rate = 1.0 / spec.control.Ts
        shares = ", ".join(f"{name} {100 * total * rate / (mhz * 1e6):.0f} %" for name, mhz in clocks.items())
        label = f"{target}/{numeric} {spec.estimator.kind} {rate:.0f} Hz"
        print(f"  {label:<44} core {ins['core_step']:>7.0f}  all {total:>7.0f}  at {rate:.0f} Hz: {shares}")
        print(f"  {'':<44} flash {r['sizes']['flash']} B, RAM {r['sizes']['ram']} B; known answer {r['nop1000']:.1f}")
        out[label] = r
    return out


if __name__ == "__main__":
    main()
