"""The operation counts printed into the generated EKF, checked against the C code itself.

The core is built with ``-O0 -finstrument-functions`` (every kernel call stays a call) and
``tests/c/count_calls.c`` counts each (callee, call site) pair; ``nm`` names them. A kernel call
counts where the EKF's own code makes it (the products inside sincos are sincos's), exactly as
:func:`codegen.fixedpoint.bitexact.count_operations` defines the counts the generator prints.
"""

import bisect
import ctypes
import functools
import re
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import codegen.fixedpoint.bitexact as fmod
from codegen.fixedpoint.bitexact import FixedCore, count_operations, operations_per_call
from codegen.render.context import operations_text
from hil.build.corelib import CoreLib
from hil.build.toolchain import CORE_WARNINGS

from conftest import VARIANTS

COUNTER = Path(__file__).parent / "c" / "count_calls.c"
KIND = {
    "prod": "mul",
    "mul": "mul",
    "mul_c": "mul",
    "sub_hi": "mul",
    "div": "div",
    "sincos": "sincos",
    "atan2": "atan2",
    "isqrt64": "sqrt",
    "sqrt_prod": "sqrt",
    "sqrt_unit": "sqrt",
    "hypot": "sqrt",
}
KERNELS = {*KIND, "sat", "rshift", "rshift4", "sum4", "sh", "horner", "to_cmd"}


def _instrumented(core_dir, out):
    """The core at -O0 with every function instrumented; -Bsymbolic binds the hooks to the counter
    (glibc has empty ones of its own)."""
    obj = out / "count_calls.o"
    subprocess.run(["gcc", "-O0", "-fPIC", "-c", str(COUNTER), "-o", str(obj)], check=True)
    srcs = sorted(str(p) for p in Path(core_dir).glob("*.c"))
    lib = out / "counted.so"
    subprocess.run(
        [
            "gcc",
            *CORE_WARNINGS,
            "-O0",
            "-g",
            "-finstrument-functions",
            "-fPIC",
            "-shared",
            *srcs,
            str(obj),
            "-o",
            str(lib),
            "-lm",
            "-Wl,-Bsymbolic",
        ],
        check=True,
    )
    return lib


def _symbols(lib):
    """``[(address, name)]`` of the library's functions, sorted (static ones included)."""
    st = Path(lib).stat()
    return _symbols_of(str(lib), st.st_mtime_ns, st.st_size)


@functools.cache
def _symbols_of(lib, _mtime_ns, _size):
    """:func:`_symbols` of one build of ``lib`` (read by ``nm`` once, not at every counted call)."""
    out = subprocess.run(["nm", "--defined-only", lib], capture_output=True, text=True, check=True).stdout
    rows = [line.split() for line in out.splitlines()]
    return sorted((int(a, 16), n) for a, t, n in (r for r in rows if len(r) == 3) if t in "tT")


def _calls(lib_path, call, prefix):
    """``[(callee, caller, hits)]``, names without the prefix, of every call made during ``call()``."""
    counter = ctypes.CDLL(str(lib_path))
    syms = _symbols(lib_path)
    by_addr = dict(syms)
    base = ctypes.cast(getattr(counter, f"{prefix}_ekf_update"), ctypes.c_void_p).value - next(
        a for a, n in syms if n == f"{prefix}_ekf_update"
    )
    counter.count_reset()
    call()
    n = 8192
    fn, site, hits = (ctypes.c_void_p * n)(), (ctypes.c_void_p * n)(), (ctypes.c_ulong * n)()
    k = counter.count_dump(fn, site, hits, n)

    addresses = [a for a, _ in syms]

    def name(address):
        """The function whose code holds ``address``: the last symbol at or below it."""
        i = bisect.bisect_right(addresses, address)
        return (syms[i - 1][1] if i else "?").removeprefix(f"{prefix}_")

    return [
        (by_addr.get(fn[i] - base, "?").removeprefix(f"{prefix}_"), name(site[i] - base), hits[i]) for i in range(k)
    ]


def _count(lib_path, call, prefix, caller_is=None):
    """Kernel calls that the core's own code (or only the function ``caller_is``) makes during
    ``call()``, by kind, and how often ``caller_is`` itself was called."""
    ops = Counter()
    for callee, caller, hits in _calls(lib_path, call, prefix):
        if callee in KIND and caller not in KERNELS and caller_is in (None, caller):
            ops[KIND[callee]] += hits
        if callee == caller_is:
            ops["calls"] += hits
    return ops


@pytest.mark.parametrize("kind, heading", VARIANTS)
def test_printed_operation_counts_are_the_codes_own(built, tmp_path, kind, heading):
    _, plan, _, d = built(kind, heading)
    lib_path = _instrumented(d / "core", tmp_path)
    core = CoreLib(lib_path, plan.prefix, "fixed")
    py = FixedCore(plan)
    z = (ctypes.c_int32 * len(py.level_measurement()))(*py.level_measurement())
    ekf = core.core  # the EKF is the core's first member
    lib, p = core.lib, plan.prefix
    getattr(lib, f"{p}_ekf_align")(ekf, z)
    getattr(lib, f"{p}_ekf_update")(ekf, z)
    zero3 = (ctypes.c_int32 * 3)()
    c_ops = {
        "predict": _count(lib_path, lambda: getattr(lib, f"{p}_ekf_predict")(ekf, zero3, ctypes.c_int32(0)), p),
        "update": _count(lib_path, lambda: getattr(lib, f"{p}_ekf_update")(ekf, z), p),
    }
    model = operations_per_call(plan)
    if kind == "ekf":  # what the groups' updates call over the nine scalars, each row as sparse as it is
        per = Counter()  # each group's scalar update is its own function, its shifts constants
        for g in plan.groups:
            per += _count(
                lib_path, lambda: getattr(lib, f"{p}_ekf_update")(ekf, z), p, caller_is=f"update_{g.name.lower()}"
            )
        assert per.pop("calls") == len(plan.h_nz)  # the scalars fused (the accelerometer: two of its three axes)
        # the scalars' rank-one updates proven not to saturate are one shared function's products
        shared = _count(lib_path, lambda: getattr(lib, f"{p}_ekf_update")(ekf, z), p, caller_is="rank_one")
        assert shared.pop("calls") == len(plan.h_nz)  # at level every scalar's update is proven to fit
        per += shared
        rows, gains = [], []  # a scalar's whole count; the part its group's update forms (v, innov and s are the row's)
        for i in range(len(plan.h_nz)):
            one_core, g = FixedCore(plan), plan.groups[0].keys
            with count_operations() as row:
                innov, v, s = one_core._scalar_row(i, [0] * 9, 0, [0] * 9)
            with count_operations() as gain:
                one_core._scalar_gain(innov, v, s, g, [0] * 9)
            rows.append(+row + +gain)
            gains.append(+gain)
        assert per == sum(gains, Counter())
        densest = max(rows, key=lambda c: c["mul"])
        assert +model["scalar"] == densest  # the printed one: the row touching the most states
    scalar = +model.pop("scalar")
    assert c_ops == {k: +v for k, v in model.items()}, (c_ops, model)
    assert c_ops["update"]["div"] == len(plan.h_nz) * (kind == "ekf")  # one 1/s per scalar (1/cos θ is the predict's)
    text = (d / "core" / f"{p}_ekf.c").read_text()
    assert f"Per call: {operations_text(c_ops['predict'])}." in text
    flat = re.sub(r"\s*\n \*\s*", " ", text)
    assert f"Per call, every scalar accepted: {operations_text(c_ops['update'])}." in flat
    most = "Per scalar, at most (the row touching the most states)"
    assert kind != "ekf" or f"{most}: {operations_text(scalar)}." in flat


def _upper(P):
    """The 45 stored entries of a 9 × 9 covariance, the upper triangle by rows."""
    return [P[j][k] for j in range(9) for k in range(j, 9)]


def _set_state(lib, x, P, bound):
    """The EKF state in ``lib``'s core set to x, P~ and the bound on ``|P~|``: ``x[9]``, the 45 stored
    entries, ``p_bound``, as the C lays them out. Returns the 55 words, to read back."""
    state = (ctypes.c_int32 * 55).from_buffer(lib.core)
    state[:] = x + _upper(P) + [bound]
    return state


def _against_model(core, counted, prefix, part, args, x, P, py, trial):
    """``<prefix>_ekf_<part>(ekf, *args)`` from the state (x, P~), P~ within ``P_MAX``: in the -O2 core,
    where it must give the model ``py``'s state (already run), integer for integer; then in the
    instrumented build, whose calls it returns (:func:`_calls`)."""
    for lib in (core, counted):
        state = _set_state(lib, x, P, py.C["P_MAX"])
        run = functools.partial(getattr(lib.lib, f"{prefix}_ekf_{part}"), lib.core, *args)
        if lib is core:
            run()
            assert list(state[:9]) == py.x, trial
            assert list(state[9:54]) == _upper(py.P), trial
    return _calls(counted.lib._name, run, prefix)


def _conditioned(rng, floor, top):
    """A covariance ``condition()`` can leave: diagonal in [floor, top] (log-uniform, a third of the
    time three entries at top), correlations in [-1, 1] or 0, not always PSD."""
    diag = np.exp(rng.uniform(np.log(floor), np.log(top), 9)).astype(np.int64)
    if rng.random() < 1 / 3:
        diag[rng.integers(0, 9, 3)] = top
    rho = rng.uniform(-1, 1, (9, 9)) * (rng.random((9, 9)) < 0.7)
    P = [
        [int(diag[j]) if j == k else int(rho[min(j, k), max(j, k)] * np.sqrt(diag[j] * diag[k])) for k in range(9)]
        for j in range(9)
    ]
    return P


@pytest.mark.parametrize("heading", ["magnetometer", "yaw_encoder"])
def test_the_unsaturated_update_is_taken_only_where_it_gives_the_saturating_integers(built, tmp_path, heading):
    """Covariances anywhere ``condition()`` leaves them and measurements from level to full scale:
    the C update (-O2) is the saturating model's, integer for integer. The unsaturated forms (the
    gains, the corrections and the shared rank-one update) are taken for some scalars and refused
    for others, as the instrumented build counts them."""
    _, plan, core, d = built("ekf", heading)
    counted = CoreLib(_instrumented(d / "core", tmp_path), plan.prefix, "fixed")
    p, C = plan.prefix, plan.c
    floor, top = C["P_FLOOR"].value, C["P_MAX"].value
    level = FixedCore(plan).level_measurement()
    rng = np.random.default_rng(5)
    paths, accepted = Counter(), 0
    for trial in range(300):
        P = _conditioned(rng, floor, top)
        x = [int(v) for v in rng.normal(0, 2**23, 9)]
        spread = 2.0 ** rng.uniform(4, 30)
        z = [int(np.clip(z0 + rng.normal(0, spread), -(2**31), 2**31 - 1)) for z0 in level]
        py = FixedCore(plan)
        py.x, py.P, py.aligned = list(x), [row[:] for row in P], True
        py.update(z)
        zc = (ctypes.c_int32 * len(z))(*z)
        for callee, caller, hits in _against_model(core, counted, p, "update", (zc,), x, P, py, trial):
            paths[callee, caller.startswith("update_")] += hits
        gating = FixedCore(plan)  # the components along the predicted vectors are gated, never fused
        gating.x = list(x)
        gated_only = sum(
            gating._gated(nu, gating.C[g.keys.r], g.keys) for g, nu in gating._h_and_H(gating._trig(), z)[2]
        )
        accepted += len(plan.h_nz) - (py.rejected - gated_only)
    taken = paths["rank_one", True]
    # each scalar's gains and corrections: nine products rounded by their high word, or nine saturated
    assert paths["round_hi", True] > 0 and paths["mul", True] > 0, paths
    assert 0.2 * accepted < taken < 0.9 * accepted, (taken, accepted)


def _process_jacobian_bound(py):
    """``|E| <= eo + 1`` for the model's state: the OR of the predict's E entries' bounds, as the C forms them."""
    values = py._process_values(py._trig(kinematics=True))
    py._derivatives(values)
    py._jacobian(values)
    J = [values.get(f"J[{k}]", 0) for k in range(36)]
    ce, n = py.A["CE"], py.p.sh["CE_E"]
    eo = 0
    for j, cols in enumerate(py.p.jacobian_nz):
        for c in cols:
            e = fmod.rmul(J[6 * j + c], ce[6 * j + c], n)
            eo |= ~e if e < 0 else e
    return eo


def test_the_unsaturated_covariance_predict_is_taken_only_where_it_gives_the_saturating_integers(
    built, tmp_path, monkeypatch
):
    """The predict's covariance sums, rounded by their high word where ``predict_bound()`` proves they
    fit. From covariances anywhere ``condition()`` leaves them, with rates, moments and rotor speeds
    from rest to full scale, and from states where only the room check can refuse (E within its
    headroom, P~ at the ceiling and correlated in full, a sum the model saturates), the C predict
    (-O2) is the saturating model's, integer for integer; both forms ran, as the instrumented build
    counts them."""
    _, plan, core, d = built("ekf", "magnetometer")
    counted = CoreLib(_instrumented(d / "core", tmp_path), plan.prefix, "fixed")
    p, C = plan.prefix, plan.c
    top, headroom = C["P_MAX"].value, 2 ** (plan.f["E"] - 1) - 1
    rng = np.random.default_rng(6)

    def inputs():
        x = [int(np.clip(v, -(2**31), 2**31 - 1)) for v in rng.normal(0, 2.0 ** rng.uniform(10, 31), 9)]
        x[3:6] = [int(a) for a in rng.integers(-C["PI"].value, C["PI"].value, 3)]  # wrapped, as the core keeps them
        u = [int(v) for v in rng.integers(-(2**31), 2**31, 3) >> int(rng.integers(0, 24))]
        return x, u, int(rng.integers(-(2**31), 2**31) >> int(rng.integers(0, 24)))

    def model(P, x, u, w):
        py = FixedCore(plan)
        py.x, py.P, py.u_ach, py.omega_r = list(x), [row[:] for row in P], list(u), w
        return py

    cases = [(_conditioned(rng, C["P_FLOOR"].value, top), *inputs()) for _ in range(300)]
    clipped, real_sat = [], fmod.sat32
    monkeypatch.setattr(fmod, "sat32", lambda v: clipped.append(v != real_sat(v)) or real_sat(v))
    found = 0
    while found < 10:
        x, u, w = inputs()
        sigma = rng.choice([-1, 1], 9)
        P = [[int(top * sigma[j] * sigma[k]) for k in range(9)] for j in range(9)]
        py = model(P, x, u, w)
        if _process_jacobian_bound(py) < headroom:
            clipped.clear()
            py.predict()
            if any(clipped):
                cases.append((P, x, u, w))
                found += 1
    monkeypatch.setattr(fmod, "sat32", real_sat)
    paths = Counter()
    for trial, (P, x, u, w) in enumerate(cases):
        py = model(P, x, u, w)
        py.predict()
        uc = (ctypes.c_int32 * 3)(*u)
        for callee, caller, hits in _against_model(
            core, counted, p, "predict", (uc, ctypes.c_int32(w)), x, P, py, trial
        ):
            paths[callee, caller] += hits
    assert paths["round_hi", "ekf_predict"] > 0 and paths["rshift4", "ekf_predict"] > 0, paths


def test_the_update_after_a_predict_starts_from_the_bound_the_predict_proved(built, tmp_path):
    """The bound on ``|P~|`` each part leaves in ``p_bound`` for the next: the update's
    ``condition()`` the OR of its clamped diagonal, the predict (which does not condition) its proven
    ``b2`` from it, or ``INT32_MAX`` where it saturated. From covariances anywhere ``condition()``
    leaves them, with rates from rest to full scale, every ``|P~|`` is within the bound stored after
    each part, and the C predict and the update after it are the saturating model's, integer for
    integer, with the unsaturated rank-one taken."""
    _, plan, core, d = built("ekf", "magnetometer")
    counted = CoreLib(_instrumented(d / "core", tmp_path), plan.prefix, "fixed")
    p, C = plan.prefix, plan.c
    top = C["P_MAX"].value
    level = FixedCore(plan).level_measurement()
    rng = np.random.default_rng(8)
    bounds, paths = Counter(), Counter()
    for trial in range(150):
        P = _conditioned(rng, C["P_FLOOR"].value, top)
        x = [int(np.clip(v, -(2**31), 2**31 - 1)) for v in rng.normal(0, 2.0 ** rng.uniform(10, 31), 9)]
        x[3:6] = [int(a) for a in rng.integers(-C["PI"].value // 3, C["PI"].value // 3, 3)]
        u = [int(v) for v in rng.integers(-(2**31), 2**31, 3) >> int(rng.integers(8, 24))]
        z = [int(np.clip(z0 + rng.normal(0, 2.0 ** rng.uniform(4, 24)), -(2**31), 2**31 - 1)) for z0 in level]
        py = FixedCore(plan)
        py.x, py.P, py.u_ach, py.aligned = list(x), [row[:] for row in P], list(u), True
        py.predict()
        predicted = _upper(py.P)
        py.update(z)
        uc, zc = (ctypes.c_int32 * 3)(*u), (ctypes.c_int32 * len(z))(*z)
        for lib in (core, counted):
            state = _set_state(lib, x, P, top)
            getattr(lib.lib, f"{p}_ekf_predict")(lib.core, uc, ctypes.c_int32(0))
            bound = state[54] & 0xFFFFFFFF
            assert list(state[9:54]) == predicted, trial
            assert max(abs(v) for v in predicted) <= bound, (trial, bound)
            bounds[bound == 2**31 - 1, bound > top] += 1
            run = functools.partial(getattr(lib.lib, f"{p}_ekf_update"), lib.core, zc)
            if lib is core:
                run()
                assert list(state[:9]) == py.x, trial
                assert list(state[9:54]) == _upper(py.P), trial
                assert max(abs(v) for v in state[9:54]) <= state[54] <= top, trial  # condition()'s bound
            else:
                for callee, caller, hits in _calls(counted.lib._name, run, p):
                    paths[callee, caller.startswith("update_")] += hits
    assert bounds[False, True] > 0 and bounds[True, True] > 0, bounds  # proven bounds above P_MAX, and none
    assert paths["rank_one", True] > 0, paths
