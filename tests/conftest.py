"""Shared fixtures: the shipped configs and a helper to build modified specs."""

import copy
import tomllib
from pathlib import Path

import pytest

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
