"""The fixed-point plan: Q formats, integer constants, shifts and tables of one rig's core, with
the interval-analysis bounds that prove each product and sum fits its word.

Notation: ``Qi.f`` has i integer bits and f fractional bits in an int32 (i + f = 31); "frac"
below is f. Every name is one of :mod:`codegen.fixedpoint.keys`.
"""

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import LqigdgError
from . import keys
from .kernels import q

__all__ = [
    "Const",
    "FixedPlan",
    "KeyTable",
    "MeasurementGroup",
    "QuantizationError",
    "const_frac",
    "frac_for",
    "qname",
]


class QuantizationError(LqigdgError):
    """A range or resolution cannot be represented in 32-bit words, or a name is not declared."""


def qname(frac):
    """The name of the 32-bit format with ``frac`` fractional bits: ``Q1.30`` for 30."""
    return f"Q{31 - frac}.{frac}"


def frac_for(bound, margin=1.0):
    """Fractional bits so that ``bound * margin`` fits an int32 with a bit to spare."""
    b = float(bound) * margin
    if not (b > 0 and math.isfinite(b)):
        raise QuantizationError(f"cannot choose a Q format for the range {bound!r}")
    return 30 - math.floor(math.log2(b))


def const_frac(value):
    """Fractional bits giving a non-zero constant ``|c|·2^f`` in ``[2^30, 2^31)``."""
    return 30 - math.floor(math.log2(abs(value))) if value != 0 else 30


@dataclass
class Const:
    """An integer constant with its format and rounding error."""

    value: int
    frac: int
    real: float

    @property
    def error(self):
        return abs(self.value / 2.0**self.frac - self.real)


@dataclass
class MeasurementGroup:
    """One measurement group of the update: its size, range and Jacobian-row bounds, then the
    formats the plan chose for it (fractional bits; None until :mod:`~codegen.fixedpoint.quantize`
    sets them)."""

    name: str  #: one of :data:`codegen.fixedpoint.keys.GROUPS`
    n: int  #: measurements
    scalars: int  #: of which the full filter fuses this many
    z_range: float  #: the measurement's range, in its unit
    h_max: float  #: largest entry of a scaled Jacobian row
    h_l1: float  #: largest 1-norm of a scaled Jacobian row
    r: float  #: measurement variance
    fm: int | None = None  #: frac bits of the measurement
    fh: int | None = None  #: of a scaled Jacobian row
    fv: int | None = None  #: of v = P h
    fs: int | None = None  #: of s = hᵀ v + r
    fk: int | None = None  #: of k = v / s

    @property
    def keys(self):
        """The group's plan names (:class:`codegen.fixedpoint.keys.GroupKeys`)."""
        return keys.GROUP_KEYS[self.name]


class KeyTable(dict):
    """A dict of the plan that takes and gives only the declared names of one kind."""

    def __init__(self, kind, items=()):
        self.kind = kind
        self.names = keys.declared(kind)
        super().__init__()
        for k, v in dict(items).items():
            self[k] = v

    def _check(self, name):
        if name not in self.names:
            raise QuantizationError(
                f"fixed-point plan: {name!r} is not a declared {self.kind} (codegen/fixedpoint/keys.py)"
            )

    def __setitem__(self, name, value):
        self._check(name)
        super().__setitem__(name, value)

    def __missing__(self, name):
        self._check(name)
        raise QuantizationError(f"fixed-point plan: the {self.kind} {name!r} is not part of this rig's plan")


@dataclass
class FixedPlan:
    """Formats (frac bits), constants, shifts and bounds of one rig's fixed-point core."""

    prefix: str
    heading: str  #: "magnetometer" or "yaw_encoder"
    ekf_kind: str  #: "ekf" or "steady_state"
    f: KeyTable = field(default_factory=lambda: KeyTable("format"))  #: signal name -> frac bits
    c: KeyTable = field(default_factory=lambda: KeyTable("constant"))  #: constant name -> Const
    arrays: KeyTable = field(default_factory=lambda: KeyTable("table"))  #: name -> list of Const
    sh: KeyTable = field(default_factory=lambda: KeyTable("shift"))  #: shift name -> int (negative = left shift)
    bounds: list = field(default_factory=list)  #: interval-analysis rows
    groups: list = field(default_factory=list)  #: the :class:`MeasurementGroup` list, in update order
    controller: str = "game"  #: "game" (LQ differential game) or "lqr" (baseline)
    #: per dynamic state, the states its process-Jacobian row touches (codegen.estimator.structure)
    jacobian_nz: list = field(default_factory=list)
    #: per scalar measurement in update order, the states its Jacobian row touches
    h_nz: list = field(default_factory=list)
    #: shift name -> the proof that its product by a constant never saturates (see :meth:`shift`)
    unsaturated: dict = field(default_factory=dict)
    #: shift name -> the proof that a sum of products by constants, at that shift, never saturates
    unsaturated_sums: dict = field(default_factory=dict)

    # -- building ---------------------------------------------------------------------
    def const(self, name, value, frac=None):
        frac = const_frac(value) if frac is None else frac
        v = q(value, frac)
        if not -(2**31) <= v < 2**31:
            raise QuantizationError(f"constant {name} = {value:g} does not fit Q.{frac}")
        self.c[name] = Const(v, frac, float(value))
        return self.c[name]

    def array(self, name, values, frac):
        out = []
        for x in np.ravel(values):
            v = q(float(x), frac)
            if not -(2**31) <= v < 2**31:
                raise QuantizationError(f"{name} entry {x:g} does not fit Q.{frac}")
            out.append(Const(v, frac, float(x)))
        self.arrays[name] = out
        return out

    def bound(self, name, worst, capacity_bits, note):
        """Record that ``|name| <= worst`` (raw integer units) fits ``2^capacity_bits``."""
        spare = capacity_bits - math.log2(max(worst, 1.0))
        self.bounds.append(
            {
                "name": name,
                "worst_raw": float(worst),
                "capacity_bits": capacity_bits,
                "spare_bits": float(spare),
                "note": note,
            }
        )
        if spare < 0:
            raise QuantizationError(
                f"{name} can reach {worst:.4g} (2^{math.log2(worst):.2f}) but holds only 2^{capacity_bits}: {note}"
            )

    def mac_bound(self, name, n, fa, ba, fb, bb, note):
        """Bound an ``n``-term sum of products of ``|a| <= ba`` (Q.fa) and ``|b| <= bb`` (Q.fb) in int64."""
        self.bound(name, n * ba * 2.0**fa * bb * 2.0**fb, 63, note)

    def signal(self, name, bound, margin):
        self.f[name] = frac_for(bound, margin)
        return self.f[name]

    def shift(self, name, value, by=None, operand_bits=31):
        """Declare a shift; ``by``: the constant (:class:`Const`, or the table of them) it scales.

        For a product ``round(a c 2^-n)`` of an operand ``|a| <= 2^operand_bits`` (31: any int32;
        15: an int16 sensor count) by a constant ``c``, the result's magnitude is at most
        ``2^operand_bits |c| 2^-n + 1/2``. When that is below ``2^31 - 1`` the product cannot
        saturate, whatever the operand: the proof is recorded in :attr:`unsaturated` and the
        generated C skips the saturation there (``<p>_mul_c``).
        """
        if not -62 <= value <= 62:
            raise QuantizationError(f"shift {name} = {value} is out of range")
        self.sh[name] = int(value)
        if by is not None and value >= 0:
            c = max(abs(k.value) for k in (by if isinstance(by, list) else [by]))
            worst = 2.0**operand_bits * c / 2.0**value + 0.5
            if worst <= 2**31 - 1:
                self.unsaturated[name] = {
                    "constant": c,
                    "shift": int(value),
                    "operand_bits": operand_bits,
                    "worst": worst,
                    "capacity": 2**31 - 1,
                }
        return value

    def sum_by_constants(self, name, constants, operand_bits=31):
        """Record, where it holds, that ``round(Σ a_t c_t 2^-n)`` cannot saturate.

        ``n`` is shift ``name``, each ``c_t`` a :class:`Const` and each operand ``|a_t| <= 2^operand_bits``
        (31: any int32). The sum's magnitude is at most ``2^operand_bits Σ|c_t|``, so the rounded result's
        is at most ``2^operand_bits Σ|c_t| 2^-n + 1/2``; at or below ``2^31 - 1`` the generated C skips the
        saturation. Returns whether the proof holds.
        """
        n = self.sh[name]
        total = sum(abs(c.value) for c in constants)
        worst = 2.0**operand_bits * total / 2.0**n + 0.5
        holds = n >= 0 and worst <= 2**31 - 1
        if holds:
            self.unsaturated_sums[name] = {
                "constants": [c.value for c in constants],
                "shift": n,
                "operand_bits": operand_bits,
                "worst": worst,
                "capacity": 2**31 - 1,
            }
        return holds

    def rng(self, name):
        """Largest real magnitude the format of signal ``name`` holds."""
        return 2.0 ** (31 - self.f[name])

    def group_starts(self, count="n"):
        """Each measurement group with the index of its first measurement (``count="n"``) or of the
        first scalar the full filter fuses of it (``count="scalars"``), in update order."""
        first = 0
        for g in self.groups:
            yield g, first
            first += getattr(g, count)

    def e_nz(self):
        """The row-major indices ``6 i + j`` of the process Jacobian's (and E's) non-zeros."""
        return [6 * i + j for i, row in enumerate(self.jacobian_nz) for j in row]

    def scalar_starts(self):
        """:meth:`group_starts` by the scalars the full filter fuses."""
        return self.group_starts("scalars")

    def innovations(self):
        """The update's innovations: each group with the index of its first, and their number.
        The full filter forms one a scalar it fuses; the steady-state filter, whose gains gate
        the raw axes, one a measurement."""
        count = "scalars" if self.ekf_kind == "ekf" else "n"
        return list(self.group_starts(count)), sum(getattr(g, count) for g in self.groups)

    def as_dict(self):
        """Plain data (formats, constants, shifts, bounds) for JSON and templates."""
        return {
            "prefix": self.prefix,
            "heading": self.heading,
            "ekf_kind": self.ekf_kind,
            "formats": dict(self.f),
            "constants": {k: {"value": c.value, "frac": c.frac, "real": c.real} for k, c in self.c.items()},
            "arrays": {
                k: [{"value": c.value, "frac": c.frac, "real": c.real} for c in v] for k, v in self.arrays.items()
            },
            "shifts": dict(self.sh),
            "bounds": list(self.bounds),
            "groups": [asdict(g) for g in self.groups],
            "jacobian_nz": [list(r) for r in self.jacobian_nz],
            "h_nz": [list(r) for r in self.h_nz],
            "unsaturated": {k: dict(v) for k, v in self.unsaturated.items()},
            "unsaturated_sums": {k: dict(v) for k, v in self.unsaturated_sums.items()},
        }
