"""Firmware targets: the POSIX SITL build, QEMU's Arm MPS2 and STM32 boards, and a real STM32F4 board.

Each target is a board (its layer's template, links, clock and memory map, as the shell's
templates see it), the toolchain that builds it (:data:`hil.build.toolchain.TOOLCHAINS`) and,
where QEMU emulates it, the QEMU machine. The shell (``fc_main.c``) and the core are the same
on all of them.
"""

from dataclasses import dataclass

from codegen.render.shell import Board

__all__ = ["STM32_CHIPS", "TARGETS", "Target"]


@dataclass(frozen=True)
class Target:
    """One build target of the firmware."""

    name: str
    board: Board
    toolchain: str  #: key of :data:`hil.build.toolchain.TOOLCHAINS`
    qemu_machine: str | None = None  #: None: not emulated (build only, or the host)
    flash_hint: str = ""  #: how to flash the image, with ``{bin}`` and ``{elf}``
    serial_order: tuple = ("sim", "gcs")  #: the links in QEMU's ``-serial`` order (its UARTs' order)
    numerics: tuple = ("fixed", "float")  #: the cores it builds
    part: str = ""  #: the part (or board) and its core, as its maker names them

    @property
    def bare_metal(self):
        return self.board.bare_metal

    @property
    def links(self):
        return self.board.links

    def describe(self):
        """One line: where it runs, its part and core, its links, the cores it builds."""
        where = f"QEMU -M {self.qemu_machine}" if self.qemu_machine else "a real board" if self.bare_metal else "host"
        if self.links == 2:
            link = (
                f"2 links ({', '.join(self.serial_order)} in QEMU's -serial order)"
                if self.qemu_machine
                else ("2 links (simulator, ground station)")
            )
        else:
            link = f"1 link for simulator and ground station at {self.board.baud} baud"
        return f"{self.name:20s} {where:24s} {self.part:36s} {link}; {'/'.join(self.numerics)}"


_MPS2 = {
    "template": "boards/board_mps2.c.j2",
    "links": 2,
    "bare_metal": True,
    "tick_hz": 25_000_000,
    "tick_source": "SysTick on the 25 MHz system clock (virtual time under -icount)",
    "clock_real": False,
    "memory": {"flash_origin": "0x00000000", "flash_kib": 4096, "ram_origin": "0x20000000", "ram_kib": 4096},
    "irq_table": ("UART0RX_Handler", "UART0TX_Handler", "UART1RX_Handler", "UART1TX_Handler"),
}

#: What differs between the STM32 parts that share boards/board_stm32.c.j2, and nothing else:
#: the PLL (HSI 16 MHz / M 16 * N / P), the APB dividers (RCC_CFGR PPRE codes), the flash wait
#: states (FLASH_ACR: prefetch, caches, latency) and the time base.
STM32_CHIPS = {
    "f401": {
        "part": "STM32F401RE, Cortex-M4F",
        "sysclk_hz": 84_000_000,
        "pll_n": 336,
        "pll_p": 4,
        "pll_q": 7,
        "ppre1": 4,
        "apb1_div": 2,
        "ppre2": 0,
        "apb2_div": 1,
        "flash_acr": 0x702,
        "time_base": "dwt",
    },
    "f405": {
        "part": "STM32F405RG, Cortex-M4F",
        "sysclk_hz": 168_000_000,
        "pll_n": 336,
        "pll_p": 2,
        "pll_q": 7,
        "ppre1": 5,
        "apb1_div": 4,
        "ppre2": 4,
        "apb2_div": 2,
        "flash_acr": 0x705,
        "time_base": "systick",
    },
    "f205": {
        "part": "STM32F205RF, Cortex-M3",
        "sysclk_hz": 120_000_000,
        "pll_n": 240,
        "pll_p": 2,
        "pll_q": 5,
        "ppre1": 5,
        "apb1_div": 4,
        "ppre2": 4,
        "apb2_div": 2,
        "flash_acr": 0x703,
        "time_base": "systick",
    },
}


def _stm32_memory(flash_kib, ram_kib):
    """The memory map of an STM32F2/F4 part with ``flash_kib`` of flash: its last two 128 KiB
    sectors hold the persistent storage. The sectors are 4 of 16 KiB, one of 64 KiB, then 128 KiB
    each (RM0090 table 5), so the sector at offset o >= 128 KiB is number 4 + o / 128 KiB."""
    storage_kib = 2 * 128
    return {
        "flash_origin": "0x08000000",
        "flash_kib": flash_kib,
        "ram_origin": "0x20000000",
        "ram_kib": ram_kib,
        "storage_kib": storage_kib,
        "storage_sector_kib": 128,
        "storage_sector": 4 + (flash_kib - storage_kib) // 128,
    }


def _stm32_irqs(n):
    """The vector table's external interrupts: USART1 (37) and USART2 (38), the rest unused."""
    return tuple({37: "USART1_IRQHandler", 38: "USART2_IRQHandler"}.get(i, "Default_Handler") for i in range(n))


_F401 = Board(
    "nucleo-f401re",
    "boards/board_stm32.c.j2",
    links=1,
    bare_metal=True,
    tick_hz=84_000_000,
    tick_source="the DWT cycle counter at 84 MHz",
    fpu=True,
    memory=_stm32_memory(512, 96),
    irq_table=_stm32_irqs(85),
    chip=STM32_CHIPS["f401"],
)


def _qemu_stm32(name, chip, fpu, qemu_hz):
    """An STM32 part as QEMU emulates it: no RCC (the clock falls back to HSI), no DWT cycle
    counter (SysTick is the time base, counting at QEMU's fixed system clock ``qemu_hz``),
    -icount time; two links (USART2 the simulator, USART1 the ground station)."""
    return Board(
        name,
        "boards/board_stm32.c.j2",
        links=2,
        bare_metal=True,
        tick_hz=qemu_hz,
        fpu=fpu,
        tick_source=f"SysTick, which QEMU counts at {qemu_hz // 1_000_000} MHz of virtual time (-icount)",
        clock_real=False,
        memory=_stm32_memory(1024, 128),
        irq_table=_stm32_irqs(39),
        chip=STM32_CHIPS[chip],
    )


_MICROBIT = Board(
    "qemu-microbit",
    "boards/board_nrf51.c.j2",
    links=1,
    bare_metal=True,
    tick_hz=16_000_000,
    tick_source="TIMER0 at 16 MHz (virtual time under -icount)",
    clock_real=False,
    baud=1_000_000,
    memory={
        "flash_origin": "0x00000000",
        "flash_kib": 256,
        "storage_kib": 2,
        "ram_origin": "0x20000000",
        "ram_kib": 16,
    },
    irq_table=tuple("UART0_IRQHandler" if i == 2 else "Default_Handler" for i in range(26)),
)

_ST_FLASH = (
    "st-flash write {bin} 0x08000000   (or: openocd -f board/st_nucleo_f4.cfg -c 'program {elf} verify reset exit')"
)

TARGETS = {
    "posix": Target(
        "posix",
        Board("posix", "shell/board_posix.c.j2", links=2, datagram_gcs=True),
        "host",
        part="this machine (SITL, POSIX)",
    ),
    "qemu-mps2-an385": Target(
        "qemu-mps2-an385",
        Board("qemu-mps2-an385", **_MPS2),
        "cortex-m3",
        "mps2-an385",
        part="Arm MPS2 AN385, Cortex-M3",
    ),
    "qemu-mps2-an386": Target(
        "qemu-mps2-an386",
        Board("qemu-mps2-an386", **_MPS2, fpu=True),
        "cortex-m4f",
        "mps2-an386",
        part="Arm MPS2 AN386, Cortex-M4F",
    ),
    "nucleo-f401re": Target(
        "nucleo-f401re", _F401, "cortex-m4f", flash_hint=_ST_FLASH, part=STM32_CHIPS["f401"]["part"]
    ),
    "qemu-netduinoplus2": Target(
        "qemu-netduinoplus2",
        _qemu_stm32("qemu-netduinoplus2", "f405", True, 168_000_000),
        "cortex-m4f",
        "netduinoplus2",
        serial_order=("gcs", "sim"),
        part=STM32_CHIPS["f405"]["part"],
    ),
    "qemu-netduino2": Target(
        "qemu-netduino2",
        _qemu_stm32("qemu-netduino2", "f205", False, 120_000_000),
        "cortex-m3",
        "netduino2",
        serial_order=("gcs", "sim"),
        part=STM32_CHIPS["f205"]["part"],
    ),
    "qemu-microbit": Target(
        "qemu-microbit",
        _MICROBIT,
        "cortex-m0",
        "microbit",
        serial_order=("sim",),
        # no FPU, 16 KiB of RAM: fixed point is what the M0 is for
        numerics=("fixed",),
        part="BBC micro:bit, nRF51822, Cortex-M0",
    ),
}
