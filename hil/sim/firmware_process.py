"""The firmware as a process of its own: started with its stderr kept, ended at close, and the
CPU that it and the simulator share in lockstep."""

import os
import socket
import subprocess
import tempfile

__all__ = ["CPU_CLAIM", "FirmwareProcess", "SharedCpu", "share_one_cpu"]


def share_one_cpu():
    """Run this thread, and what it starts from now on, on one CPU; returns its :class:`SharedCpu`
    (whose :meth:`~SharedCpu.release` gives the thread back the CPUs it was allowed), or None where
    the system has no affinity.

    Lockstep is a strict hand-over: one side computes while the other waits. On one CPU a
    hand-over is a context switch; across two it is a cross-CPU wake-up, which on this project's
    virtual machines costs about three times the whole exchange (``benchmarks/bench_sitl.py``).
    QEMU's UART models take a byte at a time, so a period is hundreds of hand-overs between its
    threads and this one (strace counts some 840 futex calls a period): on one CPU a QEMU flight
    takes about half the time (``benchmarks/bench_sitl.py --qemu``).

    The CPU is one that no other flight on this machine holds, if one is free: each holds its CPU
    by binding a Unix socket to an abstract name (:data:`CPU_CLAIM`), which the kernel releases
    when the socket closes or the process ends, and leaves no file. The search starts at a CPU
    chosen by process id, which is also the choice when every CPU is held, so that parallel flights
    spread out.
    """
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    start = os.getpid() % len(allowed)
    order = allowed[start:] + allowed[:start]
    for cpu in order:
        claim = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            claim.bind(CPU_CLAIM.format(cpu=cpu))
            break
        except OSError:  # another flight holds it (or the name is taken): the next
            claim.close()
    else:
        cpu, claim = order[0], None
    os.sched_setaffinity(0, {cpu})
    return SharedCpu(cpu, set(allowed), claim)


#: the abstract socket name (a leading NUL: no file) a flight binds to hold CPU ``cpu``
CPU_CLAIM = "\0lqigdg-flight-cpu-{cpu}"


class SharedCpu:
    """The CPU a flight runs on (:func:`share_one_cpu`), and the claim on it held until :meth:`release`."""

    def __init__(self, cpu, allowed, claim):
        self.cpu, self.allowed, self._claim = cpu, allowed, claim

    @property
    def held(self):
        """True when this flight holds its CPU alone (every CPU was held by others otherwise)."""
        return self._claim is not None

    def release(self):
        """The thread's CPUs as they were before, and the CPU free for another flight."""
        os.sched_setaffinity(0, self.allowed)
        if self._claim is not None:
            self._claim.close()
            self._claim = None


class FirmwareProcess:
    """The firmware (the POSIX build, or QEMU running a board's image) as a child process.

    Parameters
    ----------
    argv : list of str
    pass_fds : tuple of int
        Descriptors the child inherits (a listening socket QEMU serves a UART on).
    ends_with_link : bool
        The POSIX firmware exits by itself when its simulator link closes (its sanitizers report
        then), so :meth:`close` waits for it a moment before ending it; QEMU runs on.
    """

    def __init__(self, argv, pass_fds=(), ends_with_link=True):
        self.ends_with_link = ends_with_link
        self._errlog = tempfile.TemporaryFile()  # its stderr, kept for :meth:`stderr` (a pipe could fill)
        self.proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=self._errlog, pass_fds=pass_fds)

    def exit_note(self):
        """``: the firmware process was killed by signal 9`` and the like once it has ended, else ""."""
        try:
            rc = self.proc.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            return ""
        return f": the firmware process was killed by signal {-rc}" if rc < 0 else f": the firmware exited with {rc}"

    def stderr(self):
        """What the process wrote to stderr so far (sanitizer reports, for one)."""
        self._errlog.seek(0)
        return self._errlog.read().decode(errors="replace")

    def close(self):
        """End the process: its own exit first if it ends with its link, then SIGTERM, then SIGKILL."""
        if self.ends_with_link:
            try:
                self.proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
