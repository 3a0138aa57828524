"""`lqigdg prove`: Frama-C's EVA on the generated core, every alarm it cannot remove in the
record of hil/build/prove.py, and the tests that record names for the proofs it gives."""

import os
import shutil
import subprocess
import sys

import pytest

from codegen.generate import generate_files
from codegen.render import write
from hil.build import prove as pv

from conftest import CONFIGS

SPLIT_DRIVER = r"""
#include <stdio.h>
#include "lqg_ekf.c"
/* split() at every bound next to a power of two, for every shift n: when it answers, each scaled
 * operand at its bound fits in 32 bits, the factors' product is 2^(32 - n), and the scaled
 * product is below 2^62 (its high word below 2^30). */
int main(void)
{
    uint32_t edges[100];
    int ne = 0, k, n, i, j;
    unsigned long long answered = 0;
    for (k = 0; k <= 32; ++k) {
        uint64_t e = (uint64_t)1 << k;
        uint64_t c[3] = { e - 1u, e, e + 1u };
        for (i = 0; i < 3; ++i) {
            if (c[i] >= 1u && c[i] <= 0xFFFFFFFFu && (ne == 0 || edges[ne - 1] < c[i])) {
                edges[ne++] = (uint32_t)c[i];
            }
        }
    }
    for (n = 0; n <= 40; ++n) {
        for (i = 0; i < ne; ++i) {
            for (j = 0; j < ne; ++j) {
                lqg_q_t ma = 0, mb = 0;
                uint64_t fa, fb;
                if (split(edges[i], edges[j], n, &ma, &mb) == 0) {
                    continue;
                }
                ++answered;
                /* an operand within its bound, and an int32: |a| <= min(bound, 2^31) */
                fa = (uint64_t)(edges[i] < 0x80000000u ? edges[i] : 0x80000000u) * (uint64_t)(uint32_t)ma;
                fb = (uint64_t)(edges[j] < 0x80000000u ? edges[j] : 0x80000000u) * (uint64_t)(uint32_t)mb;
                if (ma <= 0 || mb <= 0 || fa > 0x80000000u || fb > 0x80000000u
                    || (uint64_t)(uint32_t)ma * (uint32_t)mb != ((uint64_t)1 << (32 - n))
                    || (double)fa * (double)fb >= 4611686018427387904.0) {
                    printf("ab=%u bb=%u n=%d ma=%d mb=%d\n", edges[i], edges[j], n, ma, mb);
                    return 1;
                }
            }
        }
    }
    printf("%llu\n", answered);
    return 0;
}
"""


@pytest.fixture(scope="module")
def default_core(tmp_path_factory, default_spec):
    out = tmp_path_factory.mktemp("generated")
    write(out, generate_files(default_spec, "fixed")[0])
    return out / "core"


def test_split_keeps_every_scaled_operand_within_32_bits_at_its_bound(default_core, tmp_path):
    """The lemma of the update's fast paths, on the generated split() itself: at the worst case of
    each bound (the bound next to a power of two, the operand at the bound)."""
    (tmp_path / "driver.c").write_text(SPLIT_DRIVER)
    exe = tmp_path / "driver"
    subprocess.run(
        ["gcc", "-std=c99", "-O1", f"-I{default_core}", str(tmp_path / "driver.c"), "-o", str(exe)], check=True
    )
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout
    assert int(r.stdout) > 10_000  # it answered for most pairs: the checks ran


def test_every_alarm_on_the_default_core_is_in_the_record(default_spec):
    """EVA from init and from any state within the clamps, with any accepted gain set: each alarm
    it raises falls in a family of the record. Among the kinds, no uninitialised read and no
    out-of-bounds index is left at all (the split() shift and the control law, the mixer's sums and
    the negated Jacobian entries, all once alarms, are proven now)."""
    proof = pv.prove(default_spec, "fixed")
    left = proof.left()
    assert not left, "\n".join(map(str, left[:20]))
    kinds = set(proof.by_kind())
    assert not kinds & {"uninitialised read", "out-of-bounds index", "invalid shift", "invalid memory access"}
    functions = {a.function for a in proof.alarms}
    assert not functions & {"lqg_ctrl_law", "lqg_mix", "lqg_ctrl_integrate", "lqg_core_step", "split", "main"}
    assert {a.run for a in proof.alarms} == {"init", "any-state"}


def test_an_overflow_the_record_does_not_cover_is_found(tmp_path):
    """The analysis can fail: a planted overflow (a sum of two full-range words) is an alarm
    outside the record."""
    (tmp_path / "planted.c").write_text(
        '#include "__fc_builtin.h"\n#include <stdint.h>\n'
        "int main(void) { int32_t a = Frama_C_interval(0, INT32_MAX); return a + a; }\n"
    )
    alarms = pv.analyse([tmp_path / "planted.c"], tmp_path)
    assert [(a.kind, a.function) for a in pv.undeviated(alarms)] == [("signed_overflow", "main")]


def test_wp_proves_a_relational_assertion_eva_cannot_and_only_a_true_one(tmp_path):
    """After EVA, WP takes the assertions named ``exact``: ``<p>_sat``'s form (a narrowed int64
    compared with itself) is proven for every input and is no alarm, while the same assertion
    made false stays one, and so does an assertion of another name."""
    body = (
        '#include "__fc_builtin.h"\n#include <stdint.h>\n'
        "int32_t narrow(int64_t x)\n{\n    int32_t r = (int32_t)x;\n    if ((int64_t)r != x) {\n        r = 0;\n    }\n"
        "    /*@ assert %s: INT32_MIN <= x <= INT32_MAX ==> r == x%s; */\n    return r;\n}\n"
        "int main(void) { return (int)narrow(Frama_C_int64_interval(INT64_MIN, INT64_MAX)); }\n"
    )
    found = {}
    for name, claim in (("exact", ""), ("exact", " + 1"), ("other", "")):
        (tmp_path / "k.c").write_text(body % (name, claim))
        found[name, claim] = [(a.kind, a.function) for a in pv.analyse([tmp_path / "k.c"], tmp_path)]
    assert found["exact", ""] == []
    assert found["exact", " + 1"] == [("user assertion", "narrow")]
    assert found["other", ""] == [("user assertion", "narrow")]


def test_the_command_holds_the_micro_bit_core_to_the_record_too():
    """The other shipped rig that has a feasible design (the M0's full EKF at 50 Hz, its E scaled
    by 2^9), through the command line."""
    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "prove", str(CONFIGS / "microbit.toml")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 outside the record" in r.stdout
    assert "signed overflow" in r.stdout


@pytest.mark.parametrize("config", ["paper.toml", "no/such.toml"])
def test_the_command_refuses_an_infeasible_design_or_a_missing_config_in_one_line(config):
    """The paper's own weights have no saddle point at Ts = 4 ms: no core, so nothing to prove."""
    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "prove", str(CONFIGS / config)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_every_test_the_record_names_exists():
    """A proof that cites a test that is gone proves nothing: each ``tests/FILE::NAME`` the record
    names is a test function of that file."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    named = {m for d in pv.DEVIATIONS for m in re.findall(r"tests/(\w+\.py)::(\w+)", d.test)}
    assert len(named) >= 8
    for file, name in named:
        assert re.search(rf"^def {name}\(", (root / "tests" / file).read_text(), re.M), f"{file}::{name}"


@pytest.mark.parametrize("missing", ["why3", "cvc4"])
def test_a_missing_prover_is_one_line_and_exit_2(tmp_path, missing):
    """Frama-C found but Why3 or CVC4 not: the command names what to install, before any analysis."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ("frama-c", "why3", "cvc4", "gcc", "cpp", "cc"):
        if tool != missing and shutil.which(tool):
            (bin_dir / tool).symlink_to(shutil.which(tool))
    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "prove", str(CONFIGS / "default.toml")],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PATH": str(bin_dir)},
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().splitlines() == [
        f"lqigdg: error: prove: {missing}: not installed (make sysdeps installs Debian's why3 and cvc4)"
    ]
