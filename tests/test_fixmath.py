"""The fixed-point kernel: exact integer semantics and the stated maximum errors, in Python and C."""

import ctypes
import math
import subprocess

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codegen.fixedpoint import (
    alignment,
    conditioning,
    covariance,
    integrator,
    measurement,
    mixer,
    process,
    scalar_gain,
    scalar_row,
)
from codegen.fixedpoint import kernels as fm
from hil.build.toolchain import CORE_WARNINGS

i32 = st.integers(-(2**31), 2**31 - 1)


def test_rshift_rounds_half_up_and_q_rounds_half_away():
    assert [fm.rshift(x, 1) for x in (-3, -2, -1, 0, 1, 2, 3)] == [-1, -1, 0, 0, 1, 1, 2]
    assert fm.q(0.5, 0) == 1 and fm.q(-0.5, 0) == -1 and fm.q(1.25, 1) == 3


def test_sat32_and_div_round():
    assert fm.sat32(2**40) == fm.INT32_MAX and fm.sat32(-(2**40)) == fm.INT32_MIN
    assert fm.div_round(7, 2, 0) == 4 and fm.div_round(-7, 2, 0) == -4  # half away from zero
    assert fm.div_round(1, 3, 30) == round(2**30 / 3)


@settings(max_examples=500, deadline=None)
@given(i32, st.integers(1, 2**31 - 1), st.integers(0, 30))
def test_div_round_is_nearest_integer(num, den, n):
    exact = num * 2**n / den
    got = fm.div_round(num, den, n)
    if abs(exact) < 2**31 - 1:
        assert abs(got - exact) <= 0.5 + 1e-9 * abs(exact)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**63 - 1))
def test_isqrt_is_floor(x):
    r = fm.isqrt64(x)
    assert r * r <= x < (r + 1) * (r + 1)


def test_sincos_error_bound():
    a = np.concatenate([np.linspace(-7.99, 7.99, 100001), np.random.default_rng(0).uniform(-8, 8, 20000)])
    worst = 0.0
    for v in a:
        ai = fm.q(float(v), 28)
        s, c = fm.sincos_q30(ai)
        t = ai / 2**28
        worst = max(worst, abs(s / 2**30 - math.sin(t)), abs(c / 2**30 - math.cos(t)))
    assert worst <= 4e-9


def test_atan2_error_bound():
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(30000):
        ang = rng.uniform(-math.pi, math.pi)
        r = 10 ** rng.uniform(math.log10(2**8), 9)
        x, y = int(r * math.cos(ang)), int(r * math.sin(ang))
        err = abs(fm.atan2_q28(y, x) / 2**28 - math.atan2(y, x))
        worst = max(worst, min(err, 2 * math.pi - err))
    assert worst <= 5e-8
    assert fm.atan2_q28(0, 0) == 0
    assert fm.atan2_q28(5, 0) == fm.q(math.pi / 2, 28) or abs(fm.atan2_q28(5, 0) / 2**28 - math.pi / 2) < 5e-8


SHIM = r"""
#include "t_fixmath.h"
int32_t s_mul(int32_t a, int32_t b, int n) { return t_mul(a, b, n); }
int32_t s_div(int32_t a, int32_t b, int n) { return t_div(a, b, n); }
uint32_t s_isqrt(uint64_t x) { return t_isqrt64(x); }
int32_t s_atan2(int32_t y, int32_t x) { return t_atan2(y, x); }
void s_sincos(int32_t a, int32_t *s, int32_t *c) { t_sincos(a, s, c); }
int64_t s_sum_rshift(const int32_t *a, const int32_t *b, int k, int n)
{
    int64_t q = 0;
    int32_t r = 0;
    int i;
    for (i = 0; i < k; ++i) {
        t_sum4(&q, &r, (int64_t)a[i] * b[i]);
    }
    return t_rshift4(q, r, n);
}
"""


@pytest.fixture(scope="module")
def ckernel(tmp_path_factory):
    from codegen.render import RenderJob, render
    from codegen.render.context import kernel_tables

    d = tmp_path_factory.mktemp("kernel")
    ctx = {"p": "t", "P": "T", "spec_hash": "0" * 64, **kernel_tables()}
    header = render(RenderJob("core/fixmath_fixed.h.j2", "x"), ctx)
    (d / "t_fixmath.h").write_text(header)
    (d / "shim.c").write_text(SHIM)
    so = d / "shim.so"
    subprocess.run(["gcc", *CORE_WARNINGS, "-O2", "-fPIC", "-shared", str(d / "shim.c"), "-o", str(so)], check=True)
    lib = ctypes.CDLL(str(so))
    lib.s_mul.argtypes = lib.s_div.argtypes = [ctypes.c_int32, ctypes.c_int32, ctypes.c_int]
    lib.s_mul.restype = lib.s_div.restype = ctypes.c_int32
    lib.s_isqrt.argtypes, lib.s_isqrt.restype = [ctypes.c_uint64], ctypes.c_uint32
    lib.s_atan2.argtypes, lib.s_atan2.restype = [ctypes.c_int32, ctypes.c_int32], ctypes.c_int32
    pair = ctypes.POINTER(ctypes.c_int32)
    lib.s_sum_rshift.argtypes, lib.s_sum_rshift.restype = [pair, pair, ctypes.c_int, ctypes.c_int], ctypes.c_int64
    lib.header = header
    return lib


@settings(max_examples=400, deadline=None)
@given(i32, i32, st.integers(-8, 40))
def test_c_mul_matches_python(ckernel, a, b, n):
    if n < 0 and abs(a * b) * 2 ** (-n) >= 2**62:
        return  # left shifts beyond 64 bits are excluded by the interval analysis
    assert ckernel.s_mul(a, b, n) == fm.sat32(fm.rshift(a * b, n) if n >= 0 else a * b * 2 ** (-n))


@settings(max_examples=400, deadline=None)
@given(i32, st.integers(1, 2**31 - 1), st.integers(-8, 31))
def test_c_div_matches_python(ckernel, a, b, n):
    assert ckernel.s_div(a, b, n) == fm.div(a, b, n)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**64 - 1))
def test_c_isqrt_matches_python(ckernel, x):
    assert ckernel.s_isqrt(x) == fm.isqrt64(x)


@settings(max_examples=400, deadline=None)
@given(i32, i32)
def test_c_atan2_and_sincos_match_python(ckernel, y, x):
    assert ckernel.s_atan2(y, x) == fm.atan2_q28(y, x)
    a = y >> 1 if abs(y >> 1) < 8 * 2**28 else 0
    s, c = ctypes.c_int32(), ctypes.c_int32()
    ckernel.s_sincos(ctypes.c_int32(a), ctypes.byref(s), ctypes.byref(c))
    assert (s.value, c.value) == fm.sincos_q30(a)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(i32, i32), min_size=1, max_size=7), st.integers(2, 62))
def test_a_sum_of_products_kept_by_quarters_rounds_as_the_exact_sum(ckernel, pairs, n):
    """``<p>_sum4`` and ``<p>_rshift4``: up to 7 products of any two words, where 5 of them at
    the extremes overflow 64 bits, rounded as ``rshift`` rounds their exact (Python) sum."""
    a = (ctypes.c_int32 * len(pairs))(*(x for x, _ in pairs))
    b = (ctypes.c_int32 * len(pairs))(*(y for _, y in pairs))
    assert ckernel.s_sum_rshift(a, b, len(pairs), n) == fm.rshift(sum(x * y for x, y in pairs), n)


def test_five_extreme_products_kept_by_quarters_are_exact(ckernel):
    """The worst case of the saturating covariance predict's rows: five products of INT32_MIN
    with itself (5 2^62, past 64 bits) and with INT32_MAX, each shift."""
    lo, hi = -(2**31), 2**31 - 1
    for a_, b_ in ([lo] * 5, [lo] * 5), ([lo] * 5, [hi] * 5), ([hi, lo, hi, lo, hi], [hi, hi, lo, lo, hi]):
        for n in (2, 25, 31, 62):
            a, b = (ctypes.c_int32 * 5)(*a_), (ctypes.c_int32 * 5)(*b_)
            exact = sum(x * y for x, y in zip(a_, b_, strict=True))
            assert ckernel.s_sum_rshift(a, b, 5, n) == fm.rshift(exact, n), (a_, b_, n)


def _program(ckernel, directory, name, source, flags=CORE_WARNINGS, opt=("-O2",)):
    """A host program of ``source`` that includes the kernel as ``t_fixmath.h``, built with ``flags``."""
    (directory / "t_fixmath.h").write_text(ckernel.header)
    (directory / f"{name}.c").write_text(source)
    exe = directory / name
    subprocess.run(["gcc", *flags, *opt, str(directory / f"{name}.c"), "-o", str(exe)], check=True)
    return exe


EXHAUSTIVE = r"""
#include <stdio.h>
#include <stdlib.h>
#include "t_fixmath.h"
/* Every x in [lo, hi]: r = t_sqrt_unit(x) must be the floor of sqrt(x 2^30), by definition. */
int main(int argc, char **argv)
{
    uint64_t lo, hi, x;
    if (argc != 3) {
        return 2;
    }
    lo = strtoull(argv[1], NULL, 0);
    hi = strtoull(argv[2], NULL, 0);
    for (x = lo; x <= hi; ++x) {
        uint64_t r = (uint64_t)t_sqrt_unit((int32_t)x), n = x << 30;
        if (r * r > n || (r + 1u) * (r + 1u) <= n) {
            printf("x=%llu r=%llu\n", (unsigned long long)x, (unsigned long long)r);
            return 1;
        }
    }
    printf("%llu values\n", (unsigned long long)(hi - lo + 1u));
    return 0;
}
"""


def test_the_mixers_square_root_is_the_exact_floor_over_every_input(ckernel, tmp_path):
    """``<p>_sqrt_unit`` (seed, Newton on 1/√, correction) against the definition of the floor
    square root, r² ≤ x·2³⁰ < (r+1)², for every non-negative int32: 2³¹ values in two processes."""
    # the kernel's C is integer arithmetic without undefined behaviour, so any optimisation gives
    # the same values; -O3 for this host's instructions takes the 2^31 calls in about 60 % of -O2's time
    exe = _program(ckernel, tmp_path, "exhaustive", EXHAUSTIVE, opt=("-O3", "-march=native"))
    halves = [(0, 2**30 - 1), (2**30, 2**31 - 1)]
    procs = [subprocess.Popen([str(exe), str(a), str(b)], stdout=subprocess.PIPE, text=True) for a, b in halves]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert sum(int(o.split()[0]) for o in outs) == 2**31
    assert fm.sqrt_q30(2**30) == 2**30 and fm.sqrt_q30(2**31 - 1) == math.isqrt((2**31 - 1) << 30)


DIVISION = r"""
#include <stdio.h>
#include <stdlib.h>
#include "t_fixmath.h"
/* The definition of t_div: sat32(trunc((x +- den/2) / den)), x = num 2^n, by C's 64-bit division. */
static int32_t by_definition(int32_t num, int32_t den, int n)
{
    int64_t x = n >= 0 ? (int64_t)num * ((int64_t)1 << n) : t_rshift(num, -n);
    int64_t h = den / 2;
    return t_sat((x >= 0 ? x + h : x - h) / den);
}
static uint64_t next(uint64_t *s)
{
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    return *s;
}
/* argv: seed, count. Operands of every bit length, shifts -8..31, and quotients next to the limits. */
int main(int argc, char **argv)
{
    uint64_t s, i, count;
    if (argc != 3) {
        return 2;
    }
    s = strtoull(argv[1], NULL, 0);
    count = strtoull(argv[2], NULL, 0);
    for (i = 0; i < count; ++i) {
        uint64_t r = next(&s);
        int32_t den = (int32_t)(1u + ((uint32_t)r >> (1u + (uint32_t)(r >> 32) % 31u)));
        int n = (int)((r >> 40) % 40u) - 8;
        int32_t num = (int32_t)(uint32_t)next(&s) >> ((r >> 48) % 32u);
        int32_t got, want;
        if ((r >> 56) % 4u == 0u && n >= 0 && n < 31) { /* a quotient near +-2^31 */
            int64_t q = (((int64_t)1 << 31) - 2 + (int64_t)((r >> 58) % 4u)) * den;
            num = (int32_t)(q >> n);
            num = (r >> 60) % 2u ? num : -num;
        }
        got = t_div(num, den, n);
        want = by_definition(num, den, n);
        if (got != want) {
            printf("num=%ld den=%ld n=%d: %ld, by definition %ld\n", (long)num, (long)den, n, (long)got, (long)want);
            return 1;
        }
    }
    printf("%llu divisions\n", (unsigned long long)count);
    return 0;
}
"""


def test_the_division_is_its_definition_over_fifty_million_operands(ckernel, tmp_path):
    """``<p>_div`` (normalised divisor, two UDIV digits) against the 64-bit division it replaces."""
    exe = _program(ckernel, tmp_path, "division", DIVISION, flags=("-std=c99", "-Wall", "-Werror"))
    run = subprocess.run([str(exe), "88172645463325252", "50000000"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout
    assert run.stdout.split()[0] == "50000000"


def test_no_step_of_sincos_can_saturate(ckernel):
    """The C's sincos forms its products and sums without saturation, on the strength of
    ``kernels.sincos_bounds``. The bounds hold with room, and they bound what the reduction
    actually leaves: at every quadrant edge in range (where |r| is largest), within ±64 LSB, the
    C and the saturating Python model agree and r² stays under the bound."""
    x2_max, partial = fm.sincos_bounds()
    assert x2_max < 0.62 * 2**30 and partial < 0.7 * 2**31
    worst = 0
    s, c = ctypes.c_int32(), ctypes.c_int32()
    for k in range(-20, 21):  # the odd multiples of π/4 in |a| < 8, and around them
        centre = round((2 * k + 1) * math.pi / 4 * 2**28)
        for a in range(centre - 64, centre + 65):
            if not -(2**31) <= a < 2**31:
                continue
            n = fm.rshift(a * fm.TWO_OVER_PI_Q30, 58)
            r = fm.rshift((a << 32) - n * fm.HALF_PI_Q60, 30)
            worst = max(worst, fm.rshift(r * r, 30))
            ckernel.s_sincos(ctypes.c_int32(a), ctypes.byref(s), ctypes.byref(c))
            assert (s.value, c.value) == fm.sincos_q30(a), a
    assert 0.61 * 2**30 < worst <= x2_max


PROOFS = r"""
#include <stdio.h>
#include "lqg_fixmath.h"
/* Each proof of the plan, at the operand's extremes (|a c| grows with |a|, and the rounding shift
 * is monotone, so the extremes are the worst case): lqg_mul_c must equal the saturating lqg_mul
 * and stay within the proof's worst magnitude. */
static const struct { int64_t c; int n; int bits; double worst; } proof[] = {
@PROOFS@
};
int main(void)
{
    size_t i;
    int bad = 0;
    for (i = 0; i < sizeof(proof) / sizeof(proof[0]); ++i) {
        int64_t lim = (int64_t)1 << proof[i].bits;
        int64_t as[2] = { -lim, lim - 1 };
        int j, s;
        for (j = 0; j < 2; ++j) {
            for (s = -1; s <= 1; s += 2) {
                int32_t a = (int32_t)as[j], c = (int32_t)(s * proof[i].c);
                int32_t u = lqg_mul_c(a, c, proof[i].n), v = lqg_mul(a, c, proof[i].n);
                if (u != v || (double)(u < 0 ? -(int64_t)u : (int64_t)u) > proof[i].worst) {
                    printf("proof %zu: a=%ld c=%ld n=%d: %ld, saturating %ld\n", i, (long)a, (long)c, proof[i].n,
                           (long)u, (long)v);
                    bad = 1;
                }
            }
        }
    }
    return bad;
}
"""


@pytest.mark.parametrize(
    "kind, heading", [("ekf", "magnetometer"), ("ekf", "yaw_encoder"), ("steady_state", "magnetometer")]
)
def test_the_saturations_the_plan_drops_cannot_trigger(built, tmp_path, kind, heading):
    """Every product the plan proves unsaturated: the C without saturation equals the saturating C
    at the worst operands; the generated core skips the saturation at exactly those shifts."""
    import re

    _, plan, _, d = built(kind, heading)
    proofs = plan.unsaturated
    assert len(proofs) >= 10  # the process model, the Jacobian, the conversions, the mixer
    rows = ",\n".join(
        f"    {{ {p['constant']}, {p['shift']}, {p['operand_bits']}, {p['worst']!r} }}" for p in proofs.values()
    )
    (tmp_path / "proofs.c").write_text(PROOFS.replace("@PROOFS@", rows))
    exe = tmp_path / "proofs"
    subprocess.run(
        ["gcc", *CORE_WARNINGS, "-O2", f"-I{d / 'core'}", str(tmp_path / "proofs.c"), "-o", str(exe)], check=True
    )
    r = subprocess.run([str(exe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout
    code = "".join(f.read_text() for f in (d / "core").glob("*.c"))
    unsat = set(re.findall(r"lqg_mul_c\([^;]*?LQG_SH_(\w+)\)", code))
    sat = set(re.findall(r"lqg_mul\([^;()]*(?:\([^;()]*\)[^;()]*)*, LQG_SH_(\w+)\)", code))
    assert unsat and unsat <= set(proofs), unsat - set(proofs)
    assert not sat & set(proofs), sat & set(proofs)  # a proven product still saturated


@pytest.mark.parametrize("heading", ["magnetometer", "yaw_encoder"])
def test_the_rows_of_constants_whose_v_the_plan_leaves_unsaturated_cannot_saturate(built, heading):
    """``v = P~ h`` of the gyro's rows, whose h are constants: at the int32 operands that
    make the sum largest either way, the rounded sum fits 32 bits, so the model's saturation does
    nothing there; the generated core leaves it out at exactly those rows, and a row 20 % larger
    than the gyro's is refused."""
    import copy
    import re

    from codegen.fixedpoint.bitexact import _sh
    from codegen.fixedpoint.plan import Const

    _, plan, _, d = built("ekf", heading)
    proofs = plan.unsaturated_sums
    assert set(proofs) == {"PH_GYRO"}
    for pr in proofs.values():
        cs = pr["constants"]
        most = sum(c * (2**31 - 1 if c > 0 else -(2**31)) for c in cs)
        least = sum(c * (-(2**31) if c > 0 else 2**31 - 1) for c in cs)
        for acc in (most, least):
            assert fm.sat32(_sh(acc, pr["shift"])) == _sh(acc, pr["shift"]), (pr, acc)
    larger = [Const(round(1.2 * c), 0, 0.0) for c in proofs["PH_GYRO"]["constants"]]
    assert not copy.deepcopy(plan).sum_by_constants("PH_GYRO", larger)
    code = (d / "core" / f"{plan.prefix}_ekf.c").read_text()
    p, P = plan.prefix, plan.prefix.upper()
    unsat = set(re.findall(rf"\({p}_q_t\)\({p}_sh\([^;]*{P}_SH_(PH_\w+)\)\)", code))
    sat = set(re.findall(rf"{p}_sat\({p}_sh\([^;]*{P}_SH_(PH_\w+)\)\)", code))
    assert unsat == set(proofs) and sat and not sat & set(proofs), (unsat, sat)


def test_the_float_kernels_sincos_against_libm_in_double(tmp_path):
    """The float build's sin and cos (reduction by π/2, Taylor polynomials of degree 9 and 8),
    compiled as the float core compiles it, against double-precision sin and cos over the angles
    the core gives it (|a| < 8) and past them: within 1.5e-7, a few float roundings."""
    from codegen.render import RenderJob, render

    header = render(RenderJob("core/fixmath_float.h.j2", "x"), {"p": "t", "P": "T", "spec_hash": "0" * 64})
    (tmp_path / "t_fixmath.h").write_text(header)
    shim = '#include "t_fixmath.h"\nvoid s_sincos(float a, float *s, float *c) { t_sincos(a, s, c); }\n'
    (tmp_path / "shim.c").write_text(shim)
    so = tmp_path / "shim.so"
    subprocess.run(
        ["gcc", *CORE_WARNINGS, "-O2", "-fPIC", "-shared", str(tmp_path / "shim.c"), "-o", str(so), "-lm"], check=True
    )
    lib = ctypes.CDLL(str(so))
    lib.s_sincos.argtypes = [ctypes.c_float, ctypes.POINTER(ctypes.c_float), ctypes.POINTER(ctypes.c_float)]
    s, c = ctypes.c_float(), ctypes.c_float()
    rng = np.random.default_rng(8)
    quadrant_edges = [k * math.pi / 4 + d for k in range(-40, 41) for d in (-1e-6, 0.0, 1e-6)]
    worst = 0.0
    for a in [*rng.uniform(-8, 8, 20000), *rng.uniform(-100, 100, 2000), *quadrant_edges]:
        a = float(np.float32(a))
        lib.s_sincos(a, ctypes.byref(s), ctypes.byref(c))
        worst = max(worst, abs(s.value - math.sin(a)), abs(c.value - math.cos(a)))
    assert worst < 1.5e-7, worst


@pytest.fixture(scope="module")
def default_plan(default_spec):
    from codegen.design import design
    from codegen.estimator.ekf import design_ekf
    from codegen.fixedpoint.quantize import quantize

    return quantize(design(default_spec).require_feasible(), design_ekf(default_spec))


def _named_statements(plan, name):
    """The statement list ``name`` (``module.attribute``) of the default plan, as the C prints it."""
    from codegen.fixedpoint import control_law

    module, attr = name.split(".")
    if module == "control_law":  # a channel's two lists, one after the other
        statements = sum(control_law.channel(plan, int(attr)), ())
    elif module == "scalar_row":  # the row of scalar i, of its group
        i = int(attr)
        group = next(g for g, first in plan.scalar_starts() if first <= i < first + g.scalars)
        statements = sum(scalar_row.statements(i, plan.h_nz[i], group.keys), ())
    elif module == "scalar_gain":  # the accelerometer's; the gate as a statement
        keys = plan.groups[1].keys
        if attr == "scaled_rank_one":
            statements = scalar_gain.scaled_rank_one()
        elif attr == "split":  # the gain's and the correction's fast paths, one after the other
            statements = ()
            for product in scalar_gain.gain(keys) + scalar_gain.correction(keys):
                statements += (scalar_gain.scale(product), scalar_gain.split(product))
        else:
            statements = getattr(scalar_gain, attr)(keys)
        statements = (("q_t fails", statements),) if attr == "gate" else statements
    elif module == "covariance":  # the rewrites' rows and columns, one after the other
        cols = tuple(map(tuple, plan.jacobian_nz))
        made = {"rounded_rows": covariance.rounded_rows, "rounded_columns": covariance.rounded_columns}
        if attr in made:
            statements = sum((st for _, st in made[attr](cols)), ())
        else:
            statements = covariance.scale(plan.f["E"]) if attr == "scale" else getattr(covariance, attr)
    elif attr == "room":  # a rotor of each yaw sign
        statements = mixer.room(0, 1) + mixer.room(1, -1)
    elif module in ("mixer", "alignment", "integrator", "conditioning"):
        modules = {"mixer": mixer, "alignment": alignment, "integrator": integrator, "conditioning": conditioning}
        statements = getattr(modules[module], attr)
    else:
        statements = getattr({"process": process, "measurement": measurement}[module], attr)
    return statements


@pytest.mark.parametrize(
    "name",
    [f"process.{n}" for n in process.__all__]
    + [f"measurement.{n}" for n in measurement.__all__]
    + [f"control_law.{i}" for i in range(3)]
    + [f"mixer.{n}" for n in mixer.__all__]
    + [f"alignment.{n}" for n in alignment.__all__]
    + [f"integrator.{n}" for n in integrator.__all__]
    + ["conditioning.STATEMENTS"]
    + [f"scalar_row.{i}" for i in (0, 3, 6)]
    + [f"scalar_gain.{n}" for n in scalar_gain.__all__ if n not in ("UPPER", "scale")]
    + [f"covariance.{n}" for n in covariance.__all__ if n not in ("SYM", "program")],
)
def test_a_compiled_statement_list_gives_the_interpreters_integers(default_plan, name):
    """:func:`codegen.fixedpoint.expressions.run` compiles a list to Python; on full-range int32
    inputs (the extremes included, so that sums saturate) each statement's value is what the
    reference interpreter, :func:`~codegen.fixedpoint.expressions.execute` (each expression by
    :func:`~codegen.fixedpoint.expressions.evaluate`), gives it, and the C that
    :func:`~codegen.fixedpoint.expressions.c_lines` prints names every target or condition."""
    import collections
    import zlib

    from codegen.fixedpoint import expressions

    module = name.split(".")[0]
    statements = _named_statements(default_plan, name)
    consts = {n: c.value for n, c in default_plan.c.items()}
    shifts = collections.defaultdict(lambda: 5, default_plan.sh)  # the plan's own, and any another variant names

    def leaves(e):
        if isinstance(e, str):
            return set() if e.startswith("C.") or e == "ONE_T" else {e}
        return set().union(*(leaves(a) for a in e[1:] if not isinstance(a, int)))

    def flat(statements):  # an if's statements too
        for t, e, *rest in statements:
            yield t, e
            if t == "if":
                yield from flat(rest[0])

    read = set().union(*(leaves(e) for _, e in flat(statements)))
    rng = np.random.default_rng(zlib.crc32(name.encode()))  # the same inputs in every run
    for trial in range(50):
        index = {"i": trial % 3, "hb": 6, "k": trial % (9 if module == "covariance" else 36)}
        index |= {"j": trial % 6, "l": (trial // 6) % 6, "sym": covariance.SYM}
        extremes = trial % 5 == 0
        names = {expressions.bound(n, {**index, "i": i}) for n in read for i in range(3)}
        start = {
            n: int(rng.choice([-(2**31), 2**31 - 1])) if extremes else int(rng.integers(-(2**31), 2**31))
            for n in sorted(names)
        }
        got = expressions.run(statements, dict(start), consts, shifts, index=index)
        assert got == expressions.execute(statements, dict(start), consts, shifts, index=index)
        looped = expressions.run_each(statements, dict(start), consts, shifts, var="i", over=(2, 0, 1), index=index)
        for i in (2, 0, 1):
            start = expressions.run(statements, start, consts, shifts, index={**index, "i": i})
        assert looped == start  # one function for the loop: the same as a run per index, in order
    lines = [ln for ln in expressions.c_lines(statements, "lqg", bind={"hb": 6}) if not ln.strip() == "}"]
    assert len(lines) == len(list(flat(statements)))
    for (target, _), ln in zip(flat(statements), lines, strict=True):
        if target == "if":
            assert ln.lstrip().startswith("if (") and ln.endswith(") {")
        else:
            assert expressions.bound(expressions._local(target), {"hb": 6}) in ln
            assert ln.rstrip().endswith((";", "*/"))


def test_the_unsaturated_row_gives_the_saturating_integers_wherever_the_covariance_lies(default_plan):
    """:func:`codegen.fixedpoint.scalar_row.unsaturated`, the C's rewrite of the gyro rows' ``v``:
    with the row the Jacobian gives (:func:`codegen.fixedpoint.jacobian.group_rows`) and any
    int32 ``P~``, its extremes included, the narrowed sums equal the saturating ones. The same
    rewrite with a row of large entries wraps where the saturation clips: the proof is what
    makes it exact, and the plan records it for the gyro's shift only."""
    from codegen.fixedpoint import expressions
    from codegen.fixedpoint.jacobian import group_rows

    plan = default_plan
    consts = {n: c.value for n, c in plan.c.items()}
    gyro, first = next((g, f) for g, f in plan.scalar_starts() if g.name == "GYRO")
    assert list(plan.unsaturated_sums) == [gyro.keys.ph]
    rows = group_rows("GYRO", gyro.scalars, {}, consts)
    rng = np.random.default_rng(5)

    def v(statements, i, row, P):
        values = {f"ekf->P[{n}]": int(x) for n, x in enumerate(P)} | {f"H[{i}][{c}]": row[c] for c in plan.h_nz[i]}
        values = expressions.execute(statements, values, consts, plan.sh)
        return [values[f"v[{m}]"] for m in range(9)]

    for axis in range(gyro.scalars):
        i = first + axis
        heads, saturating, _ = scalar_row.statements(i, plan.h_nz[i], gyro.keys)
        narrowed = heads + tuple(scalar_row.unsaturated(st) for st in saturating)
        assert sorted(abs(rows[axis][c]) for c in plan.h_nz[i]) == sorted(
            abs(c) for c in plan.unsaturated_sums[gyro.keys.ph]["constants"]
        )
        for trial in range(200):
            if trial % 4 == 0:  # every entry at an extreme: the largest sums there are
                P = rng.choice([-(2**31), 2**31 - 1], size=45)
            else:
                P = rng.integers(-(2**31), 2**31, size=45)
            assert v(narrowed, i, rows[axis], P) == v(heads + saturating, i, rows[axis], P)
        big = [2**31 - 1] * 9  # a row the proof does not cover
        P = [2**31 - 1] * 45
        assert v(narrowed, i, big, P) != v(heads + saturating, i, big, P)
    with pytest.raises(ValueError, match="not a saturated shift"):
        scalar_row.unsaturated(("innov", ("neg", "nu[0]")))


def _splits(a, b, n):
    """Every ``(2^sa, 2^sb)``, ``sa + sb = 32 - n``, that keeps ``a 2^sa`` and ``b 2^sb`` within a word."""
    for sa in range(0, 33 - n):
        sb = 32 - n - sa
        if abs(a) < 2 ** (31 - sa) and abs(b) < 2 ** (31 - sb):
            yield 2**sa, 2**sb


def test_the_split_products_give_the_saturating_integers_for_every_split_that_fits(default_plan):
    """:func:`codegen.fixedpoint.scalar_gain.split`, the C's fast path of each group's gain
    ``k = v / s`` and correction ``delta += k innov``: with any factors ``2^sa``, ``2^sb`` that keep
    both operands within a word (not only those the C's ``split()`` picks), and a product and a
    sum that stay within a word, it gives the saturating statements' integers. Where the product
    leaves a word, the high word wraps where the saturation clips: the C's tests are what make it
    exact."""
    from codegen.fixedpoint import expressions, scalar_gain

    plan = default_plan
    consts = {n: c.value for n, c in plan.c.items()}
    rng = np.random.default_rng(11)

    def run(statements, values):
        return expressions.execute(statements, dict(values), consts, plan.sh, index={"j": 0})

    checked = 0
    for g in plan.groups:
        for saturating, (a_name, b_name), adds in (
            (scalar_gain.gain(g.keys), ("v[j]", "inv_s"), False),
            (scalar_gain.correction(g.keys), ("kk[j]", "innov"), True),
        ):
            target, expr = saturating[0]
            target = expressions.bound(target, {"j": 0})
            n = plan.sh[(expr[2] if adds else expr)[3]]
            assert 0 <= n <= 32
            fast = (scalar_gain.scale(saturating[0]), *(scalar_gain.split(st) for st in saturating))
            a_key = expressions.bound(a_name, {"j": 0})
            for trial in range(400):
                a = int(rng.integers(-(2 ** rng.integers(1, 32)), 2 ** rng.integers(1, 32)))
                b = int(rng.integers(-(2 ** rng.integers(1, 32)), 2 ** rng.integers(1, 32)))
                if trial % 5 == 0:  # a b an odd multiple of 2^(n - 1): the rounding's tie
                    a = int(2 * rng.integers(-(2**12), 2**12) + 1)
                    b = int(2 * rng.integers(-(2**8), 2**8) + 1) * 2 ** (n - 1)
                d = int(rng.integers(-(2**30), 2**30)) if trial % 2 else int(rng.choice([-(2**31), 2**31 - 1]))
                values = {a_key: a, b_name: b, "delta[0]": d}
                hi = d if adds else 0
                if abs(a * b) >= 2 ** (30 + n) or abs(hi) + abs(a * b) / 2**n + 1 >= 2**31:
                    continue  # the C's split() or split_within() declines it
                exact = run(saturating, values)[target]
                for ma, mb in _splits(a, b, n):
                    got = run(fast, values | {"ma": ma, "mb": mb})
                    assert abs(a * ma) < 2**31 and abs(got[f"{b_name}_sc"]) < 2**31
                    assert got[target] == exact, (g.name, target, a, b, d, ma, mb)
                    checked += 1
            big = {a_key: 2**30, b_name: 2**30, "delta[0]": 0}  # 2^(60 - n) leaves a word
            wrapped = run(fast, big | {"ma": 1, "mb": 2 ** (32 - n)})[target]
            assert wrapped != run(saturating, big)[target]
    assert checked > 5000, checked
    with pytest.raises(ValueError, match="not a product"):
        scalar_gain.split(("ekf->P[e]", ("sat", "ekf->P[e]", ("neg", "x"))))


def test_the_scaled_rank_one_gives_the_saturating_integers_for_every_split_that_fits(default_plan):
    """:func:`codegen.fixedpoint.scalar_gain.scaled_rank_one`, the body of the C's straight-line
    ``rank_one()``: for each group's shift ``n``, gains ``k`` and rows ``v`` within bounds whose
    product fits (``kb vb < 2^(30 + n)``, with a tie of the rounding among them), every pair of
    factors that keeps ``k_j mk`` and ``v_m mv`` within a word, and a ``P~`` within the room the
    products leave, its 45 entries are those of the saturating
    :func:`~codegen.fixedpoint.scalar_gain.rank_one` over the upper triangle. Where the entries
    leave a word, the high word wraps where the saturation clips."""
    from codegen.fixedpoint import expressions, scalar_gain

    plan = default_plan
    consts = {n: c.value for n, c in plan.c.items()}
    fast = scalar_gain.scaled_rank_one()
    rng = np.random.default_rng(12)

    def both(P, k, v, mk, mv, n):
        named = {f"ekf->P[{e}]": P[e] for e in range(45)} | {f"kk[{j}]": k[j] for j in range(9)}
        named |= {f"v[{m}]": v[m] for m in range(9)}
        exact = expressions.run_over(saturating, named, consts, plan.sh, bindings=scalar_gain.UPPER)
        args = {f"P[{e}]": P[e] for e in range(45)} | {f"k[{j}]": k[j] for j in range(9)}
        args |= {f"v[{m}]": v[m] for m in range(9)} | {"mk": mk, "mv": mv}
        got = expressions.execute(fast, args, consts, plan.sh)
        return [got[f"P[{e}]"] for e in range(45)], [exact[f"ekf->P[{e}]"] for e in range(45)]

    checked = 0
    for g in plan.groups:
        saturating = scalar_gain.rank_one(g.keys)
        n = plan.sh[g.keys.kv]
        assert 1 <= n <= 32
        for trial in range(60):
            kb, vb = (int(2 ** rng.integers(0, 31)) for _ in range(2))
            if kb * vb >= 2 ** (30 + n):
                continue  # the C's split_within() declines it
            k = [int(x) for x in rng.integers(-kb, kb + 1, 9)]
            v = [int(x) for x in rng.integers(-vb, vb + 1, 9)]
            if trial % 3 == 0 and vb >= 2 ** (n - 1):  # k_0 v_0 = 2^(n - 1): the rounding's tie
                k[0], v[0] = 1, 2 ** (n - 1)
            room = 2**31 - 2 - (kb * vb >> n)
            P = [int(x) for x in rng.integers(-room, room + 1, 45)]
            for mk, mv in _splits(kb, vb, n):
                got, exact = both(P, k, v, mk, mv, n)
                assert got == exact, (g.name, mk, mv)
                checked += 1
        # P~ at its top, each entry moved up by 2^(30 - n) 2^(n - 30): it leaves a word
        sk = min(32 - n, 15)
        got, exact = both([2**31 - 1] * 45, [-(2**15)] * 9, [2**15] * 9, 2**sk, 2 ** (32 - n - sk), n)
        assert got != exact
    assert checked > 500, checked
