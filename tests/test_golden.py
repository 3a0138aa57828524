"""Golden C for the shipped configs: unified diff against tests/golden, then compiled and run.

Update after an intended change with ``LQIGDG_UPDATE_GOLDEN=1 make test`` and review the diff.
"""

import difflib
import os
from pathlib import Path

import numpy as np
import pytest
from simdata import sensor_run

from codegen.design import design
from codegen.estimator import design_ekf
from codegen.fixedpoint.bitexact import FixedCore
from codegen.fixedpoint.reference_core import ReferenceCore
from codegen.generate import generate_files
from codegen.spec import load_spec
from hil.build.corelib import CoreLib, build_shared

from conftest import CONFIGS

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("LQIGDG_UPDATE_GOLDEN") == "1"
CASES = [("default", "fixed"), ("default", "float"), ("paper_identified_feasible", "fixed")]


def _spec(name, tmp_path):
    if name == "paper_identified_feasible":
        # the identified rig with default's weights (Table 2's pitch weight is infeasible)
        text = (CONFIGS / "paper_identified.toml").read_text()
        default = (CONFIGS / "default.toml").read_text()
        text = text[: text.index("[control]")] + default[default.index("[control]") :]
        text = text.replace('name = "default"', 'name = "paper_identified_feasible"')
        p = tmp_path / "pif.toml"
        p.write_text(text.replace('name = "paper_identified"', 'name = "paper_identified_feasible"'))
        return load_spec(p)
    return load_spec(CONFIGS / f"{name}.toml")


@pytest.mark.parametrize("name, numeric", CASES)
def test_generated_c_matches_golden_and_runs(name, numeric, tmp_path):
    spec = _spec(name, tmp_path)
    files, plan = generate_files(spec, numeric)
    gold = GOLDEN / name / numeric
    sources = {k: v for k, v in files.items() if k.startswith("core/")}
    if UPDATE:
        for rel, text in sources.items():
            (gold / rel).parent.mkdir(parents=True, exist_ok=True)
            (gold / rel).write_text(text)
    diffs = []
    for rel, text in sorted(sources.items()):
        path = gold / rel
        assert path.exists(), f"{path} missing: run with LQIGDG_UPDATE_GOLDEN=1"
        want = path.read_text()
        if want != text:
            diffs.append("".join(difflib.unified_diff(want.splitlines(True), text.splitlines(True), str(path), rel)))
    assert not diffs, "generated C changed:\n" + "\n".join(diffs)[:20000]
    extra = {p.relative_to(gold).as_posix() for p in gold.rglob("*") if p.is_file()} - set(sources)
    assert not extra, f"stale golden files: {extra}"
    # compile the golden files themselves and run them
    lib = CoreLib(build_shared(gold / "core", tmp_path / "golden.so"), plan.prefix, numeric)
    if numeric == "fixed":
        py = FixedCore(plan)
        for k, (_x, gy, ac, hd) in enumerate(sensor_run(spec, 400, seed=11)):
            args = ([int(v) for v in gy], [int(v) for v in ac], [int(v) for v in hd], [0, 2**26, 0], k > 20)
            assert lib.step(*args) == py.step(*args), f"golden C differs from the model at step {k}"
    else:  # the float golden core against the double-precision reference, as the float build is tested
        ref = ReferenceCore(design(spec).require_feasible(), design_ekf(spec))
        worst_deg, worst_cmd = 0.0, 0.0
        for _x, gy, ac, hd in sensor_run(spec, 400, seed=11):
            out = lib.step(list(gy), list(ac), list(hd), [0.0, 0.25, 0.0], True)
            want = ref.step(gy, ac, hd, [0.0, 0.25, 0.0], True)
            worst_deg = max(worst_deg, float(np.abs(np.rad2deg(np.array(out["x"][3:5]) - want["x"][3:5])).max()))
            worst_cmd = max(worst_cmd, float(np.abs(np.array(out["cmd"]) - want["cmd"]).max()))
        assert worst_deg < 1e-3, worst_deg
        assert worst_cmd <= 2.0, worst_cmd  # of 65535: the rounding of the command, not a different law
