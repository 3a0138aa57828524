"""Proof that a generated core has no run-time error, by an analyzer nobody here wrote: Frama-C's EVA.

EVA (abstract interpretation, Debian's ``frama-c-base``) analyses the core with the harness of
``firmware_templates/prove/harness.c.j2``: every sensor input over its full range, any
reference, armed either way, any gain set the core accepts, from ``<p>_core_init`` and, in a
second run, from any state within the plan's clamps. Each property it cannot prove is an alarm:
a signed overflow, an invalid shift, a division by zero, an out-of-bounds index, an
uninitialised read, an invalid memory access, a float-to-integer conversion out of range, or an
assertion of the code's own.

An alarm the analyzer cannot remove is kept only through a :class:`Deviation` of
:data:`DEVIATIONS`: the family of operations it covers, the proof sketch of why no run reaches
the error, and the test that drives the worst case. ``docs/prove.md`` is the record a reviewer
reads. :func:`undeviated` is what is left: a defect of the templates, or a record to write.

The command line (``FRAMA_C_ARGS``) and the record are declared here once.
"""

import csv
import fnmatch
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DEVIATIONS", "FRAMA_C_ARGS", "Alarm", "Deviation", "Proof", "analyse", "prove", "undeviated"]

#: EVA on the ILP32 data model of the Cortex-M targets (int and long 32 bits; gcc's x86_32 is
#: the machdep with those sizes); each loop of the core unrolled (they are all bounded), each
#: function's return states kept apart by its result (a "fits" answer and the factors it sets
#: stay together), and up to 10 states per statement kept apart before they are joined: on both
#: shipped configs the same alarms as 50 (395 and 390) in 27 % less time; 5 gives 12 more.
FRAMA_C_ARGS = (
    "-machdep",
    "gcc_x86_32",
    "-eva",
    "-eva-no-show-progress",
    "-eva-warn-key",
    "alarm=inactive",
    "-eva-auto-loop-unroll",
    "64",
    "-eva-split-return",
    "auto",
    "-eva-slevel",
    "10",
)

#: Then WP, through Why3 with Debian's CVC4, on the kernel's assertions that intervals cannot
#: decide but a prover can: ``<p>_sat``'s ``exact`` (a word's value is kept by its conversion).
#: Proven, they are no longer alarms: EVA has used each at its calls, and WP proves it for every
#: input of its function.
WP_ARGS = ("-wp", "-wp-prop", "exact", "-wp-prover", "cvc4", "-wp-timeout", "10", "-wp-cache", "none")

#: The properties EVA emits for run-time errors, by the name its report gives their kind.
KINDS = {
    "signed_overflow": "signed overflow",
    "shift": "invalid shift",
    "division_by_zero": "division by zero",
    "index_bound": "out-of-bounds index",
    "initialization": "uninitialised read",
    "mem_access": "invalid memory access",
    "float_to_int": "float to integer out of range",
    "is_nan_or_infinite": "non-finite float",
    "user assertion": "unproven assertion",
    "precondition": "unproven precondition",
    "postcondition": "unproven postcondition",
}

#: The harness's runs, by the macros each defines: from init, and from any state within the clamps.
RUNS = {"init": (), "any-state": ("{P}_PROVE_ANY_STATE",)}


@dataclass(frozen=True)
class Alarm:
    """One property EVA could not prove."""

    run: str  #: the harness run that raised it (a key of :data:`RUNS`)
    file: str
    line: int
    function: str
    kind: str  #: a key of :data:`KINDS`
    status: str  #: EVA's status: Unknown, or Invalid (reached on some run)
    expression: str  #: the property, as EVA prints it

    def __str__(self):
        return f"{self.file}:{self.line}: {self.function}: {KINDS[self.kind]}: {self.expression} [{self.run}]"


@dataclass(frozen=True)
class Deviation:
    """A family of alarms kept on purpose: the kind, the files and functions (globs), the
    expressions (a regular expression searched in EVA's property), why no run reaches the
    error, and the test that drives the worst case."""

    kind: str
    files: str
    functions: str
    expression: str
    reason: str
    test: str

    def covers(self, alarm):
        return (
            alarm.kind == self.kind
            and alarm.status == "Unknown"
            and fnmatch.fnmatch(alarm.file, self.files)
            and fnmatch.fnmatch(alarm.function, self.functions)
            and re.search(self.expression, alarm.expression) is not None
        )


_SPLIT_TESTS = (
    "tests/test_prove.py::test_split_keeps_every_scaled_operand_within_32_bits_at_its_bound; "
    "tests/test_hil.py::test_the_worst_step_takes_the_saturating_forms_and_gives_the_same_integers"
)

#: The record: every family of alarms the analyzer cannot remove, with its proof and its test.
DEVIATIONS = (
    Deviation(
        "postcondition",
        "*_fixmath.h",
        "*_sqrt_unit*",
        r"^(positive|unit):",
        "<p>_sqrt_unit returns floor(sqrt(x 2^30)), which is at least 1 for x >= 1 and at most 2^30 for "
        "x <= 2^30. Newton's iterations on 1/sqrt are beyond intervals; the floor is checked on every input.",
        "tests/test_fixmath.py::test_the_mixers_square_root_is_the_exact_floor_over_every_input (all 2^31)",
    ),
    Deviation(
        "postcondition",
        "*_fixmath.h",
        "*_sincos*",
        r"^(sin|cos)_range:",
        "<p>_sincos is within 4e-9 of sin and cos (4.3 LSB of Q1.30), so within 2^30 + 8 in magnitude.",
        "tests/test_fixmath.py::test_sincos_error_bound; tests/test_fixmath.py::test_c_atan2_and_sincos_match_python",
    ),
    Deviation(
        "signed_overflow",
        "*_fixmath.h",
        "*_sincos*",
        r"",
        "<p>_sincos's polynomial steps: the reduction leaves |r| <= pi/4 + 2^-26, and every partial sum of "
        "either polynomial stays within 1 422 288 196 < 2^31 (codegen.fixedpoint.kernels.sincos_bounds), "
        "so the last cosine step and the negation of the sine fit. The reduction ties r to n, which "
        "intervals do not.",
        "tests/test_fixmath.py::test_no_step_of_sincos_can_saturate",
    ),
    Deviation(
        "signed_overflow",
        "*_fixmath.h",
        "*_atan2*",
        r"",
        "<p>_atan2 doubles x and y only while max(|x|, |y|) < 2^28, and halves them while it is 2^29 or "
        "more; the CORDIC then grows the vector by its gain 1.647 at most, so |x|, |y| < 2^30 in 64 bits. "
        "The loops' exit conditions bound m, not x and y, for an interval analysis.",
        "tests/test_fixmath.py::test_atan2_error_bound; tests/test_fixmath.py::test_c_atan2_and_sincos_match_python",
    ),
    Deviation(
        "division_by_zero",
        "*_fixmath.h",
        "*_divlu*",
        r"vn1",
        "<p>_divlu's only caller, <p>_div, passes the divisor shifted by its leading zeros, d << clz(d) >= 2^31 "
        "(and a zero divisor never reaches it: the quotient saturates first), so vn1 = v >> 16 >= 2^15.",
        "tests/test_fixmath.py::test_the_division_is_its_definition_over_fifty_million_operands",
    ),
    Deviation(
        "signed_overflow",
        "*_fixmath.h",
        "*_rshift_*",
        r"1 << \(int\)\(n - 1\)",
        "<p>_rshift's rounding term: every caller passes a product of two words or a sum the plan bounds "
        "below 2^62, so adding 2^(n-1) <= 2^61 stays within 64 bits.",
        "tests/test_fixmath.py::test_c_mul_matches_python; tests/test_golden.py (the core against the model)",
    ),
    Deviation(
        "signed_overflow",
        "*_fixmath.h",
        "*_round_hi*",
        r"",
        "<p>_round_hi's sum hi 2^32 + 2^31 + x: its callers form x from the factors split_within() or "
        "predict_bound() chose, having proved that hi plus round(x 2^-32) stays within the room INT32_MAX "
        "leaves above the bound on |hi|; the bounds are relational (a word and the power of two chosen "
        "from its bound).",
        _SPLIT_TESTS,
    ),
    Deviation(
        "signed_overflow",
        "*_fixmath.h",
        "*_sub_hi*",
        r"",
        "<p>_sub_hi: as <p>_round_hi, for a product to subtract (the rank-one update).",
        _SPLIT_TESTS,
    ),
    Deviation(
        "signed_overflow",
        "*_fixmath.h",
        "*_sum4*",
        r"",
        "<p>_sum4 over a row of E: at most 5 products (the predict's e_row table), each at most 2^62, so "
        "|q| <= 5 2^60 and 0 <= r <= 15. The loop's count comes from a table, which intervals do not follow.",
        "tests/test_fixmath.py::test_five_extreme_products_kept_by_quarters_are_exact",
    ),
    Deviation(
        "signed_overflow",
        "*_fixmath.h",
        "*_rshift4*",
        r"",
        "<p>_rshift4 of <p>_sum4's quarters: |q| <= 5 2^60, and the rounding term is at most 2^60.",
        "tests/test_fixmath.py::test_a_sum_of_products_kept_by_quarters_rounds_as_the_exact_sum",
    ),
    Deviation(
        "signed_overflow",
        "*_ekf.c",
        "update_*",
        r"\* (ma|mb)\b",
        "The update's fast paths: each operand is scaled by the power of two split() chose from its "
        "bound, 2^s with s <= clz(bound) - 1, so |a 2^s| <= bound 2^s < 2^31. split() answers only for "
        "the bounds it was given, which the intervals do not tie to the words.",
        _SPLIT_TESTS,
    ),
    Deviation(
        "signed_overflow",
        "*_ekf.c",
        "rank_one",
        r"\* (mv|nmk|mk)\b",
        "The rank-one update P~ <- P~ - k v': k and v scaled by split_within()'s powers of two, as above.",
        _SPLIT_TESTS,
    ),
    Deviation(
        "signed_overflow",
        "*_ekf.c",
        "*_ekf_predict",
        r"E\[\d+\] \* \d+|tmp_\d+ \+ tmp_\d+|\+ \w*q_diag\[\d\]",
        "The covariance predict's fast path runs only when predict_bound() found every |E| below the "
        "threshold its scale 2^k allows (2^24 for the default rig's 2^7; the scale takes E to Q-1.32), "
        "and every sum of products below b1, b2 <= INT32_MAX: so the 64-bit sums, at most 2^k es pb < 2^63, "
        "round_hi's hi 2^32 + 2^31 + x, and a diagonal entry plus its Q, at most b2, all fit. "
        "predict_bound() measures the words' OR, which intervals cannot relate to each word.",
        _SPLIT_TESTS,
    ),
)


@dataclass
class Proof:
    """What :func:`prove` found."""

    alarms: list
    seconds: float

    def by_kind(self):
        """``{kind's name: count}`` over every alarm."""
        return Counter(KINDS[a.kind] for a in self.alarms)

    def left(self):
        """The alarms no deviation covers."""
        return undeviated(self.alarms)

    def families(self):
        """``{deviation: count}`` of the record's families the alarms fall in."""
        return Counter(d for d in map(covering, self.alarms) if d is not None)


def covering(alarm):
    """The deviation that covers ``alarm``, or None."""
    return next((d for d in DEVIATIONS if d.covers(alarm)), None)


def undeviated(alarms):
    """The alarms no deviation covers."""
    return [a for a in alarms if covering(a) is None]


def frama_c():
    """The Frama-C executable.

    Raises
    ------
    FileNotFoundError
        If Frama-C is not installed.
    """
    exe = shutil.which("frama-c")
    if exe is None:
        raise FileNotFoundError("frama-c: not installed (make sysdeps installs Debian's frama-c-base)")
    return exe


def _proven(status):
    return status.startswith("Valid") or status in ("Considered valid", "Dead", "Unreachable")


def _why3_environment(directory):
    """The environment WP runs in: Why3's provers detected into ``directory``, never the home.

    Raises
    ------
    FileNotFoundError
        If Why3 or CVC4 is not installed.
    RuntimeError
        If Why3 cannot write its configuration.
    """
    for tool in ("why3", "cvc4"):
        if shutil.which(tool) is None:
            raise FileNotFoundError(f"{tool}: not installed (make sysdeps installs Debian's why3 and cvc4)")
    env = {**os.environ, "WHY3CONFIG": str(Path(directory) / "why3.conf")}
    r = subprocess.run(["why3", "config", "detect"], env=env, capture_output=True, text=True, check=False)
    if r.returncode != 0 or not Path(env["WHY3CONFIG"]).exists():
        raise RuntimeError(f"why3 config detect failed ({r.returncode}): {r.stderr.strip()[:300]}")
    return env


def analyse(sources, include, run="init", defines=(), workdir=None):
    """EVA on the C ``sources`` (headers under ``include``, the macros ``defines`` defined), then
    WP on the assertions of :data:`WP_ARGS`; returns the :class:`Alarm` list, each marked with ``run``.

    Raises
    ------
    FileNotFoundError
        If Frama-C, Why3 or CVC4 is not installed.
    RuntimeError
        If Frama-C fails (a parse error, say), with what it said.
    """
    exe = frama_c()
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        report = Path(tmp) / "report.csv"
        cpp = " ".join([f"-I{include}", *(f"-D{d}" for d in defines)])
        args = [exe, *FRAMA_C_ARGS, f"-cpp-extra-args={cpp}", *map(str, sources), "-then", *WP_ARGS]
        r = subprocess.run(
            [*args, "-then", "-report-csv", str(report)],
            cwd=tmp,
            env=_why3_environment(tmp),
            capture_output=True,
            text=True,
            check=False,
        )
        if r.returncode != 0 or not report.exists():
            said = [line for line in r.stdout.splitlines() if "[kernel]" in line or "error" in line.lower()]
            raise RuntimeError(f"frama-c failed ({r.returncode}): {' '.join(said[-5:]) or r.stderr.strip()[:500]}")
        with report.open(newline="") as f:
            rows = list(csv.DictReader(f, delimiter="\t"))
    alarms = []
    for row in rows:
        kind = row["property kind"]
        if kind not in KINDS or _proven(row["status"]) or row["directory"].startswith("FRAMAC_SHARE"):
            continue
        alarms.append(Alarm(run, row["file"], int(row["line"]), row["function"], kind, row["status"], row["property"]))
    return alarms


def prove(spec, numeric="fixed", controller="game", steps=2, workdir=None):
    """Generate the core of ``spec`` and its harness, and run EVA from init and from any state,
    ``steps`` steps each (two cover every run: the harness's any-state set is closed under a step).

    Raises
    ------
    FileNotFoundError, RuntimeError
        As :func:`analyse`.
    LqigdgError
        If the design is infeasible (no core is generated for it).
    """
    from codegen.generate import generate_files
    from codegen.render import render, write
    from codegen.render.jobs import RenderJob

    files, plan = generate_files(spec, numeric, controller=controller)
    ctx = json.loads(files["plan.json"])["context"]
    files["core/harness.c"] = render(RenderJob("prove/harness.c.j2", "core/harness.c"), ctx)
    t0 = time.monotonic()
    alarms = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        core = Path(tmp) / "out" / "core"
        write(core.parent, files)
        sources = sorted(core.glob("*.c"))
        P = plan.prefix.upper()
        # the runs are independent Frama-C processes: at once, on as many CPUs as there are
        with ThreadPoolExecutor(max_workers=min(len(RUNS), len(os.sched_getaffinity(0)))) as pool:
            runs = [
                pool.submit(
                    analyse,
                    sources,
                    core,
                    run,
                    [*(d.format(P=P) for d in defines), f"{P}_PROVE_STEPS={int(steps)}"],
                    workdir=tmp,
                )
                for run, defines in RUNS.items()
            ]
            for r in runs:  # in the order of RUNS
                alarms += r.result()
    return Proof(alarms, time.monotonic() - t0)
