"""Build the SITL firmware: generated core + shell templates + MAVLink headers from mavgen.

The MAVLink C headers are generated at build time by pymavlink's own generator from the
common.xml shipped in the pymavlink wheel; nothing is vendored.
"""

import subprocess
import sys
from pathlib import Path

import pymavlink

from codegen.generate import generate_files
from codegen.params import parameters
from codegen.render import RenderJob, render, write

from .targets import TARGETS

__all__ = ["build_firmware", "mavlink_headers"]

SHELL_CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wshadow", "-Werror"]


def mavlink_headers(out):
    """Generate the MAVLink 2 C headers for common.xml into ``out`` (once)."""
    out = Path(out)
    if (out / "common" / "mavlink.h").exists():
        return out
    xml = Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"
    cmd = [
        sys.executable,
        "-m",
        "pymavlink.tools.mavgen",
        "--lang=C",
        "--wire-protocol=2.0",
        f"--output={out}",
        str(xml),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not (out / "common" / "mavlink.h").exists():
        raise RuntimeError(f"mavgen failed:\n{r.stdout}\n{r.stderr}")
    return out


def build_firmware(spec, out_dir, *, numeric="fixed", controller="game", cc=None, extra_cflags=(), target="posix",
                   links=None, image="flight", steps=2000, signing_key=None):  # fmt: skip
    """Render, generate and compile the firmware for ``target``; returns the executable (or ELF).

    Parameters
    ----------
    target : str
        A key of :data:`hil.targets.TARGETS`: ``posix`` (SITL), ``qemu-mps2-an385``,
        ``qemu-mps2-an386``, ``nucleo-f401re``.
    links : int, optional
        Override the target's link count (1: simulator and ground station share one link).
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key (:func:`codegen.signing.load_key`): the firmware signs what
        it sends the ground station and refuses unsigned or wrongly signed commands.
    image : str
        ``flight`` (the flight controller) or ``profile`` (times the control step's parts over
        ``steps`` steps and prints the board ticks; bare-metal targets only).
    """
    if signing_key is not None and len(bytes(signing_key)) != 32:
        raise ValueError("the signing key must be 32 bytes")
    if image not in ("flight", "profile"):
        raise ValueError(f"unknown image {image!r}: flight or profile")
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}: one of {', '.join(TARGETS)}")
    tg = TARGETS[target]
    links = tg.links if links is None else links
    if links not in (1, 2) or (target == "posix" and links != 2):
        raise ValueError(f"target {target} cannot have {links} links")
    out = Path(out_dir)
    files, plan = generate_files(spec, numeric, controller=controller)
    p = plan.prefix
    s = spec.sensors
    ctx = {
        "p": p,
        "P": p.upper(),
        "rig": spec.name,
        "spec_hash": spec.hash,
        "numeric": numeric,
        "params": [vars(q) for q in parameters(spec)],
        "x_scale": repr(1.0 if numeric == "float" else 2.0 ** -plan.f["X"]),
        "i_scale": repr(1.0 if numeric == "float" else 2.0 ** -plan.f["I"]),
        "gyro_lsb": repr(s.gyro.resolution),
        "acc_lsb": repr(s.accel.resolution),
        "mag_lsb": repr(s.mag.resolution),
        "links": links,
        "signing_key": None if signing_key is None else list(bytes(signing_key)),
        "Ts": repr(spec.control.Ts),
        "tick_hz": tg.tick_hz,
        "clock_real": tg.clock_real,
        "tick_source": tg.tick_source,
        "board": tg.name,
        "baud": tg.baud,
        "fpu": tg.fpu,
        "irq_table": list(tg.irq_table),
        "irq_names": [n for n in tg.irq_table if n != "Default_Handler"],
        "stack_bytes": 8192,
        "steps": int(steps),
        **tg.memory,
    }
    board_c = f"{p}_board_{Path(tg.board).name.removeprefix('board_').removesuffix('.c.j2')}.c"
    main_c = ("fc_main.c", "shell/fc_main.c.j2")
    if image == "profile":
        main_c = ("profile_main.c", "boards/profile_main.c.j2")
    if image == "profile" and not tg.bare_metal:
        raise ValueError("the profile image is for bare-metal targets")
    jobs = {"board.h": "shell/board.h.j2", main_c[0]: main_c[1], board_c: tg.board}
    if tg.bare_metal:
        jobs["startup.c"] = "boards/startup_cortexm.c.j2"
    for name, tpl in jobs.items():
        fname = name if name.startswith(p) else f"{p}_{name}"
        files[f"shell/{fname}"] = render(RenderJob(tpl, f"shell/{fname}"), ctx)
    if tg.bare_metal:
        files["shell/link.ld"] = render(RenderJob("boards/cortexm.ld.j2", "shell/link.ld"), ctx)
    write(out, files)
    mav = mavlink_headers(out / "mavlink")
    srcs = sorted(str(f) for f in (out / "core").glob("*.c")) + sorted(str(f) for f in (out / "shell").glob("*.c"))
    cc = cc or tg.cc
    if tg.bare_metal:
        exe = out / f"{p}_{target}{'_profile' if image == 'profile' else ''}.elf"
        flags = [*SHELL_CFLAGS, *tg.cflags, *extra_cflags, *tg.ldflags, f"-T{out / 'shell' / 'link.ld'}",
                 f"-Wl,-Map={out / (exe.stem + '.map')}"]  # fmt: skip
    else:
        exe = out / f"{p}_sitl"
        flags = [*SHELL_CFLAGS, *extra_cflags]
    cmd = [cc, *flags, f"-I{out / 'core'}", f"-I{out / 'shell'}", "-isystem", str(mav), *srcs, "-o", str(exe), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"firmware build failed:\n{' '.join(cmd)}\n{r.stderr}")
    if tg.bare_metal:
        subprocess.run(["arm-none-eabi-objcopy", "-O", "binary", str(exe), str(exe.with_suffix(".bin"))], check=True)
    return exe
