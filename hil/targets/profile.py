"""Instructions per control step on QEMU's emulated Cortex-M, part by part.

The profile image (``boards/profile_main.c.j2``) times each part with SysTick; under
``-icount shift=S`` QEMU executes one instruction every 2**S ns of virtual time and SysTick
ticks every 40 ns (25 MHz), so ``instructions = ticks * 40 / 2**S``. The measurement's own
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
PARTS = ("mavlink_parse", "convert", "ekf_predict", "ekf_update", "control_law", "mixer", "integrator",
         "mavlink_pack", "telemetry", "core_step")  # fmt: skip


def elf_sizes(elf):
    """Flash (text + data) and RAM (data + bss) bytes of an ELF, from arm-none-eabi-size."""
    r = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in r.stdout.splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


def profile(spec, target, numeric="fixed", steps=400, timeout=300.0):
    """Run the profile image of ``spec`` on ``target`` in QEMU.

    Returns
    -------
    dict
        ``{"instructions": {part: per step}, "nop1000": measured (1002 expected), "sizes": ELF sizes of the
        flight image}``
    """
    tg = TARGETS[target]
    ns_per_tick = 1e9 / tg.tick_hz
    with tempfile.TemporaryDirectory(prefix="lqigdg_prof_") as tmp:
        elf = build_firmware(spec, Path(tmp) / "p", numeric=numeric, target=target, image="profile", steps=steps)
        flight = build_firmware(spec, Path(tmp) / "f", numeric=numeric, target=target)
        argv = [qemu_binary(), "-M", tg.qemu_machine, "-display", "none", "-monitor", "none", "-nodefaults",
                "-kernel", str(elf), "-serial", "stdio", "-icount", f"shift={SHIFT},sleep=off"]  # fmt: skip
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
    if "core_step" not in rows:
        raise RuntimeError(f"the profile image on {target} printed no results")
    per_insn = 2.0**SHIFT / ns_per_tick  # ticks per instruction
    over = rows["overhead"][0] / rows["overhead"][1]
    insns = {p: (rows[p][0] / rows[p][1] - over) / per_insn for p in PARTS}
    nop = (rows["nop1000"][0] / rows["nop1000"][1] - over) / per_insn
    return {"instructions": insns, "nop1000": nop, "sizes": sizes, "steps": steps}
