"""Cycles of a call on a Cortex-M3: QEMU's trace of the executed instructions, the core's timings applied.

``-icount`` counts instructions; a Cortex-M3 spends more than one cycle on loads, long
multiplies, divides and taken branches. This module runs the profile image under QEMU with
``-d in_asm,exec,nochain``, which logs every translated block's instructions once and every
execution of a block, and walks the executions of one function call, the callees included, from
its first block to the caller's next. Every instruction is charged the cycles of the Cortex-M3
Technical Reference Manual (r2p1, table 18.1), as a best and a worst case:

- a load or store is 2 cycles, or 1 when it pipelines with a neighbouring one;
- SMULL/UMULL take 3 to 5 cycles and SMLAL/UMLAL 4 to 7 (early termination);
- UDIV/SDIV take 2 to 12;
- a taken branch refills the pipeline (P = 1 to 3 cycles);
- LDM/STM/PUSH/POP take 1 + N.

Memory is taken as zero-wait-state: flash wait states (two at 72 MHz on an STM32F1, partly hidden
by its prefetch buffer) come on top. An instruction skipped inside an IT block is charged as if
it ran, which is a slight over-estimate.
"""

import re
import subprocess
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from ..build import build_firmware
from .boards import TARGETS
from .qemu import qemu_binary

__all__ = ["M3_CYCLES", "CallCost", "call_costs", "classify", "parse_trace", "trace_profile_image"]

#: (best, worst) cycles of each instruction class on a Cortex-M3; branches add P when taken
M3_CYCLES = {
    "alu": (1, 1),
    "it": (0, 1),
    "mul": (1, 1),
    "mla": (2, 2),
    "mull": (3, 5),
    "mlal": (4, 7),
    "div": (2, 12),
    "load": (1, 2),
    "store": (1, 2),
    "pair": (3, 3),  # LDRD/STRD
    "multiple": (1, 1),  # LDM/STM/PUSH/POP, plus one cycle per register
    "branch": (1, 1),  # plus the refill when taken
    "table_branch": (2, 2),  # TBB/TBH, plus the refill
}
REFILL = (1, 3)  #: P, the pipeline refill of a taken branch

_ALU = set(
    "mov mvn add adc sub sbc rsb and orr orn eor bic lsl lsr asr ror rrx cmp cmn tst teq neg sxtb sxth uxtb "
    "uxth ubfx sbfx bfi bfc clz rbit rev rev16 revsh ssat usat adr movw movt nop addw subw mrs msr cpsid cpsie "
    "dmb dsb isb sev wfi wfe yield bkpt svc".split()
)
_CLASS = {
    **{m: "alu" for m in _ALU},
    "mul": "mul",
    "mla": "mla",
    "mls": "mla",
    "smull": "mull",
    "umull": "mull",
    "smlal": "mlal",
    "umlal": "mlal",
    "sdiv": "div",
    "udiv": "div",
    **{m: "load" for m in ("ldr", "ldrb", "ldrh", "ldrsb", "ldrsh", "ldrex", "ldrexb", "ldrexh")},
    **{m: "store" for m in ("str", "strb", "strh", "strex", "strexb", "strexh")},
    "ldrd": "pair",
    "strd": "pair",
    **{m: "multiple" for m in ("ldm", "ldmia", "ldmdb", "stm", "stmia", "stmdb", "push", "pop")},
    **{m: "branch" for m in ("b", "bl", "bx", "blx", "cbz", "cbnz")},
    "tbb": "table_branch",
    "tbh": "table_branch",
}
_CONDITIONS = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")

_IN = re.compile(r"^IN: ?(\S*)")
_INSN = re.compile(r"^0x([0-9a-f]+):\s+([0-9a-f]{4}(?: [0-9a-f]{4})?)\s+(\S+)\s*(.*)$")
_TRACE = re.compile(r"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/[0-9a-f]+/[0-9a-f]+\] ?(\S*)")


@dataclass(frozen=True)
class Insn:
    """One instruction of a translated block."""

    pc: int
    size: int
    cls: str
    registers: int  #: registers moved by LDM/STM/PUSH/POP
    writes_pc: bool


@dataclass
class CallCost:
    """What one call executed: instructions, cycles (best, worst) and instructions per class."""

    instructions: int = 0
    best: int = 0
    worst: int = 0
    by_class: Counter = field(default_factory=Counter)


def classify(mnemonic):
    """The :data:`M3_CYCLES` class of a disassembled mnemonic (``adds``, ``bne.n``, ``ldrbeq.w``, ...).

    Raises
    ------
    ValueError
        For a mnemonic the table does not time.
    """
    m = mnemonic.lower().split(".")[0]
    if re.fullmatch(r"it[te]{0,3}", m):
        return "it"
    if m in _CLASS:
        return _CLASS[m]
    for cut in (2, 1, 3):  # a condition (bls is b + ls, not bl + s), the flag-setting s, or both
        base, rest = m[:-cut], m[-cut:]
        if base in _CLASS and (rest in _CONDITIONS or rest == "s" or (rest[0] == "s" and rest[1:] in _CONDITIONS)):
            return _CLASS[base]
    raise ValueError(f"no Cortex-M3 timing for {mnemonic!r}")


def _insn(pc, hexwords, mnemonic, operands):
    cls = classify(mnemonic)
    regs = 0
    if cls == "multiple":
        inside = operands[operands.find("{") + 1 : operands.find("}")]
        regs = len([r for r in inside.split(",") if r.strip()])
    writes_pc = (cls == "multiple" and "pc" in operands and mnemonic.startswith(("pop", "ldm"))) or (
        cls == "load" and operands.startswith("pc")
    )
    return Insn(pc, 2 * len(hexwords.split()), cls, regs, writes_pc)


def parse_trace(lines):
    """Blocks (start pc -> instructions) and the executions ``[(pc, symbol)]`` of a QEMU log."""
    blocks, runs, current = {}, [], None
    for line in lines:
        t = _TRACE.match(line)
        if t:
            runs.append((int(t.group(1), 16), t.group(2)))
            current = None
            continue
        if _IN.match(line):
            current = []
            continue
        i = _INSN.match(line)
        if i and current is not None:
            ins = _insn(int(i.group(1), 16), i.group(2), i.group(3), i.group(4))
            if not current:
                blocks[ins.pc] = current
            current.append(ins)
    return blocks, runs


def _charge(cost, ins, taken):
    best, worst = M3_CYCLES[ins.cls]
    if ins.cls == "multiple":
        best, worst = best + ins.registers, worst + ins.registers
    if taken:
        best, worst = best + REFILL[0], worst + REFILL[1]
    cost.instructions += 1
    cost.best += best
    cost.worst += worst
    cost.by_class[ins.cls] += 1


def call_costs(blocks, runs, entry, caller, exclude=()):
    """The cost of every call of the function ``entry``: from its first block's execution to the
    next execution of a block of ``caller``, leaving out the blocks of the functions ``exclude``."""
    calls, cost = [], None
    for k, (pc, sym) in enumerate(runs):
        if cost is None and sym == entry:
            cost = CallCost()
        elif cost is not None and sym == caller:
            calls.append(cost)
            cost = None
        if cost is None or sym in exclude:
            continue
        block = blocks[pc]
        nxt = runs[k + 1][0] if k + 1 < len(runs) else None
        for ins in block[:-1]:
            _charge(cost, ins, False)
        last = block[-1]
        branch = last.cls in ("branch", "table_branch") or last.writes_pc
        taken = branch and nxt is not None and nxt != last.pc + last.size
        _charge(cost, last, taken)
    return calls


def trace_profile_image(spec, target="qemu-mps2-an385", numeric="fixed", steps=12, timeout=300.0):
    """``(blocks, runs)`` of the profile image of ``spec`` run for ``steps`` steps on ``target``."""
    tg = TARGETS[target]
    with tempfile.TemporaryDirectory(prefix="lqigdg_cycles_") as tmp:
        elf = build_firmware(spec, Path(tmp) / "p", numeric=numeric, target=target, image="profile", steps=steps)
        log = Path(tmp) / "qemu.log"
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
            "-d",
            "in_asm,exec,nochain",
            "-D",
            str(log),
        ]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            done = any(line.strip() == "done" for line in proc.stdout)
        finally:
            proc.kill()
            proc.wait(timeout=timeout)
        if not done:
            raise RuntimeError(f"the profile image on {target} did not finish")
        with open(log, errors="replace") as f:
            return parse_trace(f)
