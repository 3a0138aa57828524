"""What a campaign varies: factors, their distributions, and one sample applied to a rig and a scenario.

A factor names what it varies:

* a number of the rig spec, by its dotted key (``inertia.Ixx``, ``rotor.time_constant``,
  ``sensors.gyro.bias[0]``, ``friction.viscous[1]``): the plant's truth, while the controller
  stays designed for the nominal rig;
* ``design.<key>`` (``design.control.roll.Rd``), ``design.Rd`` (every channel's Rd) or
  ``design.Q_scale`` (every channel's Q times the sample): the controller, redesigned per sample;
* a scenario quantity of :data:`SCENARIO_FACTORS`.

Each is drawn from ``uniform(low, high)``, ``normal(mean, std)`` or ``lognormal(median, sigma)``;
``relative = true`` (``*`` inline) multiplies the nominal value by the draw instead. Written in a
TOML table::

    [vary]
    "inertia.Ixx" = { dist = "uniform", low = 0.8, high = 1.2, relative = true }
    "rotor.time_constant" = { dist = "uniform", low = 0.03, high = 0.08 }

or inline: ``inertia.Ixx=*uniform(0.8,1.2)``, ``disturbance.magnitude=uniform(0,0.2)``.

Sample ``i`` of a campaign seeded ``s`` is drawn from ``SeedSequence([s, i])`` alone, so it is
the same whatever the order, the worker or the number of samples around it.
"""

import copy
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.errors import LqigdgError, SpecError
from codegen.spec import CHANNELS, parse_spec
from codegen.tomlfile import read_toml

__all__ = ["SCENARIO_FACTORS", "Factor", "VaryError", "apply_to_spec", "draw", "parse_vary"]

#: scenario quantities a campaign may vary: name -> (unit, meaning, lowest allowed, highest allowed)
SCENARIO_FACTORS = {
    "disturbance.magnitude": ("N·m", "norm of the disturbance torque in the roll-pitch plane", 0.0, math.inf),
    "disturbance.direction": ("deg", "its direction: 0 pushes roll only, 90 pitch only", -math.inf, math.inf),
    "disturbance.onset": ("s", "when it starts", 0.0, math.inf),
    "disturbance.duration": ("s", "how long it lasts", 0.0, math.inf),
    "added_mass.roll": ("kg", "added on the roll axis, split at ±d_cg on y (inertia, no net torque)", 0.0, math.inf),
    "added_mass.pitch": ("kg", "added on the pitch axis, split at ±d_cg on x", 0.0, math.inf),
    "initial.roll": ("deg", "initial roll", -90.0, 90.0),
    "initial.pitch": ("deg", "initial pitch", -90.0, 90.0),
    "initial.yaw": ("deg", "initial yaw", -180.0, 180.0),
}
DESIGN_GROUPS = {"design.Rd": "every channel's Rd", "design.Q_scale": "every channel's Q, multiplied"}
DISTS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("median", "sigma")}
NORMAL_REACH = 5.0  #: a normal draw is checked for physical sense this many σ from its mean


class VaryError(LqigdgError):
    """An uncertainty spec that names an unknown quantity or an impossible distribution."""


@dataclass(frozen=True)
class Factor:
    """One varied quantity and its distribution."""

    name: str
    dist: str
    a: float  #: low, mean or median
    b: float  #: high, std or sigma
    relative: bool = False

    def describe(self):
        rel = "nominal × " if self.relative else ""
        return f"{self.name} = {rel}{self.dist}({self.a:g}, {self.b:g})"

    def reach(self):
        """The extremes a draw can take (for lognormal and normal, ``NORMAL_REACH`` σ)."""
        if self.dist == "uniform":
            return self.a, self.b
        if self.dist == "normal":
            return self.a - NORMAL_REACH * self.b, self.a + NORMAL_REACH * self.b
        return self.a * math.exp(-NORMAL_REACH * self.b), self.a * math.exp(NORMAL_REACH * self.b)

    def sample(self, rng):
        if self.dist == "uniform":
            return float(rng.uniform(self.a, self.b))
        if self.dist == "normal":
            return float(rng.normal(self.a, self.b))
        return float(self.a * math.exp(rng.normal(0.0, self.b)))


_INLINE = re.compile(
    r"^\s*([A-Za-z_][\w.\[\]]*)\s*=\s*(\*?)\s*(uniform|normal|lognormal)\s*\(([^,()]+),([^,()]+)\)\s*$"
)


def parse_vary(items, config_data, config_path):
    """Factors from ``items``: paths of TOML files with a ``[vary]`` table, or inline ``NAME=DIST(a,b)``.

    Every factor is checked against the nominal rig before anything flies: its name must exist,
    and its distribution's extremes must give a valid spec (or scenario).

    Raises
    ------
    VaryError
        Naming the factor and what is wrong with it.
    """
    factors = {}
    for item in items:
        for f in _factors_of(item):
            if f.name in factors:
                raise VaryError(f"--vary: {f.name} is given twice")
            factors[f.name] = f
    for f in factors.values():
        _check(f, config_data, config_path)
    return tuple(factors.values())


def _factors_of(item):
    m = _INLINE.match(item)
    if m:
        name, star, dist, a, b = m.groups()
        try:
            return [
                _factor(
                    name, {"dist": dist, DISTS[dist][0]: float(a), DISTS[dist][1]: float(b), "relative": star == "*"}
                )
            ]
        except ValueError:
            raise VaryError(f"--vary {item!r}: the parameters of {dist}(…) must be numbers") from None
    p = Path(item)
    if "=" in item and not p.exists():
        raise VaryError(f"--vary {item!r}: not NAME=DIST(a,b) with DIST uniform, normal or lognormal")
    try:
        data = read_toml(p)
    except SpecError as e:
        raise VaryError(f"--vary {item}: {e.reason}") from None
    table = data.get("vary")
    if not isinstance(table, dict) or set(data) != {"vary"}:
        raise VaryError(f"--vary {item}: needs exactly one table, [vary]")
    return [_factor(k, v, item) for k, v in table.items()]


def _factor(name, v, where="--vary"):
    if not isinstance(v, dict):
        raise VaryError(f'{where}: {name}: must be a table like {{ dist = "uniform", low = 0.8, high = 1.2 }}')
    dist = v.get("dist")
    if dist not in DISTS:
        raise VaryError(f"{where}: {name}: dist must be one of {', '.join(DISTS)}, got {dist!r}")
    keys = DISTS[dist]
    unknown = sorted(set(v) - {"dist", "relative", *keys})
    if unknown:
        raise VaryError(f"{where}: {name}: unknown key {unknown[0]!r}; {dist} takes {', '.join(keys)} and relative")
    vals = []
    for k in keys:
        x = v.get(k)
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise VaryError(f"{where}: {name}: {k} must be a finite number, got {x!r}")
        vals.append(float(x))
    a, b = vals
    if dist == "uniform" and not a <= b:
        raise VaryError(f"{where}: {name}: uniform needs low <= high, got ({a:g}, {b:g})")
    if dist != "uniform" and not b >= 0:
        raise VaryError(f"{where}: {name}: {keys[1]} must be >= 0, got {b:g}")
    if dist == "lognormal" and not a > 0:
        raise VaryError(f"{where}: {name}: lognormal needs median > 0, got {a:g}")
    rel = v.get("relative", False)
    if not isinstance(rel, bool):
        raise VaryError(f"{where}: {name}: relative must be true or false, got {rel!r}")
    return Factor(name, dist, a, b, rel)


# ---- where a factor acts ----------------------------------------------------------------------
_KEY = re.compile(r"^([A-Za-z_]\w*)(?:\[(\d+)\])?$")


def _locate(data, dotted):
    """``(container, key)`` of the number at ``dotted`` in the TOML data, or None."""
    parts = dotted.split(".")
    node = data
    for i, part in enumerate(parts):
        m = _KEY.match(part)
        if m is None or not isinstance(node, dict) or m.group(1) not in node:
            return None
        key, idx = m.group(1), m.group(2)
        if i < len(parts) - 1:
            if idx is not None:
                return None
            node = node[key]
            continue
        if idx is None:
            v = node[key]
            ok = isinstance(v, int | float) and not isinstance(v, bool)
            return (node, key) if ok else None
        arr = node[key]
        if not isinstance(arr, list) or int(idx) >= len(arr) or isinstance(arr[int(idx)], bool | list):
            return None
        return arr, int(idx)
    return None


def nominal(name, data):
    """The nominal value of ``name`` (None where the scenario supplies it)."""
    if name in SCENARIO_FACTORS:
        return None
    if name == "design.Q_scale":
        return 1.0
    if name == "design.Rd":
        return None
    key = name.removeprefix("design.")
    c, k = _locate(data, key)
    return float(c[k])


def _check(f, data, path):
    if f.name in SCENARIO_FACTORS:
        unit, _, lo, hi = SCENARIO_FACTORS[f.name]
        if f.relative:
            raise VaryError(f"--vary {f.describe()}: a scenario quantity is varied absolutely (drop relative / *)")
        a, b = f.reach()
        if a < lo or b > hi:
            raise VaryError(f"--vary {f.describe()}: reaches {a:g} … {b:g} {unit}, outside [{lo:g}, {hi:g}]")
        return
    if f.name in DESIGN_GROUPS:
        if f.name == "design.Rd" and f.relative:
            raise VaryError(f"--vary {f.describe()}: design.Rd is absolute; use design.control.<ch>.Rd relatively")
    elif _locate(data, f.name.removeprefix("design.")) is None:
        allowed = ", ".join([*SCENARIO_FACTORS, *DESIGN_GROUPS])
        raise VaryError(
            f"--vary: unknown parameter {f.name!r}: not a number of {path} (a dotted key such as "
            f"inertia.Ixx or sensors.gyro.bias[0], design.<key>) nor one of {allowed}"
        )
    for end in f.reach():  # each extreme alone, the rest nominal: the spec's own checks decide
        try:
            apply_to_spec(data, {f.name: _value(f, end, data)}, path, design=f.name.startswith("design."))
        except SpecError as e:
            raise VaryError(f"--vary {f.describe()}: reaches {end:g}, which the rig spec refuses: {e}") from None


def _value(f, draw_value, data):
    return draw_value * nominal(f.name, data) if f.relative else draw_value


def draw(factors, seed, index, data):
    """Sample ``index``: ``{factor name: value}`` (relative factors already multiplied out)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    return {f.name: _value(f, f.sample(rng), data) for f in factors}


def apply_to_spec(data, values, path, *, design):
    """The rig spec with ``values`` set: the design's (``design.*`` keys) or the plant's (the others).

    Raises :class:`~codegen.errors.SpecError` if the result is not a valid rig.
    """
    d = copy.deepcopy(data)
    for name, v in values.items():
        if name in SCENARIO_FACTORS or name.startswith("design.") != design:
            continue
        if name == "design.Rd":
            for ch in CHANNELS:
                d["control"][ch]["Rd"] = v
        elif name == "design.Q_scale":
            for ch in CHANNELS:
                w = d["control"][ch]
                k = "Q" if "Q" in w else "Q_paper"
                w[k] = (np.asarray(w[k], dtype=float) * v).tolist()
        else:
            c, k = _locate(d, name.removeprefix("design."))
            c[k] = v
    return parse_spec(d, path)
