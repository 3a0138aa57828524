"""Firmware targets: the POSIX SITL build, QEMU's Arm MPS2 boards, and a real STM32F4 board.

Each target is a board (its layer's template, links, clock and memory map, as the shell's
templates see it), the toolchain that builds it (:data:`hil.build.toolchain.TOOLCHAINS`) and,
where QEMU emulates it, the QEMU machine. The shell (``fc_main.c``) and the core are the same
on all of them.
"""

from dataclasses import dataclass

from codegen.render.shell import Board

__all__ = ["TARGETS", "Target"]


@dataclass(frozen=True)
class Target:
    """One build target of the firmware."""

    name: str
    board: Board
    toolchain: str  #: key of :data:`hil.build.toolchain.TOOLCHAINS`
    qemu_machine: str | None = None  #: None: not emulated (build only, or the host)
    flash_hint: str = ""  #: how to flash the image, with ``{bin}`` and ``{elf}``

    @property
    def bare_metal(self):
        return self.board.bare_metal

    @property
    def links(self):
        return self.board.links


_MPS2 = {"template": "boards/board_mps2.c.j2", "links": 2, "bare_metal": True, "tick_hz": 25_000_000,
         "tick_source": "SysTick on the 25 MHz system clock (virtual time under -icount)", "clock_real": False,
         "memory": {"flash_origin": "0x00000000", "flash_kib": 4096, "ram_origin": "0x20000000", "ram_kib": 4096},
         "irq_table": ("UART0RX_Handler", "UART0TX_Handler", "UART1RX_Handler", "UART1TX_Handler")}  # fmt: skip

_F401 = Board(
    "nucleo-f401re",
    "boards/board_stm32f4.c.j2",
    links=1,
    bare_metal=True,
    tick_hz=84_000_000,
    tick_source="the DWT cycle counter at 84 MHz",
    fpu=True,
    memory={"flash_origin": "0x08000000", "flash_kib": 512, "ram_origin": "0x20000000", "ram_kib": 96},
    irq_table=tuple("USART2_IRQHandler" if i == 38 else "Default_Handler" for i in range(85)),
)

_ST_FLASH = (
    "st-flash write {bin} 0x08000000   (or: openocd -f board/st_nucleo_f4.cfg -c 'program {elf} verify reset exit')"
)

TARGETS = {
    "posix": Target("posix", Board("posix", "shell/board_posix.c.j2", links=2, datagram_gcs=True), "host"),
    "qemu-mps2-an385": Target("qemu-mps2-an385", Board("qemu-mps2-an385", **_MPS2), "cortex-m3", "mps2-an385"),
    "qemu-mps2-an386": Target(
        "qemu-mps2-an386", Board("qemu-mps2-an386", **_MPS2, fpu=True), "cortex-m4f", "mps2-an386"
    ),
    "nucleo-f401re": Target("nucleo-f401re", _F401, "cortex-m4f", flash_hint=_ST_FLASH),
}
