"""Rig spec loading: the shipped configs, and every validation error names file, key, reason."""

import copy
import dataclasses
import math

import numpy as np
import pytest

from codegen.errors import SpecError
from codegen.spec import load_spec, parse_spec

from conftest import CONFIGS, raw_config


def expect_error(edit, key, reason, name="default"):
    import copy

    d = copy.deepcopy(raw_config(name))
    edit(d)
    with pytest.raises(SpecError) as e:
        parse_spec(d, "rig.toml")
    assert e.value.path == "rig.toml"
    assert e.value.key == key
    assert reason in e.value.reason
    assert str(e.value).startswith(f"rig.toml: {key}: ")


def test_paper_config_is_table1_and_table2_as_printed(paper_spec):
    s = paper_spec
    assert (s.inertia.Ixx, s.inertia.Iyy, s.inertia.Izz, s.inertia.Irotor) == (
        0.02839,
        0.03066,
        0.0439,
        4.4398e-5,
    )
    assert (s.rotor.b, s.rotor.d, s.rotor.d_cg) == (3.13e-5, 3.2e-6, 0.2)
    assert s.rotor.omega_mean == pytest.approx(3000 * 2 * math.pi / 60)
    table2 = {
        "roll": [7.91, 0.01, 631.85, 214.28],
        "pitch": [9853.09, 0.12, 0.01, 873.93],
        "yaw": [1.81e-4, 4.5e-4, 3e-6, 1.7e-5],
    }
    for ch, q in table2.items():
        w = s.weights(ch)
        assert w.q_layout == "paper"
        np.testing.assert_array_equal(w.Q, np.diag(q))
        assert (w.R, w.Rd) == (1.0, 1.2577)


def test_identified_config_is_value_after_evaluation(identified_spec):
    expected = dict(
        alpha1=-1.56,
        alpha2=0.0020,
        alpha3=5.47e-5,
        beta1=1.57,
        beta2=0.0027,
        beta3=7.13e-5,
        gamma1=-0.085,
        gamma2=1.3e-6,
    )
    assert identified_spec.model_form == "identified"
    assert identified_spec.rho == expected


def test_spec_objects_are_immutable(default_spec):
    with pytest.raises(dataclasses.FrozenInstanceError):
        default_spec.control.Ts = 1.0
    with pytest.raises(ValueError):
        default_spec.weights("roll").Q[0, 0] = 5.0


def test_hash_changes_with_content_only():
    a = load_spec(CONFIGS / "default.toml")
    b = load_spec(CONFIGS / "default.toml")
    assert a.hash == b.hash and len(a.hash) == 64
    d = raw_config("default")
    d["control"]["Ts"] = 0.005
    assert parse_spec(d).hash != a.hash


def _set(path, value):
    def edit(d):
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        d[last] = value

    return edit


def _del(path):
    def edit(d):
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        del d[last]

    return edit


@pytest.mark.parametrize(
    "edit, key, reason",
    [
        (_del("inertia.Ixx"), "inertia.Ixx", "missing key"),
        (_del("control.roll.R"), "control.roll.R", "missing key"),
        (_del("sensors.gyro"), "sensors.gyro", "missing key"),
        (_set("inertia.Ixx", -0.02), "inertia.Ixx", "must be > 0"),
        (_set("inertia.Izz", 1.0), "inertia.Izz", "triangle inequality"),
        (_set("rotor.omega_min_rpm", 7000.0), "rotor.omega_min_rpm", "must be < omega_max_rpm"),
        (_set("rotor.omega_mean_rpm", 1000.0), "rotor.omega_mean_rpm", "strictly between"),
        (_set("control.Ts", 0.0), "control.Ts", "must be > 0"),
        (_set("control.Ts", -0.004), "control.Ts", "must be > 0"),
        (_set("control.Ts", "fast"), "control.Ts", "must be a number"),
        (_set("control.roll.R", 0.0), "control.roll.R", "must be > 0"),
        (_set("control.pitch.Rd", -1.0), "control.pitch.Rd", "must be > 0"),
        (
            _set("control.roll.Q", [1.0, -2.0, 3.0]),
            "control.roll.Q",
            "positive semidefinite; smallest eigenvalue -2",
        ),
        (
            _set("control.roll.Q", [[1, 2, 0], [2, 1, 0], [0, 0, 1]]),
            "control.roll.Q",
            "positive semidefinite",
        ),
        (_set("control.roll.Q", [[1, 2, 0], [0, 1, 0], [0, 0, 1]]), "control.roll.Q", "symmetric"),
        (
            _set("control.roll.Q", [1.0, 2.0]),
            "control.roll.Q",
            "wrong shape: expected (3,), got (2,)",
        ),
        (_set("control.roll.Q", [[1.0, 0.0], [0.0, 1.0]]), "control.roll.Q", "wrong shape"),
        (_set("sensors.gyro.bias", [0.0, 0.0]), "sensors.gyro.bias", "wrong shape"),
        (_set("control.roll.Qq", [1.0, 1.0, 1.0]), "control.roll.Qq", "unknown key"),
        (_set("inertia.Ixy", 0.001), "inertia.Ixy", "unknown key"),
        (_set("colour", "red"), "colour", "unknown key"),
        (_set("control.augmentation", "integral"), "control.augmentation", "must be one of"),
        (
            _set("estimator.heading", "yaw_encoder"),
            "estimator.heading",
            "[sensors.yaw_encoder] is not given",
        ),
        (_set("model.form", "identified"), "rho", "needs [rho]"),
        (
            _set("sensors.mag.field_ned", [0.0, 0.0, 40.0]),
            "sensors.mag.field_ned",
            "horizontal component",
        ),
        (_set("control.Ts", float("nan")), "control.Ts", "finite"),
        (_set("control.Ts", 1e6), "control.Ts", "between 0.0001 s and 1 s"),
        (_set("control.Ts", 1e-9), "control.Ts", "between 0.0001 s and 1 s"),
        (_set("name", "my rig"), "name", "identifier"),
    ],
)
def test_validation_errors(edit, key, reason):
    expect_error(edit, key, reason)


def test_q_and_q_paper_are_exclusive():
    expect_error(_set("control.roll.Q_paper", [1.0, 1.0, 1.0, 1.0]), "control.roll.Q", "exactly one of")


def test_paper_augmentation_needs_four_entry_q():
    expect_error(_set("control.augmentation", "paper"), "control.roll.Q", "needs Q_paper")


def test_rho_input_gain_must_be_positive():
    expect_error(_set("rho.alpha3", 0.0), "rho.alpha3", "must be > 0", name="paper")


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(SpecError, match=r"bad\.toml: <file>: not valid TOML"):
        load_spec(bad)


HOSTILE_SPECS = {
    # one key of 100 000 parts (a 200 kB line): tomllib's memory is quadratic in it (24 GB seen)
    "deep dotted key": ("a." * 100_000 + "b = 1\n", "a dotted key of more than 16 parts"),
    "many keys": ("".join(f"k{i} = {i}\n" for i in range(20_000)), "more than 10000 keys"),
    "deep header": ("[" + ".".join(["t"] * 40) + "]\nx = 1\n", "a table header of more than 16 parts"),
    "deep array": ("x = " + "[" * 5000 + "]" * 5000 + "\n", "brackets nested more than 16 deep"),
    "deep inline table": ("x = " + "{a = " * 300 + "1" + "}" * 300 + "\n", "brackets nested more than 16 deep"),
    "large": ("# " + "x" * (1 << 20) + "\n", "larger than 1048576 bytes"),
}


@pytest.mark.parametrize("case", HOSTILE_SPECS)
def test_a_hostile_spec_is_refused_in_one_line_before_it_is_parsed(tmp_path, case):
    """Each would have cost the parser gigabytes or a RecursionError; through the command line
    each is one line and exit 2, within a bounded memory (ulimit 1 GiB) and a few seconds."""
    import resource
    import subprocess
    import sys

    text, reason = HOSTILE_SPECS[case]
    p = tmp_path / "hostile.toml"
    p.write_text(text)
    with pytest.raises(SpecError, match=reason):
        load_spec(p)

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))

    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "design", str(p)],
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=limit,
    )
    assert r.returncode == 2 and reason in r.stderr and r.stderr.count("\n") == 1, r.stderr[-500:]


def test_strings_and_comments_do_not_count_against_the_limits(tmp_path):
    """Dots and brackets inside strings and comments, and a quoted dotted key, are not nesting."""
    from codegen.tomlfile import read_toml

    p = tmp_path / "fine.toml"
    p.write_text(
        '"a.b.c.d.e.f.g.h.i.j.k.l.m.n.o.p.q.r" = "[[[[[[[[[[[[[[[[[[[[{{{{"  # '
        + "." * 100
        + "[" * 40
        + '\nx = """\n'
        + "[" * 40
        + '\n"""\ny = [[1, 2], [3.5, 4.25]]\n'
    )
    d = read_toml(p)
    assert d["y"] == [[1, 2], [3.5, 4.25]] and d["x"].strip() == "[" * 40


@pytest.mark.parametrize("special", ["/dev/zero", "fifo", "directory"])
def test_a_special_file_as_a_spec_is_refused_not_read(tmp_path, special):
    import os

    path = {"/dev/zero": "/dev/zero", "fifo": str(tmp_path / "fifo"), "directory": str(tmp_path)}[special]
    if special == "fifo":
        os.mkfifo(path)  # no writer: reading it would block forever
    with pytest.raises(SpecError, match="not a regular file"):
        load_spec(path)


def test_the_shipped_specs_are_far_inside_the_limits():
    from codegen.tomlfile import MAX_BYTES, MAX_KEYS, check_shape

    for path in CONFIGS.rglob("*.toml"):
        text = path.read_text()
        check_shape(text, path)
        assert len(text.encode()) < MAX_BYTES / 100 and text.count("=") < MAX_KEYS / 50


def _leaves(d, path=()):
    for k, v in d.items():
        yield from _leaves(v, (*path, k)) if isinstance(v, dict) else [(*path, k)]


WRONG_KINDS = ("text", [1.0, 2.0], {"a": 1}, True, 5.0, [[1.0]], [], -3, [True, 0.0, 1.0], ["1", "2", "3"])


@pytest.mark.parametrize("name", ["default", "paper", "paper_identified"])
def test_every_key_of_the_wrong_kind_is_one_spec_error(name):
    """Each value of each shipped config, replaced by each kind it is not: a SpecError that names
    the file and the key, never another exception (a bare 5.0 for Q once raised a TypeError)."""
    base = raw_config(name)
    tried = 0
    for path in _leaves(base):
        for wrong in WRONG_KINDS:
            data = copy.deepcopy(base)
            table = data
            for k in path[:-1]:
                table = table[k]
            if table[path[-1]] == wrong:
                continue
            table[path[-1]] = wrong
            tried += 1
            try:
                parse_spec(data, "rig.toml")
            except SpecError as e:
                assert e.path == "rig.toml" and e.key.startswith(".".join(path[:-1])), (path, wrong, e)
    assert tried > 300


def test_a_loaded_spec_cannot_be_changed():
    """Frozen all the way down: its tables, arrays and per-channel weights are read-only."""
    spec = load_spec(CONFIGS / "paper_identified.toml")
    with pytest.raises(TypeError):
        spec.rho["alpha1"] = 0.0
    with pytest.raises(TypeError):
        spec.control.weights["roll"] = None
    with pytest.raises(ValueError):
        spec.control.weights["roll"].Q[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.control.Ts = 1.0
