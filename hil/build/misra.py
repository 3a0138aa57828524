"""MISRA C:2012 check of a generated core: cppcheck's MISRA addon, as an embedded reviewer runs it.

The command line and the deviations are declared here once; docs/misra.md is the deviation
record a reviewer reads, and the test suite holds every variant of the core to it. A finding
that no deviation covers is a defect of the templates.

Run it on a generated core with ``python -m hil.build.misra out/default/core``.
"""

import fnmatch
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CPPCHECK_ARGS", "DEVIATIONS", "Deviation", "Finding", "analyse", "undeviated"]

#: all checks (style, unused code, MISRA C:2012 through the addon) on C99, one finding per line
CPPCHECK_ARGS = ("--enable=all", "--addon=misra", "--std=c99", "--quiet", "--template={file}:{line}:{id}:{message}")


@dataclass(frozen=True)
class Deviation:
    """A finding kept on purpose: its cppcheck id, the files it is allowed in, and why."""

    finding: str
    files: str  #: a glob on the file's name
    reason: str


DEVIATIONS = (
    Deviation(
        "misra-c2012-10.1",
        "*_fixmath.h",
        "Rule 10.1 (required), shifts of signed operands: Q-format rounding (x + 2^(n-1)) >> n and the "
        "CORDIC's y >> i need the arithmetic right shift of negative values. The header stops the build "
        "where the compiler's shift is not arithmetic; the kernel is the only place such shifts occur.",
    ),
    Deviation(
        "misra-c2012-2.5",
        "*_params.h",
        "Rule 2.5 (advisory), unused macros: the params header is the rig's generated interface (Q-format "
        "table, spec hash, variant flags) for the shell, tests and reviewers; the core reads only some.",
    ),
    Deviation(
        "unusedFunction",
        "*_core.c",
        "The core's entry points (init, set_gains, step) are called by the shell, which is outside the analysed core.",
    ),
    Deviation(
        "missingIncludeSystem",
        "nofile",
        "The C library's headers are not analysed (cppcheck knows their types from its std.cfg).",
    ),
)


@dataclass(frozen=True)
class Finding:
    """One cppcheck finding."""

    file: str
    line: int
    id: str
    message: str

    def __str__(self):
        return f"{self.file}:{self.line}: {self.id}: {self.message}"


def analyse(core_dir):
    """Every finding of cppcheck on the C files of ``core_dir`` (a generated core).

    Raises
    ------
    FileNotFoundError
        If cppcheck is not installed or ``core_dir`` is not a directory.
    """
    core_dir = Path(core_dir)
    if not core_dir.is_dir():
        raise FileNotFoundError(f"{core_dir}: not a directory")
    exe = shutil.which("cppcheck")
    if exe is None:
        raise FileNotFoundError("cppcheck: not installed (make sysdeps installs it)")
    # the addon runs in this interpreter, not whatever ``python3`` PATH finds first (a version
    # manager's shim costs a shell script chain at each of cppcheck's eight starts of it)
    argv = [exe, *CPPCHECK_ARGS, f"--addon-python={sys.executable}", "."]
    run = subprocess.run(argv, cwd=core_dir, capture_output=True, text=True, check=False)
    if run.returncode != 0:
        raise RuntimeError(f"cppcheck failed ({run.returncode}): {run.stderr.strip()[:500]}")
    findings = []
    for text in run.stderr.splitlines():
        parts = text.split(":", 3)
        if len(parts) == 4 and parts[1].isdigit():
            findings.append(Finding(Path(parts[0]).name, int(parts[1]), parts[2], parts[3]))
    return findings


def covering(finding):
    """The deviation that covers ``finding``, or None."""
    for d in DEVIATIONS:
        if finding.id == d.finding and fnmatch.fnmatch(finding.file, d.files):
            return d
    return None


def undeviated(findings):
    """The findings that no deviation covers."""
    return [f for f in findings if covering(f) is None]


def main(argv=None):
    """Print the undeviated findings of each core directory given; exit 1 if there are any."""
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print("usage: python -m hil.build.misra CORE_DIR [CORE_DIR ...]", file=sys.stderr)
        return 2
    bad = 0
    for d in args:
        try:
            left = undeviated(analyse(d))
        except (FileNotFoundError, RuntimeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        for f in left:
            print(f"{d}/{f}")
        bad += len(left)
        print(f"{d}: {len(left)} finding(s) outside the deviation record", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
