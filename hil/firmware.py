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


def build_firmware(spec, out_dir, *, numeric="fixed", controller="game", cc="gcc", extra_cflags=()):
    """Render, generate and compile the POSIX SITL firmware; returns the executable's path."""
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
    }
    for name in ("board.h", "board_posix.c", "fc_main.c"):
        files[f"shell/{p}_{name}"] = render(RenderJob(f"shell/{name}.j2", f"shell/{p}_{name}"), ctx)
    write(out, files)
    mav = mavlink_headers(out / "mavlink")
    exe = out / f"{p}_sitl"
    srcs = sorted(str(f) for f in (out / "core").glob("*.c")) + sorted(str(f) for f in (out / "shell").glob("*.c"))
    cmd = [cc, *SHELL_CFLAGS, *extra_cflags, f"-I{out / 'core'}", f"-I{out / 'shell'}", "-isystem", str(mav),
           *srcs, "-o", str(exe), "-lm"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"firmware build failed:\n{' '.join(cmd)}\n{r.stderr}")
    return exe
