"""Shared fixtures: the shipped configs and a helper to build modified specs."""

import copy
import tomllib
from pathlib import Path

import pytest

import groundstation  # noqa: F401  (MAVLink 2 framing, chosen once there, before any test imports mavutil)
from codegen.spec import load_spec, parse_spec

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def raw_config(name):
    """The parsed TOML of a shipped config, as a fresh dict."""
    with open(CONFIGS / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def modified(name, edit):
    """Spec from a shipped config after ``edit(dict)`` changed it in place."""
    d = copy.deepcopy(raw_config(name))
    edit(d)
    return parse_spec(d, f"{name}-modified.toml")


@pytest.fixture(scope="session")
def default_spec():
    return load_spec(CONFIGS / "default.toml")


@pytest.fixture(scope="session")
def paper_spec():
    return load_spec(CONFIGS / "paper.toml")


@pytest.fixture(scope="session")
def identified_spec():
    return load_spec(CONFIGS / "paper_identified.toml")


def variant_text(kind="ekf", heading="magnetometer"):
    """default.toml as text, switched to another estimator variant."""
    text = (CONFIGS / "default.toml").read_text()
    if heading == "yaw_encoder":
        text = text.replace('heading = "magnetometer"', 'heading = "yaw_encoder"').replace(
            "[sensors.accel]",
            "[sensors.yaw_encoder]\nresolution = 0.0015339808\nnoise = 0.0005\n\n[sensors.accel]",
        )
    return text.replace('kind = "ekf"', f'kind = "{kind}"')


VARIANTS = [("ekf", "magnetometer"), ("ekf", "yaw_encoder"), ("steady_state", "magnetometer"),
            ("steady_state", "yaw_encoder")]  # fmt: skip


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """Generated and host-compiled cores: ``built(kind, heading, numeric) -> (spec, plan, CoreLib)``."""
    from codegen.generate import generate_files
    from codegen.render import write
    from hil.build.corelib import CoreLib, build_shared

    cache = {}

    def get(kind="ekf", heading="magnetometer", numeric="fixed"):
        key = (kind, heading, numeric)
        if key not in cache:
            d = tmp_path_factory.mktemp(f"{kind}_{heading}_{numeric}")
            cfg = d / "rig.toml"
            cfg.write_text(variant_text(kind, heading))
            spec = load_spec(cfg)
            files, plan = generate_files(spec, numeric)
            write(d, files)
            lib = CoreLib(build_shared(d / "core", d / "libcore.so"), plan.prefix, numeric)
            cache[key] = (spec, plan, lib, d)
        return cache[key]

    return get
