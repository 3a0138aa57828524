"""In-process lockstep loop: the compiled generated core (ctypes) against the nonlinear plant.

This is the reference loop of the SITL benchmark (same plant, generated controller called
directly, no MAVLink) and ``lqigdg sitl --transport inprocess``.
"""

import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..build.cache import core_library
from ..build.corelib import CORE_LIBRARY, CoreLib, build_generated
from . import kernel
from .plant import Plant

__all__ = ["BuiltCore", "Trace", "build_core", "run"]


@dataclass
class BuiltCore:
    """A generated and compiled core with the scales to convert its integers to SI."""

    lib: CoreLib
    scales: dict  #: SI per unit of the core's state ``X``, moments ``U`` and integrators ``I``
    numeric: str
    controller: str
    directory: Path | None  #: where its sources and library were kept, or None when built in a temporary one

    def scale(self, fmt):
        return self.scales[fmt]

    def ref_in(self, ref):
        """Set-points (rad, an array of any shape) in the core's units: float, or Q3.28 rounded half to even."""
        ref = np.asarray(ref, dtype=float)
        return ref if self.numeric == "float" else np.round(ref * 2**28).astype(np.int64)


def build_core(spec, numeric="fixed", controller="game", directory=None):
    """The core of ``spec`` built as a host shared library, and loaded.

    The build is the firmware cache's (:func:`hil.build.cache.core_library`), made there once.

    Parameters
    ----------
    directory : path, optional
        Where a copy of the generated sources and the library is kept, and loaded from.
        Without it, the library is loaded from the cache; where the cache cannot be made, it
        is built in a temporary directory, removed as soon as the library is loaded (the
        process keeps its mapping).
    """
    cached = core_library(spec, numeric, controller)
    if directory is not None:
        if cached is None:
            build_generated(directory, spec, numeric, controller)
        else:
            shutil.copytree(cached, directory, dirs_exist_ok=True)
        return _load(Path(directory), numeric, controller, Path(directory))
    if cached is not None:
        return _load(cached, numeric, controller, None)
    with tempfile.TemporaryDirectory(prefix=f"lqigdg_{numeric}_{controller}_") as d:
        build_generated(d, spec, numeric, controller)
        return _load(Path(d), numeric, controller, None)


def _load(d, numeric, controller, directory):
    """The library built in ``d`` loaded, with the scales its plan (``d/plan.json``) gives."""
    plan = json.loads((d / "plan.json").read_text())["plan"]
    lib = CoreLib(d / CORE_LIBRARY, plan["prefix"], numeric)
    scales = {k: 1.0 if numeric == "float" else 2.0 ** -plan["formats"][k] for k in ("X", "U", "I")}
    return BuiltCore(lib, scales, numeric, controller, directory)


@dataclass
class Trace:
    """Sampled signals of one run, one row per control period."""

    t: np.ndarray
    truth: np.ndarray  #: [p q r φ θ ψ]
    estimate: np.ndarray  #: [p q r φ θ ψ bx by bz]
    reference: np.ndarray  #: [φ θ ψ]
    rotor: np.ndarray  #: commands normalised 0..1
    u: np.ndarray  #: demanded moments, N·m
    integ: np.ndarray  #: integrator states, rad·s
    disturbance: np.ndarray  #: applied disturbance torque, N·m
    gyro: np.ndarray | None = None  #: measured rates (bias, noise, quantisation), rad/s

    def write_log(self, path):
        """CSV log for ``lqigdg identify``: t, cmd1..cmd4, p, q, r (measured)."""
        rows = ["t,cmd1,cmd2,cmd3,cmd4,p,q,r"]
        for t, c, g in zip(self.t, self.rotor, self.gyro, strict=True):
            rows.append(",".join(f"{v:.9g}" for v in (t, *c, *g)))
        Path(path).write_text("\n".join(rows) + "\n")
        return Path(path)


#: what :func:`hil.sim.kernel.fly` logs per period, in its argument order, and the width of each
LOGGED = {"truth": 6, "rotor": 4, "gyro": 3, "estimate": 9, "u": 3, "integ": 3}


def run(spec, core, duration, reference, plant_opts, x0=(0, 0, 0, 0, 0, 0), on_progress=None):
    """Lockstep: sensors -> core step -> rotor commands -> plant step, for ``duration`` s.

    ``reference(t)`` gives the roll, pitch, yaw set-points in rad. The core is reset first
    and armed throughout (it aligns on the first sample). The loop runs compiled
    (:func:`hil.sim.kernel.fly`), in chunks of 250 periods between progress reports.
    """
    with kernel.interrupts_held():  # its compiled calls: see interrupts_held
        return _run(spec, core, duration, reference, plant_opts, x0, on_progress)


def _run(spec, core, duration, reference, plant_opts, x0, on_progress):
    plant = Plant(spec, plant_opts, x0)
    lib = core.lib
    lib.reset()
    n = round(duration / spec.control.Ts)
    t = kernel.step_times(n, plant.dynamics.h, plant.dynamics.substeps)
    ref = np.array([reference(tk) for tk in t], dtype=float).reshape(n, 3)
    ref_core = core.ref_in(ref)
    log = {k: np.zeros((n, w)) for k, w in LOGGED.items()}
    inp, out = np.zeros(1, np.dtype(lib.Input)), np.zeros(1, np.dtype(lib.Output))
    noise = plant.draw_noise(n)
    heading_mag = spec.estimator.heading == "magnetometer"
    chunk = 250 if on_progress is not None else max(n, 1)
    for k0 in range(0, n, chunk):
        if on_progress is not None:
            on_progress(k0 / n)
        k1 = min(n, k0 + chunk)
        plant.t = kernel.fly(
            lib.step_function,
            lib.state_address,
            inp,
            out,
            plant.y,
            plant.t,
            ref_core[k0:k1],
            noise[k0:k1],
            heading_mag,
            plant.dynamics,
            plant.sensing,
            *(log[k][k0:k1] for k in LOGGED),
        )
    return Trace(
        t=t,
        truth=log["truth"],
        estimate=log["estimate"] * core.scale("X"),
        reference=ref,
        rotor=log["rotor"],
        u=log["u"] * core.scale("U"),
        integ=log["integ"] * core.scale("I"),
        disturbance=plant.disturbances(t),
        gyro=log["gyro"],
    )
