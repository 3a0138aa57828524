"""The covariance predict's statements (codegen.fixedpoint.covariance) against its definition, the
matrix product it stands for, and its fast path's rewrites against the saturating lists."""

import numpy as np
import pytest

from codegen.fixedpoint import covariance, expressions
from codegen.fixedpoint.kernels import rshift, sat32

INT32_MAX = 2**31 - 1


@pytest.fixture(scope="module")
def plan(default_spec):
    from codegen.design import design
    from codegen.estimator.ekf import design_ekf
    from codegen.fixedpoint.quantize import quantize

    return quantize(design(default_spec).require_feasible(), design_ekf(default_spec))


def _cols(plan):
    return tuple(map(tuple, plan.jacobian_nz))


def _named(E, P, q):
    """The C's names of E's non-zeros, P~'s stored entries and Q's diagonal."""
    named = {f"E[{6 * j + n}]": E[j][n] for j in range(6) for n in range(6)}
    named |= {f"P[{covariance.SYM[9 * j + k]}]": P[j][k] for j in range(9) for k in range(j, 9)}
    return named | {f"q_diag[{k}]": q[k] for k in range(9)}


def _predict(plan, E, P, q):
    """P~ after :func:`covariance.program`, run as the integer model runs it (9×9)."""
    shifts = {**plan.sh, "F.E": plan.f["E"]}
    got = expressions.run_sequence(covariance.program(_cols(plan)), _named(E, P, q), {}, shifts)
    return [[got[f"P[{covariance.SYM[9 * j + k]}]"] for k in range(9)] for j in range(9)]


def _definition(plan, E, P, q):
    """``(I + E) P~ (I + E)ᵀ + Q`` as the docstring of :mod:`covariance` defines it: each sum
    of products rounded once to P~'s format and saturated, Q added and saturated on the diagonal."""
    fe, cols = plan.f["E"], _cols(plan)
    M = [row[:] for row in P]
    for j in range(6):
        for k in range(9):
            M[j][k] = sat32(P[j][k] + rshift(sum(E[j][n] * P[n][k] for n in cols[j]), fe))
    out = [row[:] for row in P]
    for j in range(9):
        for k in range(j, 9):
            v = M[j][k]
            if k < 6:
                v = sat32(v + rshift(sum(M[j][n] * E[k][n] for n in cols[k]), fe))
            if j == k:
                v = sat32(v + q[k])
            out[j][k] = out[k][j] = v
    return out


def _draw(rng, plan, e_bits, p_bits, q_bits=20):
    """E at its non-zeros, a symmetric P~ and a diagonal Q, each entry below ``2^bits``."""
    cols = _cols(plan)
    E = [[int(rng.integers(-(2**e_bits), 2**e_bits)) if n in cols[j] else 0 for n in range(6)] for j in range(6)]
    P = [[0] * 9 for _ in range(9)]
    for j in range(9):
        for k in range(j, 9):
            P[j][k] = P[k][j] = int(rng.integers(-(2**p_bits), 2**p_bits))
    q = [int(x) for x in rng.integers(0, 2**q_bits, 9)]
    return E, P, q


def test_the_statements_give_the_definitions_integers_saturated_or_not(plan):
    """Every magnitude up to a full word, so that the sums saturate on some draws: the program's
    stored entries are the definition's, and the symmetric storage leaves P~ symmetric."""
    rng = np.random.default_rng(30)
    saturated = 0
    for trial in range(120):
        e_bits, p_bits = (31, 31) if trial % 3 == 0 else (int(rng.integers(1, 32)), int(rng.integers(1, 32)))
        E, P, q = _draw(rng, plan, e_bits, p_bits, int(rng.integers(1, 31)))
        got, want = _predict(plan, E, P, q), _definition(plan, E, P, q)
        assert got == want, trial
        saturated += any(abs(v) == INT32_MAX or v == -(2**31) for row in got for v in row)
    assert saturated >= 30  # the saturating sums were reached, not only the rounded ones


def test_without_saturation_the_predict_is_the_matrix_product_within_its_rounding(plan):
    """Against ``(I + E) P (I + E)ᵀ + Q`` in floating point (E in units of ``2^-fe``): each entry
    within the two roundings it takes (half an LSB each, the second scaled by up to ``1 + Σ|E|``)."""
    fe = plan.f["E"]
    rng = np.random.default_rng(31)
    for _ in range(50):
        E, P, q = _draw(rng, plan, fe - 4, 24)
        F = np.eye(9)
        F[:6, :6] += np.array(E, dtype=float) / 2.0**fe
        want = F @ np.array(P, dtype=float) @ F.T + np.diag(q)
        got = np.array(_predict(plan, E, P, q), dtype=float)
        row_sum = 1 + np.abs(F[:6, :6] - np.eye(6)).sum(axis=1).max()
        assert np.max(np.abs(got - want)) <= 0.5 * row_sum + 0.5 + 1e-9


def _rounded(plan, E, P, q):
    """P~ after the fast path's statements (:func:`covariance.rounded_rows`, :func:`~covariance.rounded_columns`)
    with E scaled by 2^(32 - fe), as the C runs them: each row over ``k``, each column over ``j <= k``."""
    cols, fe = _cols(plan), plan.f["E"]
    values = _named(E, P, q)
    scale = covariance.scale(fe)
    for k in plan.e_nz():
        values = expressions.run(scale, values, {}, plan.sh, index={"k": k})
    sym = {"sym": covariance.SYM}
    for _, statements in covariance.rounded_rows(cols):
        values = expressions.run_each(statements, values, {}, plan.sh, var="k", over=range(9), index=sym)
    for k, statements in covariance.rounded_columns(cols):
        over = (0,) if k == 0 else range(k + 1)
        values = expressions.run_each(statements, values, {}, plan.sh, var="j", over=over, index=sym)
    out = [[0] * 9 for _ in range(9)]
    for j in range(6):  # the fast path's rows and columns; the bias columns are the saturating lists'
        for k in range(j, 6):
            out[j][k] = out[k][j] = values[f"P[{covariance.SYM[9 * j + k]}]"]
    return out, values


def _fits(plan, E, P, q):
    """Whether every sum of the definition stays within a word, unsaturated."""
    fe, cols = plan.f["E"], _cols(plan)
    M = [row[:] for row in P]
    for j in range(6):
        for k in range(9):
            M[j][k] = P[j][k] + rshift(sum(E[j][n] * P[n][k] for n in cols[j]), fe)
            if abs(M[j][k]) > INT32_MAX - 1:
                return False
    for j in range(6):
        for k in range(j, 6):
            v = M[j][k] + rshift(sum(M[j][n] * E[k][n] for n in cols[k]), fe) + (q[k] if j == k else 0)
            if abs(v) > INT32_MAX - 1:
                return False
    return True


def test_the_rounded_rows_and_columns_give_the_saturating_integers_wherever_no_sum_leaves_a_word(plan):
    """The fast path (the C's where ``predict_bound()`` holds): E below half its range, so that E
    2^(32 - fe) fits a word, and P~ of every magnitude. Where every sum fits, the high-word rewrites
    give the saturating lists' integers, ties of the rounding included (P~ a multiple of 2^(fe - 1));
    where one leaves a word, the high word wraps where the saturation clips."""
    fe = plan.f["E"]
    assert fe <= 32
    rng = np.random.default_rng(32)
    checked = wrapped = 0
    for trial in range(200):
        E, P, q = _draw(rng, plan, fe - 1 - int(rng.integers(1, 8)), int(rng.integers(4, 31)))
        if trial % 4 == 0:  # odd E, P~ odd multiples of 2^(fe - 1): a row of odd length sums to a tie
            E = [[v | 1 if v else 0 for v in row] for row in E]
            P = [[(2 * (v % 64) + 1) << (fe - 1) for v in row] for row in P]
            P = [[P[min(j, k)][max(j, k)] for k in range(9)] for j in range(9)]
        fits = _fits(plan, E, P, q)
        got, _ = _rounded(plan, E, P, q)
        want = _predict(plan, E, P, q)
        same = all(got[j][k] == want[j][k] for j in range(6) for k in range(6))
        if fits:
            assert same, trial
            checked += 1
    top = [[INT32_MAX - 2] * 9 for _ in range(9)]  # P~ at its ceiling, E positive: M leaves a word
    E = [[2 ** (fe - 2) if n in _cols(plan)[j] else 0 for n in range(6)] for j in range(6)]
    q = [2**10] * 9
    assert not _fits(plan, E, top, q)
    got, _ = _rounded(plan, E, top, q)
    want = _predict(plan, E, top, q)
    wrapped = sum(got[j][k] != want[j][k] for j in range(6) for k in range(6))
    assert checked > 100 and wrapped > 0, (checked, wrapped)
