"""The command line's start: wall time and peak memory of ``lqigdg --help``, of each subcommand's
``--help``, and of ``lqigdg design configs/default.toml``, against a bare ``python -c pass``.

Run: ``.venv/bin/python benchmarks/bench_cli.py [REPEATS]``. Each command runs REPEATS times (7
by default) in a fresh interpreter; the median wall time and the largest peak RSS are printed,
and each time also as a multiple of the bare interpreter's start in the same run.
"""

import os
import statistics
import subprocess
import sys
import time

COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "lqigdg --help": [sys.executable, "-m", "codegen.cli", "--help"],
    **{
        f"lqigdg {c} --help": [sys.executable, "-m", "codegen.cli", c, "--help"]
        for c in ("gcs", "sitl", "hil", "identify", "campaign")
    },
    "lqigdg design configs/default.toml": [sys.executable, "-m", "codegen.cli", "design", "configs/default.toml"],
}


def measure(argv, repeats):
    """``(median seconds, largest peak RSS in MB)`` of ``argv`` over ``repeats`` runs (each child's
    own peak, from ``wait4``)."""
    times, peak = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _, status, usage = os.wait4(p.pid, 0)
        times.append(time.perf_counter() - t0)
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode != 0:
            raise SystemExit(f"{' '.join(argv)} exited {p.returncode}")
        peak = max(peak, usage.ru_maxrss)
    return statistics.median(times), peak / 1024.0


def main(repeats=7):
    base, _ = measure(COMMANDS["python -c pass"], repeats)
    print(f"{'command':<40} {'median s':>9} {'x python':>9} {'peak RSS MB':>12}")
    for name, argv in COMMANDS.items():
        t, rss = measure(argv, repeats)
        print(f"{name:<40} {t:9.3f} {t / base:9.1f} {rss:12.0f}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
