"""The firmware as a process of its own: started with its stderr kept, ended at close, and the
CPU that it and the simulator share in lockstep."""

import os
import subprocess
import tempfile

__all__ = ["FirmwareProcess", "share_one_cpu"]


def share_one_cpu():
    """Run this thread, and what it starts from now on, on one CPU; returns the CPUs it was
    allowed before (to restore with ``os.sched_setaffinity(0, ...)``), or None where the system
    has no affinity.

    Lockstep is a strict hand-over: one side computes while the other waits. On one CPU a
    hand-over is a context switch; across two it is a cross-CPU wake-up, which on this project's
    virtual machines costs about three times the whole exchange (``benchmarks/bench_sitl.py``).
    QEMU's UART models take a byte at a time, so a period is hundreds of hand-overs between its
    threads and this one (strace counts some 840 futex calls a period): on one CPU a QEMU flight
    takes about half the time (``benchmarks/bench_sitl.py --qemu``). The CPU is chosen by process
    id among those allowed, so parallel workers spread out.
    """
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {allowed[os.getpid() % len(allowed)]})
    return set(allowed)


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
