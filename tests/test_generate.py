"""The generated C core: bit-exact with the Python model, accurate, strict, deterministic."""

import math
import re
import shutil
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from simdata import sensor_run

from codegen.design import design
from codegen.estimator import design_ekf
from codegen.fixedpoint.bitexact import FixedCore
from codegen.fixedpoint.reference_core import ReferenceCore
from codegen.generate import generate_files
from codegen.render import RenderJob, render
from hil.build.toolchain import CORE_WARNINGS, TOOLCHAINS

from conftest import VARIANTS


def _arm_gcc():
    exe = shutil.which("arm-none-eabi-gcc")
    if exe is None:
        pytest.fail("arm-none-eabi-gcc is missing: run `make sysdeps` (make test installs it)")
    return exe


def _run_both(py, lib, steps):
    for k, frame in enumerate(steps):
        gy, ac, hd, ref = ([int(v) for v in part] for part in frame[:4])
        armed = bool(frame[4])
        a = py.step(gy, ac, hd, ref, armed)
        b = lib.step(gy, ac, hd, ref, armed)
        assert a == b, f"step {k}: " + ", ".join(f"{key}: {a[key]} != {b[key]}" for key in a if a[key] != b[key])


@pytest.mark.parametrize("kind, heading", VARIANTS)
def test_c_is_bit_exact_with_python_model_on_a_realistic_run(built, kind, heading):
    spec, plan, lib, _ = built(kind, heading)
    lib.reset()
    py = FixedCore(plan)
    rng = np.random.default_rng(2)
    steps = []
    for k, (_x, gy, ac, hd) in enumerate(sensor_run(spec, 1500, seed=3)):
        ref = [int(v) for v in rng.normal(0, 0.2, 3) * 2**28] if k % 300 == 0 or not steps else steps[-1][3]
        steps.append((gy, ac, hd, ref, 50 < k < 1200))
    _run_both(py, lib, steps)


int16 = st.integers(-32768, 32767)
frame = st.tuples(
    st.lists(int16, min_size=3, max_size=3),
    st.lists(int16, min_size=3, max_size=3),
    st.lists(int16, min_size=3, max_size=3),
    st.lists(st.integers(-(2**31), 2**31 - 1), min_size=3, max_size=3),
    st.booleans(),
)


@pytest.mark.parametrize("kind, heading", VARIANTS)
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seq=st.lists(frame, min_size=1, max_size=40))
def test_c_is_bit_exact_with_python_model_on_extreme_inputs(built, kind, heading, seq):
    """Full-scale counts, references anywhere in int32 (beyond ±π), arming toggled at random."""
    _, plan, lib, _ = built(kind, heading)
    lib.reset()
    py = FixedCore(plan)
    if heading == "yaw_encoder":
        seq = [(g, a, [h[0] * 65536 + (h[1] & 0xFFFF)], r, arm) for g, a, h, r, arm in seq]  # int32 counts
    _run_both(py, lib, seq)


@pytest.mark.parametrize("heading, tol_rp, tol_yaw", [("magnetometer", 0.002, 0.02), ("yaw_encoder", 0.002, 0.002)])
def test_fixed_ekf_tracks_the_double_reference_over_a_long_run(built, heading, tol_rp, tol_yaw):
    """80 s at 250 Hz, disarmed (estimator only): attitude difference in degrees, and the covariance.

    The double reference updates with the Joseph form; the core with the rank-one ``P - k vᵀ``
    in symmetric storage. The same filter, so P~ must agree with the reference's S⁻¹ P S⁻¹: the
    variances within 10 % and the correlations within 0.1. The bias entries set both margins
    (6 % and 0.065 here, with the Joseph form as with the rank-one one): their random walk's
    variance per period is 2 LSB of Q2.29.
    """
    spec, plan, lib, _ = built("ekf", heading)
    lib.reset()
    ekf = design_ekf(spec)
    ref = ReferenceCore(design(spec).require_feasible(), ekf)
    fx = plan.f["X"]
    worst = np.zeros(3)
    for _x, gy, ac, hd in sensor_run(spec, 20000, seed=5):
        a = lib.step(list(gy), list(ac), list(hd), [0, 0, 0], False)
        b = ref.step(gy, ac, hd, [0, 0, 0], False)
        d = np.array(a["x"][3:6]) / 2**fx - b["x"][3:6]
        d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi
        worst = np.maximum(worst, np.abs(np.rad2deg(d)))
    assert np.all(worst[:2] < tol_rp), worst
    assert worst[2] < tol_yaw, worst
    scale = np.sqrt(ekf.p0_diag)
    want = ref.ekf.P / np.outer(scale, scale)
    got = _covariance(lib, plan)
    np.testing.assert_allclose(np.diag(got), np.diag(want), rtol=0.1)
    corr = got / np.sqrt(np.outer(np.diag(got), np.diag(got)))
    np.testing.assert_allclose(corr, want / np.sqrt(np.outer(np.diag(want), np.diag(want))), atol=0.1)


def _covariance(lib, plan, numeric="fixed"):
    """P~ as the core holds it: x, then the upper triangle of P~ by rows (Q2.29, or float)."""
    words = np.frombuffer(lib.core.raw, dtype=np.int32 if numeric == "fixed" else np.float32, count=9 + 45)
    P = np.zeros((9, 9))
    P[np.triu_indices(9)] = words[9:] / (2 ** plan.f["P"] if numeric == "fixed" else 1.0)
    return P + np.triu(P, 1).T


def test_float_build_tracks_the_double_reference(built):
    spec, _, lib, _ = built("ekf", "magnetometer", "float")
    lib.reset()
    ref = ReferenceCore(design(spec).require_feasible(), design_ekf(spec))
    worst = 0.0
    for _x, gy, ac, hd in sensor_run(spec, 5000, seed=6):
        a = lib.step(list(gy), list(ac), list(hd), [0.1, -0.1, 0.0], True)
        b = ref.step(gy, ac, hd, [0.1, -0.1, 0.0], True)
        worst = max(worst, float(np.abs(np.rad2deg(np.array(a["x"][3:5]) - b["x"][3:5])).max()))
    assert worst < 0.01


def test_controller_output_within_a_few_lsb_of_double(built):
    """Same integer inputs: the clamped moment differs from double arithmetic by a few LSB of the U format.

    (The reference's own rounding into the state format, 2^-(F_X+1) rad, is an input resolution.)
    """
    spec, plan, _, _ = built()
    py = FixedCore(plan)
    d = design(spec).require_feasible()
    K = np.vstack([d.channels[ch].K for ch in ("roll", "pitch", "yaw")])
    fx, fu, fi = plan.f["X"], plan.f["U"], plan.f["I"]
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(2000):
        x = rng.uniform(-1, 1, 9) * [3, 3, 3, 0.5, 0.5, 3, 0, 0, 0]
        refs = rng.uniform(-0.5, 0.5, 3)
        integ = rng.uniform(-1, 1, 3) * 0.1
        py.x = [int(v) for v in np.round(x * 2**fx)]
        py.integ = [int(v) for v in np.round(integ * 2**fi)]
        ref_q = [int(v) for v in np.round(refs * 2**28)]
        _, u_fix, e_q = py.control(ref_q)
        xq = np.array(py.x) / 2**fx
        e = np.array(e_q) / 2**fx  # the error as the fixed law sees it (reference rounded to the state format)
        u_dbl = -np.sum(K * np.column_stack([xq[:3], e, np.array(py.integ) / 2**fi]), axis=1)
        u_dbl = np.clip(u_dbl, -d.model.moment_limits, d.model.moment_limits)
        worst = max(worst, float(np.abs(np.array(u_fix) / 2**fu - u_dbl).max() * 2**fu))
    assert worst <= 8, f"{worst:.2f} LSB"


def test_mixer_matches_the_model_mixer(built):
    spec, plan, _, _ = built()
    py = FixedCore(plan)
    m = design(spec).model
    fu = plan.f["U"]
    rng = np.random.default_rng(1)
    for _ in range(3000):
        u = rng.uniform(-1.3, 1.3, 3) * m.moment_limits
        cmd, ach, _, sat = py.mix([int(v) for v in np.round(u * 2**fu)])
        omega, ach_d, sat_d = m.mix(np.round(u * 2**fu) / 2**fu)
        cmd_d = (omega - m.omega_min) / (m.omega_max - m.omega_min) * 65535
        assert np.abs(np.array(cmd) - cmd_d).max() <= 2.0
        np.testing.assert_allclose(np.array(ach) / 2**fu, ach_d, atol=1e-6)
        for i in range(2):  # roll and pitch saturation flags agree away from the limit itself
            if abs(abs(u[i]) - m.moment_limits[i]) > 1e-3 * m.moment_limits[i]:
                assert sat[i] == sat_d[i]


def test_the_integrators_sum_the_error_hold_in_a_cut_and_stop_at_their_limit(built):
    """Closed forms of the conditional integration (:mod:`codegen.fixedpoint.integrator`): with
    no cut, n steps of a constant error add n round(e Ts); a cut in the direction the increment
    pushes holds the integral, one against it lets it move; it never passes ``I_MAX``."""
    spec, plan, _, _ = built()
    py = FixedCore(plan)
    fx, fi = plan.f["X"], plan.f["I"]
    e = [round(0.1 * 2**fx), round(-0.05 * 2**fx), round(0.2 * 2**fx)]
    step = [round(x * 2.0**-fx * spec.control.Ts * 2**fi) for x in e]
    py.integ = [0, 0, 0]
    for _ in range(10):
        py.integrate(e, [0, 0, 0], [0, 0, 0], [0, 0, 0])
    assert [abs(a - 10 * b) <= 10 for a, b in zip(py.integ, step, strict=True)] == [True] * 3
    signs = plan.arrays["KI_SIGN"]
    held = list(py.integ)
    pushes = [-signs[i].value * step[i] for i in range(3)]  # the sign each increment moves u by
    py.integrate(e, [0, 0, 0], [0, 0, 0], [1 if p > 0 else -1 for p in pushes])  # cut where it pushes
    assert py.integ == held
    py.integrate(e, [0, 0, 0], [0, 0, 0], [-1 if p > 0 else 1 for p in pushes])  # cut against it
    assert all(abs(a - h - b) <= 1 for a, h, b in zip(py.integ, held, step, strict=True))
    held = list(py.integ)
    py.integrate(e, [5, 5, 5], [0, 0, 0], [0, 0, 0])  # the controller's own cut: u_raw > u, saturated upwards
    for i in range(3):
        assert (py.integ[i] == held[i]) == (pushes[i] > 0), i
    for _ in range(2000):
        py.integrate([2**30] * 3, [0, 0, 0], [0, 0, 0], [0, 0, 0])
    assert py.integ == py.i_max


@pytest.mark.parametrize("numeric", ["fixed", "float"])
def test_covariance_stays_healthy_for_ten_minutes(built, numeric):
    """150 000 periods at rest: P~ symmetric, diagonal within its clamps, positive definite (both
    builds condition it once a step, after the update)."""
    spec, plan, lib, _ = built("ekf", "magnetometer", numeric)
    lib.reset()
    s = spec.sensors
    rng = np.random.default_rng(7)
    g_counts = s.gravity / s.accel.resolution
    mag = np.array(s.mag.field_ned) / s.mag.resolution
    n = 150000
    gy = np.round(rng.normal(0, s.gyro.noise_density / math.sqrt(spec.control.Ts), (n, 3)) / s.gyro.resolution).astype(
        int
    )
    sd = 1 / math.sqrt(spec.control.Ts)  # white noise of density N has std N/√Ts per sample
    ac = np.round(np.array([0, 0, -g_counts]) + rng.normal(0, s.accel.noise_density * sd / s.accel.resolution, (n, 3)))
    mg = np.round(mag + rng.normal(0, s.mag.noise_density * sd / s.mag.resolution, (n, 3)))
    ac, mg = ac.astype(int), mg.astype(int)
    for k in range(n):
        out = lib.step(gy[k].tolist(), ac[k].tolist(), mg[k].tolist(), [0, 0, 0], False)
    P = _covariance(lib, plan, numeric)
    assert np.linalg.eigvalsh(P).min() > 0
    assert np.all(np.diag(P) <= 2.0) and np.all(np.diag(P) > 0)
    assert max(abs(v) for v in out["x"][3:5]) / (2 ** plan.f["X"] if numeric == "fixed" else 1.0) < np.deg2rad(0.1)
    assert out["rejected"] < n * 9 * 1e-3


def test_the_float_build_conditions_a_hostile_covariance_into_its_clamps(built):
    """Covariances no filter reaches: variances a thousand times beyond P_MAX and below P_FLOOR,
    covariances up to ten times beyond Cauchy-Schwarz, either sign. After one update of the float
    core (level, at rest) every variance is within [P_FLOOR, P_MAX], every covariance within
    sqrt(d_j d_k) of its clamped diagonal, and all are finite."""
    import ctypes

    spec, plan, lib, _ = built("ekf", "magnetometer", "float")
    floor, top = plan.c["P_FLOOR"].real, plan.c["P_MAX"].real
    update = getattr(lib.lib, f"{plan.prefix}_ekf_update")
    field = np.asarray(spec.sensors.mag.field_ned, dtype=float)
    z = (ctypes.c_float * 9)(0, 0, 0, 0, 0, -1, *(field / np.linalg.norm(field)))
    upper = [(j, k) for j in range(9) for k in range(j, 9)]  # the stored order
    rng = np.random.default_rng(3)
    for trial in range(200):
        lib.reset()
        d = 10.0 ** rng.uniform(np.log10(floor) - 3, np.log10(top) + 3, 9)
        state = (ctypes.c_float * 54).from_buffer(lib.core)
        state[:9] = [0.0] * 9
        state[9:] = [d[j] if j == k else rng.uniform(-10, 10) * math.sqrt(d[j] * d[k]) for j, k in upper]
        update(lib.core, z)
        P = np.zeros((9, 9))
        for (j, k), v in zip(upper, state[9:], strict=True):
            P[j, k] = P[k, j] = v
        diag = np.diag(P)
        assert np.all(np.isfinite(P)), trial
        assert np.all((diag >= np.float32(floor)) & (diag <= np.float32(top))), (trial, diag)
        assert np.all(np.abs(P) <= np.sqrt(np.outer(diag, diag)) * (1 + 1e-6)), trial


# ---- strictness of the generated C ---------------------------------------------------


def _code_only(text):
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


@pytest.mark.parametrize("kind, heading", VARIANTS)
def test_fixed_core_has_no_floating_point_and_compiles_strict_on_host(built, kind, heading):
    _, _, _, d = built(kind, heading)
    for f in sorted((d / "core").iterdir()):
        code = _code_only(f.read_text())
        assert not re.search(r"\b(float|double)\b", code), f.name
        assert not re.search(r"\b(malloc|calloc|free|printf|fopen|time|clock)\s*\(", code), f.name
        if f.suffix == ".c":
            subprocess.run(["gcc", *CORE_WARNINGS, "-O2", "-c", str(f), "-o", str(d / (f.stem + ".o"))], check=True)


def _nm(obj, tool="nm"):
    out = subprocess.run([tool, str(obj)], capture_output=True, text=True, check=True).stdout
    return [line.split() for line in out.splitlines() if line.strip()]


@pytest.mark.cross
@pytest.mark.parametrize("numeric", ["fixed", "float"])
def test_cortex_m3_build_and_soft_float_symbols(built, numeric, tmp_path):
    gcc = _arm_gcc()
    _, plan, _, d = built("ekf", "magnetometer", numeric)
    undefined = set()
    for f in sorted((d / "core").glob("*.c")):
        obj = tmp_path / (f.stem + ".o")
        tc = TOOLCHAINS["cortex-m3"]
        flags = [*tc.cflags, *CORE_WARNINGS, tc.core_optimisation(numeric)]
        subprocess.run([gcc, *flags, "-c", str(f), "-o", str(obj)], check=True)
        for row in _nm(obj, "arm-none-eabi-nm"):
            if row[0] == "U":
                undefined.add(row[1])
            else:
                assert row[-2] not in "bBdD", f"mutable global {row} in {f.name}"
    soft = {u for u in undefined if u.startswith(("__aeabi_f", "__aeabi_d"))}
    if numeric == "fixed":
        assert soft == set(), soft
        assert undefined <= {"memset", "memcpy"} | {  # no 64-bit division routine either
            f"{plan.prefix}_{n}"
            for n in (
                "ekf_reset",
                "ekf_align",
                "ekf_predict",
                "ekf_update",
                "ctrl_reset",
                "gains_default",
                "gains_check",
                "ctrl_law",
                "mix",
                "ctrl_integrate",
            )
        }
    else:
        assert soft, "the float build on a Cortex-M3 must use soft-float helpers (the check would be blind)"


def test_every_symbol_and_macro_carries_the_prefix(tmp_path, default_spec):
    files, _ = generate_files(default_spec, "fixed", prefix="rig7")
    for name, text in files.items():
        if name.endswith((".h", ".c")):
            assert name.startswith("core/rig7_")
            for macro in re.findall(r"#define\s+(\w+)", text):
                assert macro.startswith("RIG7_"), macro
            for guard in re.findall(r"#ifndef\s+(\w+)", text):
                assert guard.startswith("RIG7_")
            (tmp_path / name.split("/")[1]).write_text(text)
    for c in tmp_path.glob("*.c"):
        obj = tmp_path / (c.stem + ".o")
        subprocess.run(["gcc", *CORE_WARNINGS, "-O2", "-c", str(c), "-o", str(obj)], check=True)
        for row in _nm(obj):
            if row[0] != "U" and row[-2] in "TDBR":
                assert row[-1].startswith("rig7_"), row


def test_output_is_deterministic_and_carries_the_spec_hash(default_spec):
    a, _ = generate_files(default_spec, "fixed")
    b, _ = generate_files(default_spec, "fixed")
    assert a == b
    for name, text in a.items():
        if name.endswith((".h", ".c")):
            first = text.splitlines()[0]
            assert "firmware_templates/core/" in first and "do not edit" in first and default_spec.hash in first
    assert f'#define LQG_SPEC_HASH "{default_spec.hash}"' in a["core/lqg_params.h"]
    assert not re.search(r"20\d\d-\d\d-\d\d|/work/|/tmp/", "".join(a.values()))


def test_constants_are_printed_with_value_and_format(default_spec):
    files, plan = generate_files(default_spec, "fixed")
    text = files["core/lqg_params.h"]
    c = plan.c["TS"]
    assert f"#define LQG_C_TS INT32_C({c.value}) /* {c.real:.9g}, Q{31 - c.frac}.{c.frac} */" in text
    for c in plan.c.values():
        assert c.error <= 2.0 ** -(c.frac + 1) + 1e-18


@pytest.mark.parametrize("kind, heading", VARIANTS)
def test_no_saturation_is_reached_on_a_realistic_run(built, kind, heading, monkeypatch):
    """The interval analysis says estimator and mixer never saturate for in-range signals: check it.

    (The control law's raw demand saturates by design before its clamp to the mixer's limits.)
    """
    import traceback

    import codegen.fixedpoint.bitexact as fmod

    spec, plan, _, _ = built(kind, heading)
    clipped = []
    real_sat = fmod.sat32

    def counting_sat(x):
        y = real_sat(x)
        if y != x and traceback.extract_stack(limit=2)[0].name != "control":
            clipped.append(x)
        return y

    monkeypatch.setattr(fmod, "sat32", counting_sat)
    py = FixedCore(plan)
    for _x, gy, ac, hd in sensor_run(spec, 1500, seed=9):
        py.step([int(v) for v in gy], [int(v) for v in ac], [int(v) for v in hd], [0, 2**26, 0], True)
    assert clipped == []


def test_each_group_name_written_out_is_its_family_and_group_and_declared():
    """:data:`~codegen.fixedpoint.keys.GROUP_KEYS` spells every name out; a slip in one (a name of
    another group, or of another family) would pass the plan's checks and mix two groups."""
    from dataclasses import fields

    from codegen.fixedpoint import keys

    declared = {n for kind in ("format", "constant", "shift", "table") for n in keys.declared(kind)}
    assert set(keys.GROUP_KEYS) == set(keys.GROUPS)
    for group, names in keys.GROUP_KEYS.items():
        for f in fields(names):
            assert getattr(names, f.name) == f"{f.name.upper()}_{group}", (group, f.name)
            assert getattr(names, f.name) in declared


def test_each_axis_name_written_out_is_its_family_and_axis_and_declared():
    """:data:`~codegen.fixedpoint.keys.AXIS_KEYS` spells out roll's, pitch's and yaw's names: each
    is its field's family with its axis (``_0``..``_2``, or X, Y, Z for κ), and declared."""
    from dataclasses import fields

    from codegen.fixedpoint import keys

    declared = {n for kind in ("constant", "shift") for n in keys.declared(kind)}
    assert len(keys.AXIS_KEYS) == 3
    for i, names in enumerate(keys.AXIS_KEYS):
        for f in fields(names):
            want = (
                f.name.upper().replace("KAPPA", f"KAPPA_{'XYZ'[i]}") if "kappa" in f.name else f"{f.name.upper()}_{i}"
            )
            assert getattr(names, f.name) == want, (i, f.name)
            assert getattr(names, f.name) in declared


def test_a_misspelt_plan_name_fails_at_generation_naming_it(default_spec):
    """The plan takes and gives only declared names; a template reaching for a macro the plan
    does not hold fails at render, naming the template and the name."""
    import jinja2

    from codegen.fixedpoint import QuantizationError, quantize
    from codegen.render import RenderError, RenderJob, render
    from codegen.render.context import build_context

    d, ekf = design(default_spec).require_feasible(), design_ekf(default_spec)
    plan = quantize(d, ekf)
    with pytest.raises(QuantizationError, match="'ALPHA9' is not a declared constant"):
        plan.const("ALPHA9", 0.5)
    with pytest.raises(QuantizationError, match="'SH_RR' is not a declared shift"):
        _ = plan.sh["SH_RR"]
    with pytest.raises(QuantizationError, match="the shift 'ENC_X' is not part of this rig's plan"):
        _ = plan.sh["ENC_X"]  # declared, but a magnetometer rig has no encoder
    ctx = build_context(plan, d, ekf, "fixed")
    assert ctx["SH"]["RR"] == "LQG_SH_RR" and ctx["C"]["ALPHA1"] == "LQG_C_ALPHA1"
    typo = jinja2.Environment(
        loader=jinja2.DictLoader({"typo.c.j2": "x = {{ SH.ALPHA1_XDD }};"}), undefined=jinja2.StrictUndefined
    )
    with pytest.raises(RenderError, match=r"firmware_templates/typo\.c\.j2: .*ALPHA1_XDD"):
        render(RenderJob("typo.c.j2", "typo.c"), ctx, env=typo)
    assert render(RenderJob("core/params.h.j2", "p.h"), ctx).count("#define LQG_SH_RR (") == 1


CLOCK_DIVISION = r"""
#include <stdio.h>
#include "t_board.h"
int main(void)
{
    uint64_t s = 88172645463325252u, i;
    for (i = 0; i < 20000000u; ++i) {
        uint64_t n;
        uint32_t d;
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        n = s >> (s % 64u);
        d = 1u + (uint32_t)((s >> 20) % 65535u);
        if (i % 4u == 0u) {
            d = (uint32_t[]){1000u, 25u, 16u, 168u}[(s >> 40) % 4u];
        }
        if (t_div_small(n, d) != n / d) {
            printf("n=%llu d=%lu\n", (unsigned long long)n, (unsigned long)d);
            return 1;
        }
    }
    printf("ok\n");
    return 0;
}
"""


def test_the_shells_clock_division_is_the_64_bit_division(tmp_path):
    """``<p>_div_small`` (16-bit digits, no libgcc 64-bit division) against C's ``/``, 20 million times."""
    ctx = {
        "p": "t",
        "P": "T",
        "spec_hash": "0" * 64,
        "links": 2,
        "datagram_gcs": False,
        "tick_hz": 1,
        "tick_source": "-",
        "clock_real": True,
    }
    (tmp_path / "t_board.h").write_text(render(RenderJob("shell/board.h.j2", "t_board.h"), ctx))
    (tmp_path / "clock.c").write_text(CLOCK_DIVISION)
    exe = tmp_path / "clock"
    subprocess.run(["gcc", *CORE_WARNINGS, "-O2", str(tmp_path / "clock.c"), "-o", str(exe)], check=True)
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300)
    assert (run.returncode, run.stdout.strip()) == (0, "ok"), run.stdout


@pytest.mark.parametrize("rig", ["default", "Ixx = Iyy"])
def test_the_predict_reads_only_jacobian_entries_it_writes(rig):
    """J is not cleared before the predict writes it: every entry E is formed from is one the predict
    wrote, and E is formed at the process Jacobian's structural non-zeros only, for the default rig
    and for one with Ixx = Iyy (γ1 = 0, so ṙ does not depend on p or q)."""
    from conftest import modified

    def edit(d):
        if rig != "default":
            d["inertia"]["Iyy"] = d["inertia"]["Ixx"]

    files, plan = generate_files(modified("default", edit), "fixed")
    code = files["core/lqg_ekf.c"]
    body = code[code.index("void lqg_ekf_predict(") : code.index("\n}\n", code.index("void lqg_ekf_predict("))]
    written = {int(i) for i in re.findall(r"\bJ\[(\d+)\] = ", body)}
    read = {int(i) for i in re.findall(r"\(J\[(\d+)\], ce\[", body)}
    assert read == {6 * j + c for j, row in enumerate(plan.jacobian_nz) for c in row}
    assert read and read <= written, read - written
    assert (12 in read) == (rig == "default")  # ∂ṙ/∂p is γ1 q
