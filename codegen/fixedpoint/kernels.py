"""Bit-exact Python model of the fixed-point kernel ``<prefix>_fixmath.h``.

Python integers are exact, so each function here reproduces the C operation bit for bit:
64-bit accumulators, round half up by ``(x + 2^(n-1)) >> n`` on an arithmetic shift,
saturation to int32 on every narrowing, division truncating toward zero (C99) after a
symmetric half-divisor offset, so that it rounds half away from zero.

Maximum errors, measured by ``tests/test_fixmath.py`` over dense sweeps:

* ``sincos``: |error| <= 4e-9 (input Q3.28 rad, output Q1.30), about 4 LSB;
* ``atan2``: |error| <= 5e-8 rad for max(|x|, |y|) >= 2^8 (output Q3.28);
* ``isqrt64``: floor, exact;
* ``sqrt_q30``: floor of the exact square root, error < 1 LSB of Q1.30.
"""

import math

__all__ = [
    "INT32_MAX",
    "INT32_MIN",
    "atan2_q28",
    "cdiv",
    "clamp",
    "clip",
    "div",
    "div_round",
    "hypot",
    "isqrt64",
    "narrow",
    "q",
    "rmul",
    "round_hi",
    "rshift",
    "sat32",
    "sh",
    "sign",
    "sincos_q30",
    "sqrt_prod",
    "sqrt_q30",
    "sub_hi",
    "to_cmd",
]

INT32_MAX = 2**31 - 1
INT32_MIN = -(2**31)
INT64_MAX = 2**63 - 1
INT64_MIN = -(2**63)


def q(value, frac):
    """Round a real to an integer with ``frac`` fractional bits (half away from zero)."""
    v = value * 2.0**frac
    return math.floor(v + 0.5) if v >= 0 else -math.floor(-v + 0.5)


def clamp(x, lo, hi):
    """``x`` within [lo, hi]: ``<p>_clamp``."""
    return lo if x < lo else hi if x > hi else x


def sat32(x):
    """Saturate to int32 (``<p>_sat32``)."""
    return INT32_MAX if x > INT32_MAX else INT32_MIN if x < INT32_MIN else x


def narrow(x):
    """``x`` as C's conversion to a word leaves it (GCC's: modulo 2^32), unchecked: the plan's
    proven sums only, which fit."""
    return ((x + 2**31) % 2**32) - 2**31


def round_hi(hi, x):
    """``<p>_round_hi``: ``hi + round(x 2^-32)``, half up, the high word of the 64-bit sum
    ``hi 2^32 + 2^31 + x`` converted to a word as C converts it (modulo 2^32): for the sums the
    caller proves fit."""
    return narrow(((hi << 32) + (1 << 31) + x) >> 32)


def sub_hi(hi, na, b):
    """``<p>_sub_hi``: ``hi - round(-na b 2^-32)``, half up, the high word of one multiply-accumulate
    onto ``(hi, 2^31 - 1)``, converted to a word as C converts it: for the sums the caller proves fit."""
    return round_hi(hi, na * b - 1)


def rshift(x, n):
    """Round half up and shift right by ``n >= 0`` (``<p>_rshift``)."""
    if n == 0:
        return x
    return (x + (1 << (n - 1))) >> n


def sh(x, n):
    """``<p>_sh``: shift right by ``n >= 0`` with rounding half up, left by ``-n`` otherwise."""
    return rshift(x, n) if n >= 0 else x * (1 << -n)


def to_cmd(x, n):
    """A rotor command: ``sh(x, n)`` within [0, 65535] (``<p>_to_cmd``)."""
    return clamp(sh(x, n), 0, 65535)


def sign(a, b):
    """The sign of ``a - b``: 1, 0 or -1 (``sign_of_difference``)."""
    return (a > b) - (a < b)


def rmul(a, b, n):
    """``sat32(rshift(a*b, n))`` — multiply two int32 in a 64-bit product (``<p>_rmul``)."""
    return sat32(rshift(a * b, n))


def cdiv(a, b):
    """C99 integer division: truncates toward zero."""
    qq = abs(a) // abs(b)
    return qq if (a >= 0) == (b > 0) else -qq


def div_round(num, den, n):
    """``sat32(round(num * 2^n / den))`` for ``den > 0`` (``<p>_div``)."""
    x = num << n
    h = den >> 1
    return sat32(cdiv(x + h if x >= 0 else x - h, den))


def div(num, den, n):
    """``<p>_div``: ``round(num 2^n / den)``, ``den > 0``, saturated; a negative ``n`` shifts
    ``num`` right (rounded) first."""
    if n < 0:
        return div_round(rshift(num, -n), den, 0)
    return div_round(num, den, n)


def isqrt64(x):
    """Floor square root of a non-negative 64-bit value (``<p>_isqrt64``)."""
    return math.isqrt(x)


def sqrt_prod(a, b):
    """``floor(sqrt(a b))`` saturated to a word, for ``a b >= 0`` (``<p>_sqrt_prod``)."""
    return sat32(isqrt64(a * b))


def clip(e, a, b):
    """``sqrt(a b)`` with the sign of ``e`` (``clip_to_bound``): ``e`` clipped to its Cauchy-Schwarz bound."""
    v = sqrt_prod(a, b)
    return v if e > 0 else -v


def hypot(a, b):
    """``floor(sqrt(a² + b²))`` saturated to a word (``<p>_hypot``)."""
    return sat32(isqrt64(a * a + b * b))


def sqrt_q30(x):
    """Square root of a non-negative Q1.30 value, Q1.30 result (floor).

    The C (``<p>_sqrt_unit``) gets there by three Newton steps on 1/√ from :data:`RSQRT_SEED`
    and a final correction to the exact floor, so both return ``isqrt(x << 30)``.
    """
    return isqrt64(max(x, 0) << 30)


#: ``<p>_sqrt_unit``'s seed: 1/√((i + 8.5)/32) in Q2.30 for a normalised input whose top five
#: bits are i + 8 (i = 0..23), good to 5 bits; three Newton steps take it past 30
RSQRT_SEED = [q(1 / math.sqrt((i + 8.5) / 32), 30) for i in range(24)]


# sin/cos: reduction by π/2 in Q3.60, then Horner polynomials in Q1.30 on |r| <= π/4.
HALF_PI_Q60 = q(math.pi / 2, 60)
TWO_OVER_PI_Q30 = q(2 / math.pi, 30)
SIN_COEF = [q(c, 30) for c in (1 / 362880, -1 / 5040, 1 / 120, -1 / 6, 1.0)]
COS_COEF = [q(c, 30) for c in (-1 / 3628800, 1 / 40320, -1 / 720, 1 / 24, -1 / 2, 1.0)]


def _horner(coef, x2):
    p = coef[0]
    for c in coef[1:]:
        p = sat32(rmul(p, x2, 30) + c)
    return p


def sincos_bounds():
    """``(x2_max, partial_max)``: the largest ``r²`` (Q1.30) the reduction can leave and the
    largest magnitude any partial Horner sum can reach from it, by interval arithmetic.

    The reduction leaves ``|r| <= π/4 + 2^-26``: the quadrant is rounded from ``a 2/π`` with
    ``2/π`` in Q1.30, an error under ``8 · 2^-31`` for ``|a| < 8``, which moves ``r`` by less
    than ``π/2`` times that. Both bounds are below ``2^31``, so no product or sum of
    ``<p>_sincos`` can saturate, and the C forms them without saturation.
    """
    x2_max = math.ceil((math.pi / 4 + 2.0**-26) ** 2 * 2**30) + 1
    worst = 0
    for coef in (SIN_COEF, COS_COEF):
        b = abs(coef[0])
        for c in coef[1:]:
            b = b * x2_max // 2**30 + 1 + abs(c)
            worst = max(worst, b)
    return x2_max, worst


def sincos_q30(a):
    """``(sin a, cos a)`` in Q1.30 for ``a`` in Q3.28 rad (|a| < 8) (``<p>_sincos``)."""
    n = rshift(a * TWO_OVER_PI_Q30, 58)  # nearest quadrant
    r60 = (a << 32) - n * HALF_PI_Q60
    r = sat32(rshift(r60, 30))  # Q1.30, |r| <= π/4
    x2 = rmul(r, r, 30)
    s = rmul(_horner(SIN_COEF, x2), r, 30)
    c = _horner(COS_COEF, x2)
    quadrant = n & 3
    if quadrant == 0:
        return s, c
    if quadrant == 1:
        return c, -s
    if quadrant == 2:
        return -s, -c
    return -c, s


CORDIC_N = 30
CORDIC_ATAN_Q28 = [q(math.atan(2.0**-i), 28) for i in range(CORDIC_N)]
PI_Q28 = q(math.pi, 28)


def atan2_q28(y, x):
    """``atan2(y, x)`` in Q3.28 rad by CORDIC vectoring (``<p>_atan2``); inputs any common scale.

    Inputs are normalised so the larger magnitude lies in [2^28, 2^29) before 30
    iterations in 64-bit arithmetic; ``atan2(0, 0) = 0``.
    """
    if x == 0 and y == 0:
        return 0
    z = 0
    if x < 0:  # rotate by ±π into the right half-plane
        z = PI_Q28 if y >= 0 else -PI_Q28
        x, y = -x, -y
    m = max(abs(x), abs(y))
    while m < (1 << 28):
        x, y, m = x << 1, y << 1, m << 1
    while m >= (1 << 29):
        x, y, m = x >> 1, y >> 1, m >> 1
    for i in range(CORDIC_N):
        if y > 0:
            x, y, z = x + (y >> i), y - (x >> i), z + CORDIC_ATAN_Q28[i]
        else:
            x, y, z = x - (y >> i), y + (x >> i), z - CORDIC_ATAN_Q28[i]
    if z > PI_Q28:
        z -= 2 * PI_Q28
    elif z < -PI_Q28:
        z += 2 * PI_Q28
    return z
