"""Atheris fuzz target of the ground station's parsing path (pymavlink's parser, then
:meth:`Link._handle`: statistics, telemetry store, events, tlog recording).

Run: ``python tests/fuzz/gcs_target.py -atheris_runs=200000`` (any libFuzzer flag). A clean
run exits 0; an uncaught exception is a finding and exits non-zero with the input saved.
"""

import socket
import sys
import tempfile

import atheris
import numpy  # noqa: F401  (the store's arrays: loaded before the hook, so not instrumented)

# What the path runs through: the MAVLink 2 dialect's parser, mavutil and the ground station.
# mavutil's other dialects (v10.all, v20.all) and numpy would take most of the start-up to
# instrument and guide nothing here.
EXCLUDED = ["pymavlink.dialects.v10", "pymavlink.dialects.v10.all", "pymavlink.dialects.v20.all"]
with atheris.instrument_imports(include=["pymavlink", "groundstation"], exclude=EXCLUDED):
    from pymavlink.dialects.v20 import common as mav

    from groundstation import link as gslink
    from groundstation.store import TelemetryStore


def _make_link():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    tlog = tempfile.NamedTemporaryFile(suffix=".tlog", delete=False)
    tlog.close()
    return gslink.Link(f"udpin:127.0.0.1:{port}", tlog=tlog.name, store=TelemetryStore())  # the real sizes


LINK = _make_link()


def target(data):
    parser = LINK.conn.mav  # the very parser the link reads with (robust parsing, as mavutil sets it)
    try:
        msgs = parser.parse_buffer(bytes(data)) or []
    except mav.MAVError:
        return  # pymavlink's documented refusal of a malformed frame
    for m in msgs:
        LINK._handle(m)
    LINK.store.window("ATTITUDE", ["roll"])


def main():
    atheris.Setup(sys.argv, target)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
