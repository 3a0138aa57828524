"""``lqigdg generate``: files on success, exit 2 and nothing written on every refusal."""

import json
import subprocess
import sys

import pytest

from codegen.design import design
from codegen.estimator import design_ekf
from codegen.fixedpoint import QuantizationError, quantize

from conftest import CONFIGS, modified


def run(*args):
    return subprocess.run([sys.executable, "-m", "codegen.cli", *args], capture_output=True, text=True, timeout=300)


def test_generate_writes_the_core_and_its_plan(tmp_path):
    r = run("generate", str(CONFIGS / "default.toml"), "-o", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in (tmp_path / "out" / "core").iterdir())
    assert names == sorted(
        f"lqg_{n}" for n in ("fixmath.h", "params.h", "ekf.h", "ekf.c", "control.h", "control.c", "core.h", "core.c")
    )
    plan = json.loads((tmp_path / "out" / "plan.json").read_text())["plan"]
    params = (tmp_path / "out" / "core" / "lqg_params.h").read_text()
    # the plan written beside the C is the plan the C was generated from
    assert plan["shifts"] and plan["formats"] and plan["constants"]
    for name, value in plan["shifts"].items():
        assert f"#define LQG_SH_{name} ({value})\n" in params, name
    for name, frac in plan["formats"].items():
        assert f"#define LQG_F_{name} {frac} " in params, name
    for name, c in plan["constants"].items():
        assert f"#define LQG_C_{name} INT32_C({c['value']}) " in params, name


def test_generate_float_and_prefix(tmp_path):
    r = run("generate", str(CONFIGS / "default.toml"), "-o", str(tmp_path), "--numeric", "float", "--prefix", "att")
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "core" / "att_core.h").read_text()
    assert "float build" in text and "att_core_step" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["configs/paper.toml"], "infeasible design: pitch"),
        (["configs/default.toml", "--prefix", "Bad-Name"], "--prefix: must be a lower-case C identifier"),
    ],
)
def test_generate_refuses_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "out"
    r = run("generate", *args, "-o", str(out))
    assert r.returncode == 2 and message in r.stderr
    assert not out.exists()


def test_generate_needs_a_codegen_table(tmp_path):
    text = (CONFIGS / "default.toml").read_text()
    p = tmp_path / "nocg.toml"
    p.write_text(text[: text.index("[codegen]")])
    r = run("generate", str(p), "-o", str(tmp_path / "out"))
    assert r.returncode == 2 and "codegen: missing key" in r.stderr
    assert not (tmp_path / "out").exists()


def test_coarse_covariance_resolution_is_refused():
    """A cold start (0.5 rad initial std) leaves too few bits at steady state in Q2.29."""

    def edit(d):
        d["estimator"]["initial_std_angle"] = 0.5
        d["estimator"]["initial_std_bias"] = 0.5

    spec = modified("default", edit)
    with pytest.raises(QuantizationError, match=r"EKF covariance of state \d settles at"):
        quantize(design(spec).require_feasible(), design_ekf(spec))


def test_gyro_resolution_finer_than_the_state_is_refused():
    def edit(d):
        d["sensors"]["gyro"]["resolution"] = 1e-9

    spec = modified("default", edit)
    with pytest.raises(QuantizationError, match="coarser than 1/16 of the gyro LSB"):
        quantize(design(spec).require_feasible(), design_ekf(spec))


CODEGEN_ERRORS = [
    ("prefix", "Lqg", "lower-case C identifier"),
    ("margin", 0.5, "must be >= 1"),
    ("tilt_limit_deg", 85.0, "< 80"),
]


@pytest.mark.parametrize("key, value, reason", CODEGEN_ERRORS)
def test_codegen_table_validation(key, value, reason):
    from codegen.errors import SpecError

    def edit(d):
        d["codegen"][key] = value

    with pytest.raises(SpecError, match=reason):
        modified("default", edit)


def test_generate_onto_a_blocked_path_leaves_the_earlier_generation_as_it_was(tmp_path):
    """A directory where one of the core's files goes: one line, exit 2, and every file already
    there is as it was: none replaced, none added (the renames before the blocked one are undone)."""
    out = tmp_path / "out"
    first = run("generate", str(CONFIGS / "default.toml"), "-o", str(out))
    assert first.returncode == 0, first.stderr
    for p in out.rglob("*.c"):
        p.write_text("/* an earlier generation */\n")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    blocked = sorted(p for p in out.rglob("*") if p.is_file())[3]  # renames before it are undone
    blocked.unlink()
    blocked.mkdir()
    del before[blocked.relative_to(out)]
    r = run("generate", str(CONFIGS / "default.toml"), "-o", str(out))
    assert r.returncode == 2 and "is a directory" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging directory left


def test_generate_onto_a_file_a_full_disk_or_a_read_only_one_is_one_line_and_leaves_nothing(tmp_path):
    """Onto a file: refused. Onto a 16 KiB file system (the core is larger): one line, exit 2, and
    no file of the core, not even an empty one, in the target; no staging directory left. Onto a
    read-only file system: one line, exit 2."""
    import os

    target = tmp_path / "a_file"
    target.write_text("keep")
    r = run("generate", str(CONFIGS / "default.toml"), "-o", str(target))
    assert r.returncode == 2 and "not a directory" in r.stderr and r.stderr.count("\n") == 1
    assert target.read_text() == "keep"
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(tiny)], check=True)
    try:
        r = run("generate", str(CONFIGS / "default.toml"), "-o", str(tiny / "out"))
        assert r.returncode == 2, r.stderr
        assert "No space left on device" in r.stderr and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
        assert os.listdir(tiny) == []
    finally:
        subprocess.run(["umount", str(tiny)], check=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(tiny)], check=True)
    try:  # a read-only file system
        r = run("generate", str(CONFIGS / "default.toml"), "-o", str(tiny / "out"))
        assert r.returncode == 2 and "Read-only file system" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    finally:
        subprocess.run(["umount", str(tiny)], check=True)
