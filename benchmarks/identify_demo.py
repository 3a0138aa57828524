"""Identification on synthetic SITL logs: truth = the paper's identified ρ, start = its nominal ρ.

Run: ``.venv/bin/python benchmarks/identify_demo.py``. Flies the recommended experiment plan
(chirps on each axis, then all three together) in closed loop, writes the CSV logs, runs the
staged identification, and prints each parameter's error against the truth.
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_identify import truth_spec

from codegen.spec import load_spec
from groundstation.profiles import make_profile
from hil.identify import identify, load_csv
from hil.sim.inprocess import build_core, run
from hil.sim.plant import PlantOptions


def main():
    spec = truth_spec()
    core = build_core(spec)
    deg = np.deg2rad
    plans = [make_profile("chirp", axes=a, amplitude_deg=amp, freq=0.3, duration=15)
             for a, amp in (("roll", 15), ("pitch", 15), ("yaw", 30))]  # fmt: skip
    plans.append(lambda t: np.array([deg(15) * np.sin(2 * np.pi * 0.3 * t), deg(15) * np.sin(2 * np.pi * 0.45 * t),
                                     deg(30) * np.sin(2 * np.pi * 0.2 * t)]))  # fmt: skip
    d = Path(tempfile.mkdtemp(prefix="lqigdg_ident_"))
    logs = [load_csv(run(spec, core, 15.0, p, PlantOptions(seed=10 + i)).write_log(d / f"exp{i}.csv"))
            for i, p in enumerate(plans)]  # fmt: skip
    t0 = time.perf_counter()
    res = identify(spec, logs, start=load_spec("configs/paper.toml").rho)
    print(f"identified in {time.perf_counter() - t0:.1f} s from 4 x 15 s logs ({d})")
    for n, v in res["rho"].items():
        true = spec.rho[n]
        print(
            f"  {n:<7} {v: .5g}  truth {true: .5g}  error {100 * (v - true) / true:+6.2f} %  ± {res['stderr'][n]:.2g}"
        )
    for w in res["warnings"]:
        print(f"  warning: {w}")


if __name__ == "__main__":
    main()
