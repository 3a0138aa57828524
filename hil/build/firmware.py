"""Build the SITL firmware: generated core + shell templates + MAVLink headers from mavgen.

The MAVLink C headers are generated at build time by pymavlink's own generator from the
common.xml shipped in the pymavlink wheel; nothing is vendored.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pymavlink

from codegen.generate import generate_files
from codegen.render import render, write
from codegen.render.shell import shell_context, shell_jobs

from ..targets import TARGETS
from .toolchain import SHELL_WARNINGS, TOOLCHAINS

__all__ = ["COMMON_XML", "build_firmware", "generate_mavlink_headers", "mavlink_headers"]

#: the message set the firmware speaks, as pymavlink ships it
COMMON_XML = Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"


def mavlink_headers(out):
    """The MAVLink 2 C headers of common.xml in ``out``: copied from the set generated once beside
    the firmware cache (:func:`hil.build.cache.mavlink_cache`), or generated there when no cache
    can be written."""
    from .cache import mavlink_cache  # the cache builds firmware with this module

    out = Path(out)
    if (out / "common" / "mavlink.h").exists():
        return out
    shared = mavlink_cache()
    if shared is None:
        return generate_mavlink_headers(out)
    shutil.copytree(shared, out, copy_function=_link_or_copy)
    return out


def generate_mavlink_headers(out):
    """Run pymavlink's mavgen on the common.xml of its wheel into ``out``; returns ``out``."""
    out = Path(out)
    cmd = [
        sys.executable,
        "-m",
        "pymavlink.tools.mavgen",
        "--lang=C",
        "--wire-protocol=2.0",
        f"--output={out}",
        str(COMMON_XML),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not (out / "common" / "mavlink.h").exists():
        raise RuntimeError(f"mavgen failed:\n{r.stdout}\n{r.stderr}")
    return out


def _link_or_copy(src, dst):
    """A hard link to the shared header where the file system allows one, else a copy."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def build_firmware(
    spec,
    out_dir,
    *,
    numeric="fixed",
    controller="game",
    toolchain=None,
    target="posix",
    links=None,
    image="flight",
    steps=2000,
    signing_key=None,
    unproven=False,
):
    """Render, generate and compile the firmware for ``target``; returns the executable (or ELF).

    Parameters
    ----------
    target : str
        A key of :data:`hil.targets.TARGETS`: ``posix`` (SITL), ``qemu-mps2-an385``,
        ``qemu-mps2-an386``, ``nucleo-f401re``.
    toolchain : str, optional
        A key of :data:`hil.build.toolchain.TOOLCHAINS` instead of the target's own (for example
        ``sanitizers`` for a SITL build under ASan and UBSan).
    links : int, optional
        Override the target's link count (1: simulator and ground station share one link).
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key (:func:`groundstation.signing.load_key`): the firmware signs what
        it sends the ground station and refuses unsigned or wrongly signed commands.
    image : str
        ``flight`` (the flight controller) or ``profile`` (times the control step's parts over
        ``steps`` steps and prints the board ticks; bare-metal targets only).
    unproven : bool
        Profile image of the fixed full EKF only: each step starts with no bound on the covariance
        (``p_bound = INT32_MAX``), so the predict's and every rank-one update's proofs fail and
        their saturating forms run: the worst step.
    """
    if unproven and (image != "profile" or numeric != "fixed" or spec.estimator.kind != "ekf"):
        raise ValueError("an unproven profile is of the fixed full EKF's profile image")
    if signing_key is not None and len(bytes(signing_key)) != 32:
        raise ValueError("the signing key must be 32 bytes")
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}: one of {', '.join(TARGETS)}")
    tg = TARGETS[target]
    if numeric not in tg.numerics:
        raise ValueError(f"target {target} builds the {' or '.join(tg.numerics)} core only, not {numeric}")
    tc = TOOLCHAINS[toolchain or tg.toolchain]
    links = tg.links if links is None else links
    if links not in (1, 2) or (target == "posix" and links != 2):
        raise ValueError(f"target {target} cannot have {links} links")
    out = Path(out_dir)
    files, plan = generate_files(spec, numeric, controller=controller)
    ctx = shell_context(spec, plan, tg.board, numeric=numeric, links=links, signing_key=signing_key, steps=steps)
    for job in shell_jobs(plan.prefix, tg.board, image):
        files[job.output] = render(job, ctx)
    write(out, files)
    mav = mavlink_headers(out / "mavlink")
    srcs = sorted(str(f) for f in (out / "core").glob("*.c")) + sorted(str(f) for f in (out / "shell").glob("*.c"))
    flags = [*SHELL_WARNINGS, tc.opt, *tc.cflags, *tc.ldflags]
    if image == "profile":  # core_step marks the end of each of its parts for the profile image
        flags.append(f"-D{plan.prefix.upper()}_PROFILE=1")
        flags += [f"-D{plan.prefix.upper()}_PROFILE_UNPROVEN=1"] if unproven else []
    if tg.bare_metal:
        exe = out / f"{plan.prefix}_{target}{'_profile' if image == 'profile' else ''}.elf"
        flags += [f"-T{out / 'shell' / 'link.ld'}", f"-Wl,-Map={out / (exe.stem + '.map')}"]
    else:
        exe = out / f"{plan.prefix}_sitl"
    cmd = [tc.cc, *flags, f"-I{out / 'core'}", f"-I{out / 'shell'}", "-isystem", str(mav), *srcs, "-o", str(exe), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"firmware build failed:\n{' '.join(cmd)}\n{r.stderr}")
    if tg.bare_metal:
        subprocess.run(["arm-none-eabi-objcopy", "-O", "binary", str(exe), str(exe.with_suffix(".bin"))], check=True)
    return exe
