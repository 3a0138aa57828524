"""Atheris fuzz target of the readers of files a user hands over: rig specs
(:func:`codegen.spec.load_spec`: the TOML budget, the parser, the validation) and telemetry logs
(:class:`groundstation.tlog.TlogReader`, every record decoded).

The input's first byte chooses the reader (even: a tlog, odd: a spec); the rest is the file.
Each reader may refuse the file with its own error (a one-line message for the user); any other
exception is a finding. Run: ``python tests/fuzz/file_target.py -atheris_runs=20000 SEEDS``.
"""

import atexit
import os
import shutil
import sys
import tempfile

import atheris
import numpy  # noqa: F401  (loaded before the hook, so not instrumented)

with atheris.instrument_imports(include=["codegen.spec", "codegen.tomlfile", "groundstation.tlog"]):
    from codegen.errors import LqigdgError
    from codegen.spec import load_spec
    from groundstation.tlog import TlogError, TlogReader

DIR = tempfile.mkdtemp(prefix="lqigdg_file_fuzz_")
atexit.register(shutil.rmtree, DIR, ignore_errors=True)
PATHS = {0: os.path.join(DIR, "input.tlog"), 1: os.path.join(DIR, "input.toml")}


def target(data):
    if not data:
        return
    kind = data[0] & 1
    with open(PATHS[kind], "wb") as f:
        f.write(data[1:])
    if kind == 0:
        try:
            for _ in TlogReader(PATHS[0]).messages():
                pass
        except TlogError:
            pass
    else:
        try:
            load_spec(PATHS[1])
        except LqigdgError:
            pass


if __name__ == "__main__":
    atheris.Setup(sys.argv, target)
    atheris.Fuzz()
