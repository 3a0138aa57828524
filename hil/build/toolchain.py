"""Compilers and flags, declared once: every build of the project (the core as a host library,
the SITL firmware, the Cortex-M images, the sanitizer and fuzzing builds) takes its flags here.

The core is held to the strictest set (``-Wconversion`` included); the shell around it, which
holds pymavlink's generated headers as system headers, to the same set less ``-Wconversion``.
"""

from dataclasses import dataclass

__all__ = ["CORE_WARNINGS", "SHELL_WARNINGS", "TOOLCHAINS", "Toolchain"]

C_STANDARD = ("-std=c99",)
SHELL_WARNINGS = (*C_STANDARD, "-Wall", "-Wextra", "-Wshadow", "-Werror")
CORE_WARNINGS = (*SHELL_WARNINGS, "-Wconversion")
#: ``-fno-tree-pre``: GCC's partial-redundancy elimination keeps values live across the EKF's
#: straight-line sums, and on Thumb-2's 13 registers they spill. Without it the M3's fixed core
#: step runs 10 019 -> 9 831 instructions, MAVLink's parse 4 093 -> 4 007, and the flight image
#: is 1.9 KB smaller (benchmarks/bench_mcu.py, the same integers).
BARE_METAL = ("-ffunction-sections", "-fdata-sections", "-ffreestanding", "-fno-tree-pre")
BARE_METAL_LD = ("-nostartfiles", "--specs=nano.specs", "--specs=nosys.specs", "-Wl,--gc-sections")
SANITIZERS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")


@dataclass(frozen=True)
class Toolchain:
    """One compiler with the flags of its builds (the warning set is added by the build)."""

    name: str
    cc: str
    cflags: tuple = ()  #: architecture and code-generation flags
    ldflags: tuple = ()
    opt: str = "-O2"
    core_opt: tuple = ()  #: ``(numeric, flag)``: the core's optimisation where it is not ``opt``

    def core_optimisation(self, numeric):
        """The optimisation flag the core of ``numeric`` (``fixed`` or ``float``) is built with."""
        return dict(self.core_opt).get(numeric, self.opt)

    @property
    def cross(self):
        """True for a bare-metal cross compiler (its images are linked with a linker script)."""
        return self.cc.startswith("arm-none-eabi-")


#: the M0 faults on an unaligned access: MAVLink then packs and unpacks fields byte by byte
M0 = ("-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft", "-DMAVLINK_ALIGNED_FIELDS=0")
#: ``-fno-schedule-insns``: no scheduling before register allocation, which on the M3 spills
#: (its fixed core step 9 831 -> 9 643 instructions); on the M4F it costs (9 647 -> 9 767), so it
#: is the M3's alone
M3 = ("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft", "-fno-schedule-insns")
M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
FUZZ = ("-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=undefined", "-fno-omit-frame-pointer", "-g")

TOOLCHAINS = {
    "host": Toolchain("host", "gcc"),
    "cortex-m0": Toolchain("cortex-m0", "arm-none-eabi-gcc", (*M0, *BARE_METAL), BARE_METAL_LD),
    "cortex-m3": Toolchain("cortex-m3", "arm-none-eabi-gcc", (*M3, *BARE_METAL), BARE_METAL_LD),
    # the float core at -Os: 4 025 -> 3 890 instructions a step on the M4F (its update 2 512 -> 2 387,
    # its predict 836 -> 859); the fixed core stays at -O2, since at -Os it takes 11 545
    "cortex-m4f": Toolchain(
        "cortex-m4f", "arm-none-eabi-gcc", (*M4F, *BARE_METAL), BARE_METAL_LD, core_opt=(("float", "-Os"),)
    ),
    "sanitizers": Toolchain("sanitizers", "gcc", SANITIZERS, opt="-O1"),
    "fuzz": Toolchain("fuzz", "clang", FUZZ, opt="-O1"),
}
