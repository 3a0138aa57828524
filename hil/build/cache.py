"""Built firmware, cached by what determines it, in one place.

A build is keyed by the spec's hash, the build's options and the hash of the code that
generates and builds it (codegen, hil/build, firmware_templates, pymavlink's version), and kept
under ``$LQIGDG_CACHE`` (default ``~/.cache/lqigdg``) in ``firmware/<key>/``, the
``$LQIGDG_CACHE_KEEP`` (default 32) most recently used. A build lands
there whole (built in a directory beside it, then renamed) or not at all. Builds with a
signing key are never cached: the key is compiled in. :func:`firmware` gives those a
temporary directory that is removed when the caller's ``with`` block ends. The core alone,
built as a host library for the in-process loop and the campaigns' workers
(:func:`core_library`), is kept the same way, beside the firmware. The MAVLink C
headers every build includes are generated once per pymavlink release into ``mavlink/<key>/``
beside the builds (:func:`mavlink_cache`) and linked into each build.
"""

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

import pymavlink

from .corelib import CORE_LIBRARY, build_generated
from .firmware import COMMON_XML, build_firmware, generate_mavlink_headers

__all__ = [
    "BUILD_SOURCES",
    "KEEP",
    "cache_root",
    "code_hash",
    "core_library",
    "firmware",
    "mavlink_cache",
]

KEEP = 32  #: builds the cache keeps by default ($LQIGDG_CACHE_KEEP); the least recently used beyond that are removed

_ROOT = Path(__file__).resolve().parents[2]
BUILD_SOURCES = ("codegen", "hil/build", "firmware_templates")  #: the folders whose sources determine a build


def cache_root():
    """The firmware cache: ``$LQIGDG_CACHE/firmware`` (default ``~/.cache/lqigdg/firmware``)."""
    return Path(os.environ.get("LQIGDG_CACHE", Path.home() / ".cache" / "lqigdg")) / "firmware"


@lru_cache(maxsize=4)
def code_hash(*tops):
    """sha256 (hex) of pymavlink's version and the sources under ``tops`` (folders of the repository)."""
    h = hashlib.sha256(pymavlink.__version__.encode())
    for top in tops:
        for path in sorted((_ROOT / top).rglob("*")):
            if path.is_file() and path.suffix in (".py", ".j2", ".c", ".h"):
                h.update(path.relative_to(_ROOT).as_posix().encode())
                h.update(path.read_bytes())
    return h.hexdigest()


@contextlib.contextmanager
def firmware(spec, **options):
    """The firmware of ``spec`` built with ``options`` (those of :func:`build_firmware`), from the
    cache when it holds it; a context manager that yields the executable (or ELF). A build with a
    signing key, or where the cache's folder cannot be made, is made in a temporary directory."""

    def build(staging):
        (staging / "executable").write_text(build_firmware(spec, staging, **options).name)

    done = None if options.get("signing_key") is not None else _cached(_key(spec, options), "executable", build)
    if done is None:
        with tempfile.TemporaryDirectory(prefix="lqigdg_fw_") as tmp:
            yield build_firmware(spec, tmp, **options)
        return
    yield done / (done / "executable").read_text()


def core_library(spec, numeric="fixed", controller="game"):
    """The core of ``spec`` built as a host shared library (:func:`~.corelib.build_generated`),
    from the cache when it holds it.

    Returns the cache's folder of it: the generated files (``core/``, ``plan.json``) and the
    library (:data:`~.corelib.CORE_LIBRARY`); None where the cache's folder cannot be made.
    """
    key = _key(spec, {"library": "host", "numeric": numeric, "controller": controller})
    return _cached(key, CORE_LIBRARY, lambda staging: build_generated(staging, spec, numeric, controller))


def _cached(key, made, build):
    """The cache's folder ``key``, whose file ``made`` says it is built: landed by ``build(staging)``
    first if it is missing, then marked recently used; None where the cache's folder cannot be made."""
    done = cache_root() / key
    if not (done / made).exists():
        if not _made():
            return None
        _land(done, build)
        _prune()
    os.utime(done)  # recently used
    return done


def _made():
    """Whether the cache's folder is there, made now if need be."""
    try:
        cache_root().mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return True


def _key(spec, options):
    """A build's name in the cache: the hash of the spec, the code that builds it and ``options``."""
    what = {"spec": spec.hash, "code": code_hash(*BUILD_SOURCES), **options}
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:24]


def _land(done, make):
    """``make(staging)`` into a directory beside ``done``, then renamed to ``done``: it lands whole
    or not at all (a process that made it meanwhile wins, and this one's copy is removed)."""
    staging = Path(tempfile.mkdtemp(prefix=f".{done.name}.", dir=done.parent))
    try:
        make(staging)
        try:
            staging.rename(done)
        except OSError:  # another process made it meanwhile
            pass
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _prune():
    keep = int(os.environ.get("LQIGDG_CACHE_KEEP", KEEP))
    builds = sorted((d for d in cache_root().iterdir() if not d.name.startswith(".")), key=lambda d: d.stat().st_mtime)
    for old in builds[:-keep]:
        shutil.rmtree(old, ignore_errors=True)


def mavlink_cache():
    """The MAVLink C headers generated once per pymavlink release and common.xml, in
    ``$LQIGDG_CACHE/mavlink/<key>`` (landed whole, as a build is); None if that cannot be written."""
    key = hashlib.sha256(pymavlink.__version__.encode() + COMMON_XML.read_bytes()).hexdigest()[:16]
    root = cache_root().parent / "mavlink"
    done = root / key
    if (done / "common" / "mavlink.h").exists():
        return done
    try:
        root.mkdir(parents=True, exist_ok=True)
        _land(done, generate_mavlink_headers)
    except OSError:
        return None
    return done
