"""Rig spec: one TOML file, validated on load into frozen, typed objects.

Every key is declared here. A missing key, a key of the wrong shape, a physically
impossible value or an unknown key (a typo) raises :class:`~codegen.errors.SpecError`
naming the file, the dotted key and the reason. Nothing that changes the design is
defaulted silently: the only optional keys are those that switch a feature on.

Units (also stated in ``docs/spec.md`` and in the shipped configs):
inertias kg·m², b N·s²/rad², d N·m·s²/rad², d_cg m, rotor speeds rpm in the file
(rad/s in the objects), time constants and Ts s, gyro rad/s, accelerometer m/s²,
magnetometer µT, noise densities per √Hz.
"""

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .errors import SpecError
from .tomlfile import read_toml

__all__ = [
    "CHANNELS",
    "RHO_NAMES",
    "AccelSpec",
    "ChannelWeights",
    "CodegenSpec",
    "ControlSpec",
    "EstimatorSpec",
    "FrictionSpec",
    "GyroSpec",
    "InertiaSpec",
    "MagSpec",
    "RigSpec",
    "RotorSpec",
    "SensorSpec",
    "YawEncoderSpec",
    "load_spec",
    "parse_spec",
]

CHANNELS = ("roll", "pitch", "yaw")
RHO_NAMES = ("alpha1", "alpha2", "alpha3", "beta1", "beta2", "beta3", "gamma1", "gamma2")
RPM = 2.0 * math.pi / 60.0


def _frozen(a):
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _numeric_nest(v):
    """True for a list (of lists) of numbers: no booleans, strings or tables."""
    if isinstance(v, list):
        return all(_numeric_nest(x) for x in v)
    return isinstance(v, int | float) and not isinstance(v, bool)


class _Table:
    """A TOML table being read: tracks consumed keys so unknown ones are reported."""

    def __init__(self, path, data, prefix):
        self.path = path
        self.prefix = prefix
        if not isinstance(data, dict):
            raise SpecError(path, prefix or "<root>", "must be a table")
        self.data = data
        self.used = set()

    def key(self, k):
        return f"{self.prefix}.{k}" if self.prefix else k

    def fail(self, k, reason):
        raise SpecError(self.path, self.key(k), reason)

    def has(self, k):
        return k in self.data

    def raw(self, k):
        if k not in self.data:
            self.fail(k, "missing key")
        self.used.add(k)
        return self.data[k]

    def number(self, k, *, positive=False, nonneg=False):
        v = self.raw(k)
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(k, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(k, f"must be finite, got {v}")
        if positive and not v > 0:
            self.fail(k, f"must be > 0, got {v}")
        if nonneg and v < 0:
            self.fail(k, f"must be >= 0, got {v}")
        return v

    def string(self, k, choices):
        v = self.raw(k)
        if v not in choices:
            self.fail(k, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def array(self, k, shape):
        v = self.raw(k)
        if not _numeric_nest(v):
            self.fail(k, f"must be a numeric array of shape {shape}, got {v!r}")
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):
            self.fail(k, f"must be a numeric array of shape {shape}, got {v!r}")
        if a.shape != tuple(shape):
            self.fail(k, f"wrong shape: expected {tuple(shape)}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            self.fail(k, "must contain only finite numbers")
        return _frozen(a)

    def sub(self, k):
        return _Table(self.path, self.raw(k), self.key(k))

    def done(self):
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(unknown[0], "unknown key (typo?); allowed here: " + ", ".join(sorted(self.used)))


@dataclass(frozen=True)
class InertiaSpec:
    """Principal moments of inertia of the airframe and one rotor, kg·m²."""

    Ixx: float
    Iyy: float
    Izz: float
    Irotor: float


@dataclass(frozen=True)
class RotorSpec:
    """Rotor constants of eqs (8)-(14); speeds in rad/s."""

    b: float  #: thrust coefficient, N·s²/rad²
    d: float  #: drag (yaw-moment) coefficient, N·m·s²/rad²
    d_cg: float  #: rotor distance from the pivot, m
    omega_mean: float  #: nominal rotor speed Ω_mean, rad/s
    omega_min: float  #: lowest commandable speed (idle), rad/s
    omega_max: float  #: highest commandable speed, rad/s
    time_constant: float  #: first-order motor time constant, s


@dataclass(frozen=True)
class GyroSpec:
    """Rate gyro: white noise, bias, bias random walk, range and resolution."""

    noise_density: float  #: rad/s/√Hz
    bias_random_walk: float  #: rad/s²/√Hz  (rate of change of bias)
    bias: np.ndarray = field(repr=False)  #: true bias used by the simulator, rad/s
    range: float = 0.0  #: full-scale, rad/s
    resolution: float = 0.0  #: one LSB, rad/s


@dataclass(frozen=True)
class AccelSpec:
    """Accelerometer (specific force)."""

    noise_density: float  #: m/s²/√Hz
    bias: np.ndarray = field(repr=False)  #: m/s²
    range: float = 0.0  #: full-scale, m/s²
    resolution: float = 0.0  #: one LSB, m/s²


@dataclass(frozen=True)
class MagSpec:
    """Three-axis magnetometer."""

    noise_density: float  #: µT/√Hz
    field_ned: np.ndarray = field(repr=False)  #: local field in NED, µT
    bias: np.ndarray = field(repr=False)  #: hard-iron offset seen by the simulator, µT
    range: float = 0.0  #: full-scale, µT
    resolution: float = 0.0  #: one LSB, µT


@dataclass(frozen=True)
class YawEncoderSpec:
    """Optional yaw encoder on the stand's vertical axis."""

    resolution: float  #: one count, rad
    noise: float  #: standard deviation, rad


@dataclass(frozen=True)
class SensorSpec:
    """All sensors of the rig; ``yaw_encoder`` is ``None`` when the stand has none."""

    gyro: GyroSpec
    accel: AccelSpec
    mag: MagSpec
    yaw_encoder: YawEncoderSpec | None
    gravity: float  #: local gravity, m/s²
    #: the IMU's mounting rotation on the airframe (roll, pitch, yaw), rad: simulator truth
    misalignment: np.ndarray = field(default_factory=lambda: _frozen([0.0, 0.0, 0.0]), repr=False)


@dataclass(frozen=True)
class FrictionSpec:
    """Bearing friction of the stand per body axis (roll, pitch, yaw): simulator truth.

    The paper's model has none, and the design ignores it; all zero when the file has no
    ``[friction]``.
    """

    viscous: np.ndarray = field(default_factory=lambda: _frozen([0.0, 0.0, 0.0]))  #: N·m·s/rad
    coulomb: np.ndarray = field(default_factory=lambda: _frozen([0.0, 0.0, 0.0]))  #: N·m
    coulomb_width: float = 0.01  #: rad/s over which the Coulomb term's sign is smoothed (tanh)


@dataclass(frozen=True)
class ChannelWeights:
    """Weights of one channel's game (eq 38).

    ``Q`` is the state weight as written in the file: over the paper's four states
    ``[rate, angle, ∫rate, ∫angle]`` when ``q_layout == "paper"`` (key ``Q_paper``), or
    over ``[rate, angle, ∫(angle - ref)]`` when ``q_layout == "integral_error"`` (key ``Q``).
    """

    Q: np.ndarray = field(repr=False)
    q_layout: str
    R: float
    Rd: float


@dataclass(frozen=True)
class ControlSpec:
    """Sample period, augmentation, discretisation and per-channel weights."""

    Ts: float  #: control period, s
    augmentation: str  #: "integral_error" (well posed) or "paper" (eq 34, literal)
    discretization: str  #: "zoh_exact" (Van Loan) or "euler" (Ts scaling, approximate)
    weights: MappingProxyType  #: channel name -> ChannelWeights (read-only)


@dataclass(frozen=True)
class EstimatorSpec:
    """EKF options."""

    kind: str  #: "ekf" (full covariance) or "steady_state" (constant gain)
    heading: str  #: "magnetometer" or "yaw_encoder"
    rate_process_noise: float  #: unmodelled angular acceleration, rad/s²/√Hz
    initial_std_angle: float  #: rad
    initial_std_rate: float  #: rad/s
    initial_std_bias: float  #: rad/s
    innovation_gate: float  #: reject a scalar measurement whose |innovation| exceeds this many σ
    #: steady_state only: the slowest time constant of the constant-gain filter, s (its gyro-bias
    #: process noise is raised until it learns the bias that fast)
    bias_time_constant: float = 2.0


@dataclass(frozen=True)
class CodegenSpec:
    """Options of the generated C (``[codegen]``)."""

    prefix: str  #: C identifier prefix of every symbol and macro
    margin: float  #: each declared range is multiplied by this before a Q format is chosen
    tilt_limit: float  #: |roll|, |pitch| the stand allows, rad; the kinematics clamp θ here


@dataclass(frozen=True)
class RigSpec:
    """A validated rig spec. ``rho`` is ``None`` when the file gives none."""

    path: str
    name: str
    model_form: str  #: "inertia" (eqs 15-17) or "identified" (rho form, eqs 21-23)
    inertia: InertiaSpec
    rotor: RotorSpec
    rho: MappingProxyType | None  #: ρ of eqs (21)-(23) (read-only), or None
    sensors: SensorSpec
    control: ControlSpec
    estimator: EstimatorSpec
    codegen: CodegenSpec | None  #: ``None`` when the file has no [codegen] (design only)
    hash: str  #: sha256 of the canonical JSON of the file's contents
    friction: FrictionSpec = field(default_factory=FrictionSpec)  #: the stand's bearings (simulator truth)

    def weights(self, channel):
        """Return the :class:`ChannelWeights` of ``channel``."""
        return self.control.weights[channel]


def _check_psd(t, k, Q):
    if not np.allclose(Q, Q.T, rtol=0, atol=1e-12 * max(1.0, np.abs(Q).max())):
        t.fail(k, "must be symmetric")
    lam = np.linalg.eigvalsh(Q)
    if lam.min() < -1e-12 * max(1.0, np.abs(lam).max()):
        t.fail(k, f"must be positive semidefinite; smallest eigenvalue {lam.min():.6g}")


def _weights(t, augmentation):
    if t.has("Q") == t.has("Q_paper"):
        t.fail("Q", "give exactly one of Q (over [rate, angle, ∫err]) or Q_paper (eq 38's four)")
    k, n, layout = ("Q", 3, "integral_error") if t.has("Q") else ("Q_paper", 4, "paper")
    if augmentation == "paper" and layout != "paper":
        t.fail("Q", "augmentation = 'paper' needs Q_paper over [rate, angle, ∫rate, ∫angle]")
    v = t.raw(k)
    if not isinstance(v, list) or not v:
        t.fail(k, f"must be a list of {n} numbers (the diagonal) or {n} rows of {n}, got {type(v).__name__} {v!r}")
    shape = (n, n) if isinstance(v[0], list) else (n,)
    Q = t.array(k, shape)
    Q = _frozen(np.diag(Q)) if Q.ndim == 1 else Q
    _check_psd(t, k, Q)
    w = ChannelWeights(Q=Q, q_layout=layout, R=t.number("R", positive=True), Rd=t.number("Rd", positive=True))
    t.done()
    return w


def _inertia(t):
    vals = {k: t.number(k, positive=True) for k in ("Ixx", "Iyy", "Izz", "Irotor")}
    t.done()
    ixx, iyy, izz = vals["Ixx"], vals["Iyy"], vals["Izz"]
    for a, b, c, name in ((ixx, iyy, izz, "Izz"), (iyy, izz, ixx, "Ixx"), (izz, ixx, iyy, "Iyy")):
        if a + b < c:
            t.fail(name, f"violates the triangle inequality of a rigid body ({a}+{b} < {c})")
    return InertiaSpec(**vals)


def _rotor(t):
    b, d, dcg = (t.number(k, positive=True) for k in ("b", "d", "d_cg"))
    wmean, wmin, wmax = (t.number(k, positive=True) * RPM for k in ("omega_mean_rpm", "omega_min_rpm", "omega_max_rpm"))
    tau = t.number("time_constant", positive=True)
    t.done()
    if wmin >= wmax:
        t.fail("omega_min_rpm", f"must be < omega_max_rpm ({wmin / RPM:g} >= {wmax / RPM:g})")
    if not wmin < wmean < wmax:
        t.fail("omega_mean_rpm", "must lie strictly between omega_min_rpm and omega_max_rpm")
    return RotorSpec(b, d, dcg, wmean, wmin, wmax, tau)


def _sensors(t):
    g = t.sub("gyro")
    gyro = GyroSpec(
        noise_density=g.number("noise_density", positive=True),
        bias_random_walk=g.number("bias_random_walk", nonneg=True),
        bias=g.array("bias", (3,)),
        range=g.number("range", positive=True),
        resolution=g.number("resolution", positive=True),
    )
    g.done()
    a = t.sub("accel")
    accel = AccelSpec(
        noise_density=a.number("noise_density", positive=True),
        bias=a.array("bias", (3,)),
        range=a.number("range", positive=True),
        resolution=a.number("resolution", positive=True),
    )
    a.done()
    m = t.sub("mag")
    mag = MagSpec(
        noise_density=m.number("noise_density", positive=True),
        field_ned=m.array("field_ned", (3,)),
        bias=m.array("bias", (3,)),
        range=m.number("range", positive=True),
        resolution=m.number("resolution", positive=True),
    )
    m.done()
    if np.hypot(mag.field_ned[0], mag.field_ned[1]) <= 0:
        m.fail("field_ned", "needs a horizontal component, or heading is unobservable")
    enc = None
    if t.has("yaw_encoder"):
        e = t.sub("yaw_encoder")
        enc = YawEncoderSpec(e.number("resolution", positive=True), e.number("noise", nonneg=True))
        e.done()
    gravity = t.number("gravity", positive=True)
    mis = t.array("misalignment", (3,)) if t.has("misalignment") else _frozen([0.0, 0.0, 0.0])
    if np.any(np.abs(mis) > math.pi / 2):
        t.fail("misalignment", f"must be within ±π/2 rad per axis, got {mis.tolist()}")
    t.done()
    return SensorSpec(gyro, accel, mag, enc, gravity, mis)


def _friction(t):
    width = t.number("coulomb_width", positive=True) if t.has("coulomb_width") else FrictionSpec.coulomb_width
    f = FrictionSpec(viscous=t.array("viscous", (3,)), coulomb=t.array("coulomb", (3,)), coulomb_width=width)
    for k in ("viscous", "coulomb"):
        if np.any(getattr(f, k) < 0):
            t.fail(k, f"must be >= 0 per axis, got {getattr(f, k).tolist()}")
    t.done()
    return f


TS_RANGE = (1e-4, 1.0)  #: s: 10 kHz to 1 Hz, the rates a sampled-data design and its searches are posed for


def _control(t):
    Ts = t.number("Ts", positive=True)
    if not TS_RANGE[0] <= Ts <= TS_RANGE[1]:
        t.fail("Ts", f"must lie between {TS_RANGE[0]:g} s and {TS_RANGE[1]:g} s (10 kHz to 1 Hz), got {Ts:g}")
    aug = t.string("augmentation", ("integral_error", "paper"))
    disc = t.string("discretization", ("zoh_exact", "euler"))
    weights = MappingProxyType({ch: _weights(t.sub(ch), aug) for ch in CHANNELS})
    t.done()
    return ControlSpec(Ts, aug, disc, weights)


def _estimator(t, sensors):
    e = EstimatorSpec(
        kind=t.string("kind", ("ekf", "steady_state")),
        heading=t.string("heading", ("magnetometer", "yaw_encoder")),
        rate_process_noise=t.number("rate_process_noise", positive=True),
        initial_std_angle=t.number("initial_std_angle", positive=True),
        initial_std_rate=t.number("initial_std_rate", positive=True),
        initial_std_bias=t.number("initial_std_bias", positive=True),
        innovation_gate=t.number("innovation_gate", positive=True),
        bias_time_constant=t.number("bias_time_constant", positive=True) if t.has("bias_time_constant") else 2.0,
    )
    if e.heading == "yaw_encoder" and sensors.yaw_encoder is None:
        t.fail("heading", "is 'yaw_encoder' but [sensors.yaw_encoder] is not given")
    t.done()
    return e


def _rho(t):
    vals = {k: t.number(k) for k in RHO_NAMES}
    t.done()
    for k in ("alpha3", "beta3", "gamma2"):
        if vals[k] <= 0:
            t.fail(k, f"input effectiveness must be > 0, got {vals[k]}")
    return MappingProxyType(vals)


def _codegen(t):
    prefix = t.raw("prefix")
    if not isinstance(prefix, str) or not prefix.isidentifier() or not prefix.islower():
        t.fail("prefix", f"must be a lower-case C identifier, got {prefix!r}")
    margin = t.number("margin", positive=True)
    if margin < 1.0:
        t.fail("margin", f"must be >= 1 (it widens ranges), got {margin}")
    tilt = t.number("tilt_limit_deg", positive=True)
    if not tilt < 80.0:
        t.fail("tilt_limit_deg", f"must be < 80 (1/cos θ grows without bound), got {tilt}")
    t.done()
    return CodegenSpec(prefix, margin, math.radians(tilt))


def parse_spec(data, path="<string>"):
    """Validate a parsed TOML document and return a :class:`RigSpec`.

    Raises
    ------
    SpecError
        Naming ``path``, the dotted key and the reason.
    """
    root = _Table(path, data, "")
    name = root.raw("name")
    if not isinstance(name, str) or not name.isidentifier():
        root.fail("name", f"must be an identifier-like string, got {name!r}")
    model = root.sub("model")
    form = model.string("form", ("inertia", "identified"))
    model.done()
    inertia = _inertia(root.sub("inertia"))
    rotor = _rotor(root.sub("rotor"))
    rho = _rho(root.sub("rho")) if root.has("rho") else None
    if form == "identified" and rho is None:
        root.fail("rho", "missing key: model.form = 'identified' needs [rho]")
    sensors = _sensors(root.sub("sensors"))
    control = _control(root.sub("control"))
    estimator = _estimator(root.sub("estimator"), sensors)
    cg = _codegen(root.sub("codegen")) if root.has("codegen") else None
    friction = _friction(root.sub("friction")) if root.has("friction") else FrictionSpec()
    root.done()
    digest = hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()
    return RigSpec(str(path), name, form, inertia, rotor, rho, sensors, control, estimator, cg, digest, friction)


def load_spec(path):
    """Read and validate the rig spec at ``path``.

    Raises
    ------
    SpecError
        If the file cannot be read, is not a regular file, exceeds the input budget of
        :mod:`codegen.tomlfile`, is not TOML, or fails validation.
    """
    return parse_spec(read_toml(path), Path(path))
