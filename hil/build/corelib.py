"""Build the generated core as a host shared library and call it through ctypes.

Used by the tests and benchmarks to run the C that ships, not a copy of it.
"""

import ctypes
import subprocess
from pathlib import Path

from codegen.generate import generate_files
from codegen.render import write

from .toolchain import CORE_WARNINGS, TOOLCHAINS

__all__ = ["CORE_LIBRARY", "CoreLib", "build_generated", "build_shared"]

CORE_LIBRARY = "libcore.so"  #: the host library's name in a folder :func:`build_generated` fills


def build_shared(core_dir, out, *, toolchain="host", opt=None):
    """Compile every ``.c`` of ``core_dir`` with the core's warnings into the shared library ``out``."""
    tc = TOOLCHAINS[toolchain]
    srcs = sorted(str(p) for p in Path(core_dir).glob("*.c"))
    cmd = [tc.cc, *CORE_WARNINGS, opt or tc.opt, *tc.cflags, "-fPIC", "-shared", *srcs, "-o", str(out), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr}")
    return Path(out)


def build_generated(directory, spec, numeric="fixed", controller="game"):
    """The core of ``spec`` generated into ``directory`` (``core/``, ``plan.json``) and built there
    as the host library :data:`CORE_LIBRARY`; returns the library's path."""
    directory = Path(directory)
    write(directory, generate_files(spec, numeric, controller=controller)[0])
    return build_shared(directory / "core", directory / CORE_LIBRARY)


class CoreLib:
    """ctypes binding of ``<prefix>_core_*`` with the layout of ``<prefix>_core.h``."""

    def __init__(self, path, prefix, numeric):
        self.lib = ctypes.CDLL(str(path))
        q = ctypes.c_int32 if numeric == "fixed" else ctypes.c_float
        self.q = q

        class Input(ctypes.Structure):
            _fields_ = [
                ("gyro", ctypes.c_int16 * 3),
                ("accel", ctypes.c_int16 * 3),
                ("mag", ctypes.c_int16 * 3),
                ("yaw_counts", ctypes.c_int32),
                ("ref", q * 3),
                ("armed", ctypes.c_uint8),
            ]

        class Output(ctypes.Structure):
            _fields_ = [
                ("rotor", ctypes.c_uint16 * 4),
                ("u", q * 3),
                ("u_ach", q * 3),
                ("x", q * 9),
                ("integ", q * 3),
                ("rejected", ctypes.c_uint32),
            ]

        self.Input, self.Output = Input, Output
        self.core = ctypes.create_string_buffer(8192)
        self._step = getattr(self.lib, f"{prefix}_core_step")
        self._reset = getattr(self.lib, f"{prefix}_core_init")
        self._reset(self.core)
        self.inp, self.out = Input(), Output()
        #: the step as a C function of three addresses (state, input, output), for compiled loops
        self.step_function = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)(
            ctypes.cast(self._step, ctypes.c_void_p).value
        )
        self.state_address = ctypes.addressof(self.core)

    def reset(self):
        self._reset(self.core)

    def step(self, gyro, accel, heading, ref, armed):
        i = self.inp
        i.gyro[:] = gyro
        i.accel[:] = accel
        if len(heading) == 3:
            i.mag[:] = heading
        else:
            i.yaw_counts = heading[0]
        i.ref[:] = ref
        i.armed = 1 if armed else 0
        self._step(self.core, ctypes.byref(i), ctypes.byref(self.out))
        o = self.out
        return {
            "cmd": list(o.rotor),
            "u": list(o.u),
            "u_ach": list(o.u_ach),
            "x": list(o.x),
            "integ": list(o.integ),
            "rejected": o.rejected,
        }
