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
BARE_METAL = ("-ffunction-sections", "-fdata-sections", "-ffreestanding")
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

    @property
    def cross(self):
        """True for a bare-metal cross compiler (its images are linked with a linker script)."""
        return self.cc.startswith("arm-none-eabi-")


#: the M0 faults on an unaligned access: MAVLink then packs and unpacks fields byte by byte
M0 = ("-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft", "-DMAVLINK_ALIGNED_FIELDS=0")
M3 = ("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft")
M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
FUZZ = ("-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=undefined", "-fno-omit-frame-pointer", "-g")

TOOLCHAINS = {
    "host": Toolchain("host", "gcc"),
    "cortex-m0": Toolchain("cortex-m0", "arm-none-eabi-gcc", (*M0, *BARE_METAL), BARE_METAL_LD),
    "cortex-m3": Toolchain("cortex-m3", "arm-none-eabi-gcc", (*M3, *BARE_METAL), BARE_METAL_LD),
    "cortex-m4f": Toolchain("cortex-m4f", "arm-none-eabi-gcc", (*M4F, *BARE_METAL), BARE_METAL_LD),
    "sanitizers": Toolchain("sanitizers", "gcc", SANITIZERS, opt="-O1"),
    "fuzz": Toolchain("fuzz", "clang", FUZZ, opt="-O1"),
}
