"""Instructions per control step on QEMU's emulated Cortex-M, part by part.

The profile image (``boards/profile_main.c.j2``) times each part with SysTick; under
``-icount shift=S`` QEMU executes one instruction every 2**S ns of virtual time and SysTick
ticks at the board's ``tick_hz`` of virtual time (25 MHz on MPS2, QEMU's system clock on the
STM32 parts), so ``instructions = ticks * 1e9 / tick_hz / 2**S``. The measurement's own
cost (two SysTick reads) is subtracted; a call of a function of exactly 1000 ``nop`` (1002
instructions with its BL and BX LR) is measured as a known answer. Instructions are not
cycles: on a real M3/M4, loads, branches and divides take more than one.
"""

import subprocess
import tempfile
from pathlib import Path

from ..build import build_firmware
from .boards import TARGETS
from .qemu import qemu_binary

__all__ = ["PARTS", "elf_sizes", "profile"]

SHIFT = 6
#: the core's parts as core_step runs them (it marks each one's end in the profile build)
CORE_PARTS = ("convert", "ekf_align", "ekf_predict", "ekf_update", "control_law", "mixer", "integrator", "output")
#: what the profile reports per step: the MAVLink work around the core, the core's parts and their sum
PARTS = ("mavlink_parse", *CORE_PARTS, "mavlink_pack", "telemetry", "core_step")


def elf_sizes(elf):
    """Flash (text + data) and RAM (data + bss) bytes of an ELF, from arm-none-eabi-size."""
    r = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in r.stdout.splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


def profile(spec, target, numeric="fixed", steps=400, timeout=300.0, unproven=False):
    """Run the profile image of ``spec`` on ``target`` in QEMU (``unproven``: every step without a
    bound on the covariance, :func:`~hil.build.build_firmware`'s worst step).

    Returns
    -------
    dict
        ``{"instructions": {part: per step}, "nop1000": measured (1002 expected), "sizes": ELF sizes of the
        flight image, "check": a sum of what the core answered (rotor commands, and the fixed build's
        state)}``
    """
    tg = TARGETS[target]
    ns_per_tick = 1e9 / tg.board.tick_hz
    with tempfile.TemporaryDirectory(prefix="lqigdg_prof_") as tmp:
        elf = build_firmware(
            spec, Path(tmp) / "p", numeric=numeric, target=target, image="profile", steps=steps, unproven=unproven
        )
        flight = build_firmware(spec, Path(tmp) / "f", numeric=numeric, target=target)
        serial = [a for link in tg.serial_order for a in ("-serial", "stdio" if link == "sim" else "null")]
        argv = [
            qemu_binary(),
            "-M",
            tg.qemu_machine,
            "-display",
            "none",
            "-monitor",
            "none",
            "-nodefaults",
            "-kernel",
            str(elf),
            *serial,
            "-icount",
            f"shift={SHIFT},sleep=off",
        ]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        rows = {}
        try:
            for line in proc.stdout:
                if line.strip() == "done":
                    break
                name, *vals = line.split()
                rows[name] = [int(v) for v in vals]
        finally:
            proc.kill()
            proc.wait()
        sizes = elf_sizes(flight)
    if not all(p in rows for p in CORE_PARTS):
        raise RuntimeError(f"the profile image on {target} printed no results")
    per_insn = 2.0**SHIFT / ns_per_tick  # ticks per instruction
    over = rows["overhead"][0] / rows["overhead"][1]  # a pair of tick reads
    mark = rows["mark_overhead"][0] / rows["mark_overhead"][1]  # a mark with nothing before it
    insns = {p: (rows[p][0] / rows[p][1] - over) / per_insn for p in ("mavlink_parse", "mavlink_pack", "telemetry")}
    for p in CORE_PARTS:  # per call of the part (align runs once, predict on every later step)
        ticks, calls = rows[p]
        insns[p] = (ticks / calls - mark) / per_insn if calls else 0.0
    insns["core_step"] = sum((rows[p][0] - rows[p][1] * mark) / steps for p in CORE_PARTS) / per_insn
    nop = (rows["nop1000"][0] / rows["nop1000"][1] - over) / per_insn
    return {"instructions": insns, "nop1000": nop, "sizes": sizes, "steps": steps, "check": rows["check"][0]}
