"""MISRA C:2012 on the generated core (cppcheck's addon): no finding outside the deviation record."""

import re
import shutil
from pathlib import Path

import pytest

from hil.build.misra import DEVIATIONS, analyse, covering, main, undeviated

from conftest import VARIANTS

pytestmark = pytest.mark.xdist_group("misra")  # its module fixtures are built once, on one worker

DOCS = Path(__file__).resolve().parents[1] / "docs" / "misra.md"
CORES = [(*v, "fixed") for v in VARIANTS] + [("ekf", "magnetometer", "float"), ("steady_state", "yaw_encoder", "float")]


@pytest.fixture(scope="module")
def findings(built):
    """cppcheck's findings on every variant of the core."""
    return {key: analyse(built(*key)[3] / "core") for key in CORES}


@pytest.mark.parametrize("key", CORES, ids=["-".join(k) for k in CORES])
def test_the_core_has_no_finding_outside_the_deviation_record(findings, key):
    left = undeviated(findings[key])
    assert left == [], "\n".join(map(str, left))


def test_the_check_sees_the_core(findings):
    # the addon ran: the params header's unused macros (a recorded deviation) are reported
    for key, found in findings.items():
        assert any(f.id == "misra-c2012-2.5" and f.file.endswith("_params.h") for f in found), key


def test_every_deviation_is_used_and_recorded(findings):
    used = {covering(f) for found in findings.values() for f in found} - {None}
    assert set(DEVIATIONS) == used, set(DEVIATIONS) - used
    record = DOCS.read_text()
    for d in DEVIATIONS:
        rule = d.finding.removeprefix("misra-c2012-")
        assert re.search(rf"\|\s*{re.escape(rule)}\s*\|", record), f"{d.finding} missing from docs/misra.md"


def test_a_violation_in_the_core_is_reported(built, tmp_path):
    core = tmp_path / "core"
    shutil.copytree(built()[3] / "core", core)
    ekf = next(core.glob("*_ekf.c"))
    bad = "\nint lqg_bad(int a)\n{\n    int b, c;\n    b = a;\n    c = a;\n    return b + c;\n}\n"
    ekf.write_text(ekf.read_text() + bad)
    left = undeviated(analyse(core))
    assert any(f.id == "misra-c2012-12.3" and f.file == ekf.name for f in left), left


def test_a_deviation_covers_only_its_files(built, tmp_path):
    core = tmp_path / "core"
    shutil.copytree(built()[3] / "core", core)
    ctrl = next(core.glob("*_control.c"))
    ctrl.write_text(ctrl.read_text() + "\nint lqg_shift(int a)\n{\n    return a >> 1;\n}\n")
    left = undeviated(analyse(core))
    assert "misra-c2012-10.1" in {f.id for f in left if f.file == ctrl.name}, left


def test_the_command_line_exits_2_on_a_missing_directory(tmp_path, capsys):
    assert main([str(tmp_path / "absent")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0]
