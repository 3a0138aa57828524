"""Firmware targets: the POSIX SITL build, QEMU's Arm MPS2 boards, and a real STM32F4 board.

Each target names its board-layer template, how many serial links it has, its compiler and
flags, and its memory map. The shell (``fc_main.c``) and the core are the same on all of them.
"""

from dataclasses import dataclass, field

__all__ = ["TARGETS", "Target"]

M3 = ("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft")
M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
BARE = ("-ffunction-sections", "-fdata-sections", "-ffreestanding")
BARE_LD = ("-nostartfiles", "--specs=nano.specs", "--specs=nosys.specs", "-Wl,--gc-sections")


@dataclass(frozen=True)
class Target:
    """One build target of the firmware."""

    name: str
    board: str  #: board-layer template under firmware_templates/ (shell/board_posix, boards/board_mps2, …)
    links: int  #: 2: simulator and ground station on their own links; 1: one link carries both
    cc: str = "gcc"
    cflags: tuple = ()
    ldflags: tuple = ()
    tick_hz: int = 1_000_000_000
    tick_source: str = "CLOCK_MONOTONIC nanoseconds"
    qemu_machine: str | None = None
    fpu: bool = False
    memory: dict = field(default_factory=dict)  #: flash/ram origin and KiB, for the linker script
    irq_table: tuple = ()  #: external interrupt handlers in vector order
    baud: int = 921600
    clock_real: bool = True  #: False: the board clock is virtual (QEMU -icount) and jumps while idle

    @property
    def bare_metal(self):
        return self.cc != "gcc"


_MPS2_MEM = {"flash_origin": "0x00000000", "flash_kib": 4096, "ram_origin": "0x20000000", "ram_kib": 4096}
_MPS2_IRQ = ("UART0RX_Handler", "UART0TX_Handler", "UART1RX_Handler", "UART1TX_Handler")

_MPS2 = {"cc": "arm-none-eabi-gcc", "ldflags": BARE_LD, "tick_hz": 25_000_000, "memory": _MPS2_MEM,
         "tick_source": "SysTick on the 25 MHz system clock (virtual time under -icount)", "irq_table": _MPS2_IRQ,
         "clock_real": False}  # fmt: skip

TARGETS = {
    "posix": Target("posix", "shell/board_posix.c.j2", 2),
    "qemu-mps2-an385": Target(
        "qemu-mps2-an385", "boards/board_mps2.c.j2", 2, cflags=M3 + BARE, qemu_machine="mps2-an385", **_MPS2
    ),
    "nucleo-f401re": Target(
        "nucleo-f401re",
        "boards/board_stm32f4.c.j2",
        1,
        "arm-none-eabi-gcc",
        M4F + BARE,
        BARE_LD,
        84_000_000,
        "the DWT cycle counter at 84 MHz",
        None,
        True,
        {"flash_origin": "0x08000000", "flash_kib": 512, "ram_origin": "0x20000000", "ram_kib": 96},
        tuple("USART2_IRQHandler" if i == 38 else "Default_Handler" for i in range(85)),
    ),
    "qemu-mps2-an386": Target(
        "qemu-mps2-an386", "boards/board_mps2.c.j2", 2, cflags=M4F + BARE, qemu_machine="mps2-an386", fpu=True, **_MPS2
    ),
}
