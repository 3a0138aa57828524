"""Shared fixtures: the shipped configs, a helper to build modified specs, ports no other test
holds, firmware built once a session (its cache in a temporary directory), the working
directory, and SIGINT set as a test needs it."""

import os

# Every matrix here is a few states wide, and xdist runs one worker per core: OpenBLAS's own
# threads would only contend (set before numpy is first imported).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import copy
import itertools
import shutil
import signal
import socket
import tempfile
import tomllib
from pathlib import Path

import pytest

import groundstation  # noqa: F401  (MAVLink 2 framing, chosen once there, before any test imports mavutil)
from codegen.spec import load_spec, parse_spec
from groundstation.signing import load_key

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:])  #: this xdist worker's index (0 without xdist)
#: test ports 20000-31999, below Linux's ephemeral range (32768-60999), a block to each worker
PORTS_PER_WORKER = 12000 // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_ports = itertools.count(20000 + PORTS_PER_WORKER * WORKER)


def free_port(kind=socket.SOCK_DGRAM):
    """A loopback port for a program a test starts with a port on its command line.

    Each xdist worker takes ports from a block of its own below the kernel's ephemeral range and
    never hands one out twice, so no other test (nor any ``bind(0)``) can be given it meanwhile;
    a port some other program holds is passed over.
    """
    for port in _ports:
        assert port < 20000 + PORTS_PER_WORKER * (WORKER + 1), "this worker's block of test ports is used up"
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        return port
    raise AssertionError("unreachable")


def listening_addresses(port):
    """Local addresses (hex, as /proc/net/tcp{,6} writes them) with a TCP socket listening on ``port``.

    Read from /proc rather than probed: a probe would connect, and a server that waits for one
    client would take it for that client.
    """
    out = set()
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(path) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                addr, hex_port = cols[1].split(":")
                if cols[3] == "0A" and int(hex_port, 16) == port:
                    out.add(addr)
    return out


def pytest_configure(config):
    """One firmware cache for the whole run, which every xdist worker shares, never ``~/.cache``."""
    if not hasattr(config, "workerinput"):
        config._lqigdg_cache = tempfile.mkdtemp(prefix="lqigdg-test-cache-")
        os.environ["LQIGDG_CACHE"] = config._lqigdg_cache
        os.environ["LQIGDG_CACHE_KEEP"] = "100000"  # a build a session fixture holds is never pruned under it


def pytest_unconfigure(config):
    cache = getattr(config, "_lqigdg_cache", None)
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)


def live_sitl_process(*args):
    """``lqigdg sitl configs/default.toml --live …`` started, returned once it flies (its firmware
    built and connected: it says so on stderr), so that a ground station started next finds a
    vehicle at once, however long the build took."""
    import subprocess
    import sys

    p = subprocess.Popen(
        [sys.executable, "-m", "codegen.cli", "sitl", "configs/default.toml", "--live", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    for line in p.stderr:
        if line.startswith("SITL in real time"):
            return p
    p.wait()
    raise AssertionError(f"the SITL ended before it flew (exit {p.returncode})")


@pytest.fixture(autouse=True, scope="session")
def in_the_repository():
    """Every test and fixture runs in the repository's root, whatever directory pytest was started
    from: the commands a test runs name the shipped configs as a user in a checkout does."""
    started = os.getcwd()
    os.chdir(ROOT)
    yield
    os.chdir(started)


@pytest.fixture(autouse=True)
def back_in_the_repository(in_the_repository, monkeypatch):
    """A test that changes directory is put back in the repository's root for the next."""
    monkeypatch.chdir(ROOT)


@pytest.fixture
def sigint_default():
    """SIGINT raises KeyboardInterrupt during the test, whatever the suite was started with (a
    background job of a non-interactive shell inherits it ignored)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def interruptible():
    """``preexec_fn`` for a child that a test interrupts: SIGINT at its default, not as inherited."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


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


SIGNING_KEY = load_key(passphrase="rig bench 3")  #: the signed builds' key (``--passphrase "rig bench 3"``)


VARIANTS = [
    ("ekf", "magnetometer"),
    ("ekf", "yaw_encoder"),
    ("steady_state", "magnetometer"),
    ("steady_state", "yaw_encoder"),
]


@pytest.fixture(scope="session")
def built_firmware(tmp_path_factory):
    """Firmware built once a session for each spec and options: ``built_firmware(spec, **options)``.

    Unsigned builds come from :func:`hil.build.cache.firmware`, whose cache this session keeps in a
    temporary directory that every xdist worker shares; signed ones (their key is compiled in, so
    that cache refuses them) once per worker.
    """
    import contextlib

    from hil.build import build_firmware
    from hil.build.cache import firmware

    builds, held = {}, contextlib.ExitStack()

    def get(spec, **options):
        key = (spec.hash, tuple(sorted((k, repr(v)) for k, v in options.items())))
        if key not in builds:
            if options.get("signing_key") is None:  # the options as the command line gives them: its builds are these
                shared = {"numeric": "fixed", "controller": "game", "target": "posix", "signing_key": None, **options}
                builds[key] = held.enter_context(firmware(spec, **shared))
            else:
                builds[key] = build_firmware(spec, tmp_path_factory.mktemp("fw_signed"), **options)
        return builds[key]

    with held:
        yield get


@pytest.fixture(scope="session")
def firmware(built_firmware, default_spec):
    """The default rig's SITL firmware."""
    return built_firmware(default_spec)


@pytest.fixture(scope="session")
def signed_firmware(built_firmware, default_spec):
    """The default rig's SITL firmware signed with :data:`SIGNING_KEY`."""
    return built_firmware(default_spec, signing_key=SIGNING_KEY)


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
