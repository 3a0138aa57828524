"""The identification plan flown in closed loop on a rig whose ρ is known: logs for tests and
benchmarks/bench_identify.py."""

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from codegen.spec import parse_spec
from hil.identify import load_csv
from hil.identify.plan import DURATION, PLAN
from hil.sim.inprocess import build_core, run
from hil.sim.plant import PlantOptions

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def truth_spec(*, noise_scale=1.0, gyro_bias=True, tau=None):
    """The default rig with the paper's identified ρ (the truth), its sensor noise scaled, its
    gyro bias kept or zeroed, its rotor time constant replaced."""
    text = (CONFIGS / "paper_identified.toml").read_text()
    d = (CONFIGS / "default.toml").read_text()
    spec = parse_spec(tomllib.loads(text[: text.index("[control]")] + d[d.index("[control]") :]), "truth.toml")
    s = spec.sensors
    gyro = replace(
        s.gyro, noise_density=s.gyro.noise_density * noise_scale, bias=s.gyro.bias if gyro_bias else np.zeros(3)
    )
    accel = replace(s.accel, noise_density=s.accel.noise_density * noise_scale)
    spec = replace(spec, sensors=replace(s, gyro=gyro, accel=accel))
    if tau is not None:
        spec = replace(spec, rotor=replace(spec.rotor, time_constant=tau))
    return spec


def fly_plan(spec, out, seed, *, noise=True, plan=PLAN, duration=DURATION):
    """The plan flown in closed loop with the in-process core; the CSV logs, loaded."""
    core = build_core(spec)
    logs = []
    for i, e in enumerate(plan):
        tr = run(spec, core, duration, e.reference(), PlantOptions(seed=seed + i, noise=noise))
        logs.append(load_csv(tr.write_log(Path(out) / f"exp{e.number}.csv")))
    return logs
