"""In-process lockstep loop: the compiled generated core (ctypes) against the nonlinear plant.

This is the reference loop of the SITL benchmark (same plant, generated controller called
directly, no MAVLink) and ``lqigdg sitl --transport inprocess``.
"""

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.generate import generate_files
from codegen.render import write

from ..build.corelib import CoreLib, build_shared
from .plant import Plant

__all__ = ["BuiltCore", "Trace", "build_core", "run"]


@dataclass
class BuiltCore:
    """A generated and compiled core with the scales to convert its integers to SI."""

    lib: CoreLib
    plan: object
    numeric: str
    controller: str
    directory: Path

    def scale(self, fmt):
        return 1.0 if self.numeric == "float" else 2.0 ** -self.plan.f[fmt]

    def ref_in(self, ref):
        return [float(v) for v in ref] if self.numeric == "float" else [round(v * 2**28) for v in ref]


def build_core(spec, numeric="fixed", controller="game", directory=None):
    """Generate the core of ``spec`` and build it as a host shared library."""
    d = Path(directory or tempfile.mkdtemp(prefix=f"lqigdg_{numeric}_{controller}_"))
    files, plan = generate_files(spec, numeric, controller=controller)
    write(d, files)
    lib = CoreLib(build_shared(d / "core", d / "libcore.so"), plan.prefix, numeric)
    return BuiltCore(lib, plan, numeric, controller, d)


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


def run(spec, core, duration, reference, plant_opts, x0=(0, 0, 0, 0, 0, 0), on_progress=None):
    """Lockstep: sensors -> core step -> rotor commands -> plant step, for ``duration`` s.

    ``reference(t)`` gives the roll, pitch, yaw set-points in rad. The core is reset first
    and armed throughout (it aligns on the first sample).
    """
    plant = Plant(spec, plant_opts, x0)
    lib = core.lib
    lib.reset()
    n = round(duration / spec.control.Ts)
    heading_mag = spec.estimator.heading == "magnetometer"
    sx, su, si = core.scale("X"), core.scale("U"), core.scale("I")
    rows = {k: [] for k in ("t", "truth", "estimate", "reference", "rotor", "u", "integ", "disturbance", "gyro")}
    for k in range(n):
        if on_progress is not None and k % 250 == 0:
            on_progress(k / n)
        t = plant.t
        gy, ac, mg, enc = plant.sensors()
        ref = reference(t)
        out = lib.step(gy.tolist(), ac.tolist(), mg.tolist() if heading_mag else [enc], core.ref_in(ref), True)
        # rotor commands cross the simulator link as float32 in MAVLink; quantise the same way here
        cmd = (np.array(out["cmd"], dtype=np.float32) / np.float32(65535.0)).astype(float)
        rows["t"].append(t)
        rows["gyro"].append(np.asarray(gy, dtype=float) * spec.sensors.gyro.resolution)
        rows["truth"].append(plant.x.copy())
        rows["estimate"].append(np.array(out["x"]) * sx)
        rows["reference"].append(np.asarray(ref, dtype=float))
        rows["rotor"].append(cmd)
        rows["u"].append(np.array(out["u"]) * su)
        rows["integ"].append(np.array(out["integ"]) * si)
        rows["disturbance"].append(plant.disturbance(t))
        plant.step(cmd)
    return Trace(**{k: np.array(v) for k, v in rows.items()})
