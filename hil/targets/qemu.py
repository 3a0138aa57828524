"""QEMU's Arm boards (MPS2, STM32) as the HIL microcontroller.

The simulator's UART connects to the simulator's TCP server, as the SITL firmware does; the
ground station's is a TCP server on a listening socket the caller binds and hands to QEMU by
its file descriptor (so no port is chosen, closed and hoped free again); the target's
``serial_order`` says which of the board's UARTs is which, and the boot waits until the
ground station has connected, so nothing the firmware says is lost. With ``icount`` QEMU
runs one instruction every 2**shift ns of virtual time: deterministic, and SysTick then
counts instructions.
"""

import os
import shutil

from .boards import TARGETS

__all__ = ["qemu_binary", "qemu_launcher"]


def qemu_binary():
    qemu = shutil.which("qemu-system-arm")
    if qemu is None:
        raise FileNotFoundError("qemu-system-arm not found: `make sysdeps` installs Debian's qemu-system-arm")
    return qemu


def qemu_launcher(target, *, icount_shift=None, extra=()):
    """A ``launcher`` for :class:`hil.sim.lockstep.MavlinkSitl` that boots ``target``'s ELF in QEMU."""
    machine = TARGETS[target].qemu_machine
    if machine is None:
        raise ValueError(f"target {target} has no QEMU machine")
    qemu = qemu_binary()

    order = TARGETS[target].serial_order

    def launch(elf, sim_port, gcs_fd):
        """QEMU's argv, and the ground station's device: ``gcs_fd`` is a listening TCP socket that
        QEMU inherits (``pass_fds``) and serves the ground station's UART on."""
        import socket

        chardevs = {
            "sim": f"socket,id=sim,host=127.0.0.1,port={sim_port},nodelay=on",
            "gcs": f"socket,id=gcs,fd={gcs_fd},server=on,wait=on,nodelay=on",
        }
        argv = [qemu, "-M", machine, "-display", "none", "-monitor", "none", "-nodefaults", "-kernel", str(elf)]
        for link in order:
            argv += ["-chardev", chardevs[link], "-serial", f"chardev:{link}"]
        if icount_shift is not None:
            argv += ["-icount", f"shift={icount_shift},sleep=off"]
        if order == ("sim",):  # one UART for both: the ground station is relayed (hil.sim.shared_link)
            return argv + list(extra), "shared"
        with socket.socket(fileno=os.dup(gcs_fd)) as listener:
            gcs_port = listener.getsockname()[1]
        return argv + list(extra), f"tcp:127.0.0.1:{gcs_port}"

    return launch
