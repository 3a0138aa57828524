"""Fuzzing the firmware's MAVLink input path with clang's libFuzzer, ASan and UBSan.

:func:`build_fuzzer` renders the shell and core of a rig with the harness
``firmware_templates/fuzz/fuzz_mavlink.c.j2``; :func:`run_fuzzer` runs it for a time and
returns libFuzzer's final statistics. Crashes, sanitizer reports and a stalled control loop
(the harness aborts) end the run with a non-zero status and a reproducer file.
"""

import re
import shutil
import struct
import subprocess
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from codegen.render import RenderJob, render

from .firmware import build_firmware
from .toolchain import SHELL_WARNINGS, TOOLCHAINS

__all__ = ["build_fuzzer", "read_storage_record", "run_fuzzer", "seed_corpus", "storage_record"]


def build_fuzzer(spec, out_dir, numeric="fixed", signing_key=None):
    """Build the libFuzzer executable (of the signed shell with ``signing_key``); returns its path."""
    tc = TOOLCHAINS["fuzz"]
    if shutil.which(tc.cc) is None:
        raise FileNotFoundError("clang not found: `make sysdeps` installs Debian's clang and libclang-rt-14-dev")
    out = Path(out_dir)
    # renders core/, shell/ and the MAVLink headers (and the SITL binary)
    build_firmware(spec, out, numeric=numeric, signing_key=signing_key)
    p = next(out.glob("shell/*_fc_main.c")).name.split("_fc_main.c")[0]
    ctx = {"p": p, "P": p.upper(), "spec_hash": spec.hash}
    (out / "fuzz").mkdir(exist_ok=True)
    harness = out / "fuzz" / f"{p}_fuzz_mavlink.c"
    harness.write_text(render(RenderJob("fuzz/fuzz_mavlink.c.j2", harness.name), ctx))
    exe = out / f"{p}_fuzz_mavlink"
    cores = sorted(str(f) for f in (out / "core").glob("*.c"))
    cmd = [
        tc.cc,
        *SHELL_WARNINGS,
        tc.opt,
        *tc.cflags,
        f"-I{out / 'core'}",
        f"-I{out / 'shell'}",
        "-isystem",
        str(out / "mavlink"),
        *cores,
        str(harness),
        "-o",
        str(exe),
        "-lm",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"fuzzer build failed:\n{' '.join(cmd)}\n{r.stderr}")
    return exe


def _record(msg, m):
    """One structured record of the harness: [len][id lo][id hi][sysid][payload]."""
    raw = msg.pack(m)
    length = raw[1]
    payload = raw[10 : 10 + length]
    return bytes([length, msg.id & 0xFF, (msg.id >> 8) & 0xFF, 255]) + payload


#: a persistence record's header (``firmware_templates/shell/fc/storage.c.j2``): magic, version,
#: parameter count, sequence number, the spec hash's first 8 bytes, the signing time; then the
#: parameters (float32 each) and the CRC of all that (X.25)
STORE_HEADER = struct.Struct("<IHHI8sQ")
STORE_MAGIC = 0x5347514C


def storage_record(spec, seq, signing_ts=0, values=None):
    """The persistence record the firmware of ``spec`` stores: the default parameters, or those of
    ``values`` (``{name: value}``), in the layout of ``firmware_templates/shell/fc/storage.c.j2``."""
    from codegen.params import parameters

    params = parameters(spec)
    body = STORE_HEADER.pack(STORE_MAGIC, 1, len(params), seq, bytes.fromhex(spec.hash[:16]), signing_ts)
    values = values or {}
    body += struct.pack(f"<{len(params)}f", *(values.get(q.name, q.default) for q in params))
    return body + struct.pack("<H", mav.x25crc(body).crc)


def read_storage_record(spec, data):
    """``(seq, {name: value})`` of the persistence record at the start of ``data`` (the layout of
    :func:`storage_record`), or None unless it is a whole record of ``spec``'s parameters whose
    CRC holds."""
    from codegen.params import parameters

    params = parameters(spec)
    n = STORE_HEADER.size + 4 * len(params)
    if len(data) < n + 2 or struct.unpack_from("<H", data, n)[0] != mav.x25crc(data[:n]).crc:
        return None
    magic, _version, count, seq, _hash, _signing_ts = STORE_HEADER.unpack_from(data)
    if magic != STORE_MAGIC or count != len(params):
        return None
    values = struct.unpack_from(f"<{len(params)}f", data, STORE_HEADER.size)
    return seq, dict(zip((q.name for q in params), values, strict=True))


def _storage_seed(slot0, slot1):
    """A storage-mode input of the harness: both slots' contents."""
    return b"\x04" + len(slot0).to_bytes(2, "little") + slot0 + slot1


def seed_corpus(directory, signing_key=None, spec=None):
    """Seeds: well-formed records of every message the firmware handles, and raw frames (signed
    with ``signing_key`` too, when given, so the fuzzer starts inside the signed path). With the
    ``spec`` the harness was built from: a gain set for that build and a query (TUNNEL), and
    storage slots holding its records (two of them, one cut short, one with a wrong CRC)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    msgs = [
        mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0x07, [0.98, 0.2, 0.0, 0.0], 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, 511, 0, 30, 20000, 0, 0, 0, 0, 0),
        mav.MAVLink_param_request_list_message(1, 1),
        mav.MAVLink_param_request_read_message(1, 1, b"SR_IMU", -1),
        mav.MAVLink_param_set_message(1, 1, b"FS_GCS_T", 3.0, 9),
        mav.MAVLink_hil_sensor_message(8000, 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 0, 0, 0, 0, 0x1FFF, 0),
    ]
    if spec is not None:
        from codegen import tune
        from codegen.design import design
        from codegen.estimator import design_ekf
        from codegen.fixedpoint.quantize import quantize

        gains = tune.compiled_set(quantize(design(spec), design_ekf(spec)), spec, "fixed")
        for payload in (tune.pack_set(spec.hash, gains), tune.pack_query()):
            msgs.append(
                mav.MAVLink_tunnel_message(
                    1, 1, tune.LAYOUT["payload_type"], len(payload), payload + bytes(128 - len(payload))
                )
            )
        a, b = storage_record(spec, 7, 10**11), storage_record(spec, 8, 2 * 10**11)
        bad = bytearray(b)
        bad[-1] ^= 0xFF
        for i, slots in enumerate(((a, b), (b, a), (a, b[:-5]), (bytes(bad), a), (b"", b""))):
            (d / f"storage_{i}").write_bytes(_storage_seed(*slots))
    for i, msg in enumerate(msgs):
        (d / f"record_{i}").write_bytes(b"\x01" + _record(msg, m))
        (d / f"raw_gcs_{i}").write_bytes(b"\x02" + msg.pack(m))
    (d / "records_all").write_bytes(b"\x01" + b"".join(_record(x, m) for x in msgs))
    if signing_key is not None:
        signer = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        signer.signing.secret_key = bytes(signing_key)
        signer.signing.sign_outgoing = True
        signer.signing.timestamp = 1  # the harness's board has no clock: any later timestamp is new
        for i, msg in enumerate(msgs):
            (d / f"signed_gcs_{i}").write_bytes(b"\x02" + msg.pack(signer))
    return d


def run_fuzzer(exe, seconds, corpus, artifacts, extra=(), *, runs=None):
    """Run for ``seconds``, or for ``runs`` inputs when that is given (the same work on any machine,
    as a test wants); returns ``(returncode, {stat: value}, output tail)``."""
    Path(artifacts).mkdir(parents=True, exist_ok=True)
    budget = f"-runs={int(runs)}" if runs is not None else f"-max_total_time={int(seconds)}"
    cmd = [
        str(exe),
        budget,
        "-print_final_stats=1",
        "-max_len=600",
        f"-artifact_prefix={artifacts}/",
        str(corpus),
        *extra,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=None if seconds is None else seconds + 120)
    stats = {k: int(v) for k, v in re.findall(r"stat::(\w+):\s+(\d+)", r.stderr)}
    return r.returncode, stats, r.stderr[-3000:]
