"""MAVLink 2 signing end to end: a signed firmware, a signed ground station, and the messages a
wrong key, no key or a replay sends, all refused and reported."""

import hashlib
import socket
import time

import numpy as np
import pytest

from codegen.errors import LqigdgError
from groundstation.signing import load_key
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import Plant, PlantOptions

from conftest import SIGNING_KEY, free_port, live_sitl_process

KEY = SIGNING_KEY
REFUSED = "refused, unsigned or bad signature: msg "


def test_keys_from_a_passphrase_or_a_file(tmp_path):
    # SHA-256 of "abc" (FIPS 180-2, appendix B.1)
    assert load_key(passphrase="abc").hex() == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    raw = tmp_path / "k.bin"
    raw.write_bytes(bytes(range(32)))
    assert load_key(raw) == bytes(range(32))
    hexf = tmp_path / "k.hex"
    hexf.write_text(bytes(range(32)).hex().upper() + "\n")
    assert load_key(hexf) == bytes(range(32))
    bad = tmp_path / "short"
    bad.write_text("abcd")
    with pytest.raises(LqigdgError, match="neither 32 raw bytes nor 64 hex digits"):
        load_key(bad)
    with pytest.raises(LqigdgError, match="not both"):
        load_key(raw, passphrase="x")
    assert load_key() is None


def _steps(sim, plant, n):
    for _ in range(n):
        plant.step(sim.exchange(plant))
    sim.drain()


def _texts(sim):
    return [m.text for m in sim.telemetry if m.get_type() == "STATUSTEXT"]


def _armed(sim):
    return bool([m for m in sim.telemetry if m.get_type() == "HEARTBEAT"][-1].base_mode & 128)


def test_the_signed_ground_station_flies_and_the_vehicle_signs(default_spec, signed_firmware, tmp_path):
    tlog = tmp_path / "signed.tlog"
    with MavlinkSitl(signed_firmware, signing_key=KEY, tlog=tlog) as sim:
        tr = sim.run(default_spec, 3.0, lambda t: np.array([0.0, 0.1, 0.0]), PlantOptions(seed=1))
        assert sim.link.stats.bad_signature == 0
    assert abs(tr.truth[-1, 4] - 0.1) < 0.01 and not any(REFUSED in t for t in _texts(sim))
    raw = tlog.read_bytes()
    frames, i = [], 0
    while i < len(raw):  # 8-byte timestamp, then a MAVLink 2 frame: flag 0x01 in byte 2 marks it signed
        frame = raw[i + 8 :]
        n = 12 + frame[1] + (13 if frame[2] & 1 else 0)
        frames.append(frame[:n])
        i += 8 + n
    assert len(frames) > 100 and all(f[0] == 0xFD and f[2] & 1 for f in frames)  # both directions signed


def packer(key=None, link_id=0, system=255, component=190, ahead=0.0):
    """A MAVLink 2 packer that signs with ``key`` on ``link_id`` (or does not sign), its clock now
    (or ``ahead`` seconds ahead)."""
    from pymavlink.dialects.v20 import common as mav

    m = mav.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        m.signing.secret_key = bytes(key)
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = int((time.time() + ahead - 1420070400) * 100000)
    return m


@pytest.mark.parametrize("intruder_key", [hashlib.sha256(b"wrong").digest(), None])
def test_a_wrong_key_or_no_key_cannot_arm_or_steer(default_spec, signed_firmware, intruder_key):
    """The intruder even spoofs the operator's address (the firmware hears no other): the
    signature alone refuses it."""
    from pymavlink.dialects.v20 import common as mav

    plant = Plant(default_spec, PlantOptions(seed=2))
    with MavlinkSitl(signed_firmware, signing_key=KEY) as sim:
        sim.gcs_heartbeat()
        _steps(sim, plant, 10)
        m = packer(intruder_key)
        for msg in (
            mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),  # refused when signed wrongly, dropped if unsigned
            mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),  # arm
            mav.MAVLink_set_attitude_target_message(0, 1, 1, 0x07, [0.9, 0.43, 0.0, 0.0], 0, 0, 0, 0),
            mav.MAVLink_param_set_message(1, 1, b"FS_GCS_T", 0.0, 9),
        ):  # switch a failsafe off
            sim.send_as_gcs(msg.pack(m))
        _steps(sim, plant, 300)
        refused = [t for t in _texts(sim) if t.startswith(REFUSED)]
        heartbeat = [REFUSED + "0"] if intruder_key is not None else []
        # HEARTBEAT, PARAM_SET, COMMAND_LONG, SET_ATTITUDE_TARGET
        assert sorted(refused) == sorted([*heartbeat, REFUSED + "23", REFUSED + "76", REFUSED + "82"])
        assert not _armed(sim) and "armed" not in _texts(sim)
        assert [m for m in sim.telemetry if m.get_type() == "SYS_STATUS"][-1].errors_count3 == 3 + len(heartbeat)
        sim.arm(True)  # the owner's signed command still works
        sim.drain()
        assert _armed(sim) or "armed" in _texts(sim)


@pytest.mark.parametrize("intruder_key", [hashlib.sha256(b"wrong").digest(), None])
def test_a_key_less_parameter_request_is_refused_not_answered(default_spec, signed_firmware, intruder_key):
    """PARAM_REQUEST_LIST and _READ without the key: 14 bytes in would have drawn every parameter
    out (about 54 times the bytes); on a signed build they are refused like any other message."""
    from pymavlink.dialects.v20 import common as mav

    plant = Plant(default_spec, PlantOptions(seed=2))
    with MavlinkSitl(signed_firmware, signing_key=KEY) as sim:
        sim.gcs_heartbeat()
        _steps(sim, plant, 10)
        n_values = sum(m.get_type() == "PARAM_VALUE" for m in sim.telemetry)
        m = packer(intruder_key)
        sim.send_as_gcs(mav.MAVLink_param_request_list_message(1, 1).pack(m))
        sim.send_as_gcs(mav.MAVLink_param_request_read_message(1, 1, b"SR_IMU", -1).pack(m))
        sim.await_gcs(lambda msg: msg.get_type() == "STATUSTEXT" and msg.text == REFUSED + "20")  # both heard
        _steps(sim, plant, 100)
        assert sum(m.get_type() == "PARAM_VALUE" for m in sim.telemetry) == n_values
        assert {REFUSED + "21", REFUSED + "20"} <= set(_texts(sim))
        sim.link.mav.param_request_read_send(1, 1, b"SR_IMU", -1)  # the operator's signed request is answered
        sim.await_gcs(lambda msg: msg.get_type() == "PARAM_VALUE")
        assert sum(m.get_type() == "PARAM_VALUE" for m in sim.telemetry) == n_values + 1


def test_a_replayed_signed_set_point_is_refused(default_spec, signed_firmware):
    plant = Plant(default_spec, PlantOptions(seed=3))
    with MavlinkSitl(signed_firmware, signing_key=KEY) as sim:
        sent = []
        sim.link.mav.set_send_callback(lambda msg, *_: sent.append(bytes(msg.get_msgbuf())))
        sim.arm(True)
        sim.set_attitude(0.0, 0.15, 0.0)
        captured = next(b for b in sent if b[7:10] == bytes([82, 0, 0]))  # SET_ATTITUDE_TARGET, msg id 82
        sim.set_attitude(0.0, 0.0, 0.0)
        _steps(sim, plant, 100)
        n_targets = sum(m.get_type() == "ATTITUDE_TARGET" for m in sim.telemetry)
        sim.send_as_gcs(captured)  # the same bytes, a second time
        _steps(sim, plant, 250)
        assert REFUSED + "82" in _texts(sim)
        echoed = [m for m in sim.telemetry if m.get_type() == "ATTITUDE_TARGET"][n_targets:]
        assert echoed and all(abs(m.q[2]) < 1e-6 for m in echoed)  # the reference stayed level
        assert abs(plant.x[4]) < 0.02


def test_operator_commands_with_the_passphrase_and_a_wrong_one_sees_nothing(tmp_path):
    """`lqigdg sitl --live --passphrase` and `lqigdg gcs --no-web --passphrase`: the same passphrase
    flies a step; a wrong one gets no vehicle at all (its signatures fail both ways)."""
    import subprocess
    import sys

    def session(passphrase, seconds):
        """The SITL and the ground station of one passphrase, both started: they fly in real time."""
        port = free_port(socket.SOCK_DGRAM)
        sitl = live_sitl_process(str(seconds), "--gcs", f"127.0.0.1:{port}", "--passphrase", "rig bench 3")
        gcs = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "gcs",
                "--no-web",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--passphrase",
                passphrase,
                "--profile",
                "step",
                "--axes",
                "pitch",
                "--amplitude",
                "8",
                "--duration",
                "4",
                "--arm",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        return sitl, gcs

    def ended(sitl, gcs):
        gcs_out, gcs_err = gcs.communicate(timeout=60)
        out, _ = sitl.communicate(timeout=60)
        return gcs.returncode, gcs_out, gcs_err, out

    # the two sessions fly at once, each on its own port: neither hears the other
    right, wrong = session("rig bench 3", 7), session("guess", 12)
    code, gcs_out, gcs_err, sitl_out = ended(*right)
    assert code == 0, gcs_err
    assert "dropped for a missing or wrong signature: 0" in gcs_out and "event: armed" in gcs_out
    assert abs(float(sitl_out.split("pitch ")[1].split("°")[0]) - 8.0) < 1.5
    code, gcs_out, gcs_err, sitl_out = ended(*wrong)
    assert code == 1 and "no vehicle heartbeat" in gcs_err
    assert abs(float(sitl_out.split("pitch ")[1].split("°")[0])) < 0.5  # nothing moved


def test_one_forged_frame_does_not_blind_the_signed_ground_station(default_spec, signed_firmware):
    """A frame with the vehicle's ids, a bad signature and a timestamp a year ahead: the ground
    station verifies before it advances the stream's clock, so the vehicle's frames keep coming
    (with pymavlink 2.4.50's own check, none did for 20 s, then "link lost")."""
    from pymavlink.dialects.v20 import common as mav

    plant = Plant(default_spec, PlantOptions(seed=4))
    with MavlinkSitl(signed_firmware, signing_key=KEY) as sim:
        sim.gcs_heartbeat()
        _steps(sim, plant, 50)
        forger = packer(hashlib.sha256(b"forger").digest(), system=1, component=1, ahead=365 * 86400.0)
        forged = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(forger)
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # off the path: the kernel drops it
        peer.sendto(forged, ("127.0.0.1", sim.gcs_port))
        peer.close()
        # on the path (the frame arrives as if from the vehicle's address): the parser itself
        bad = sim.link.mav.parse_buffer(bytearray(forged)) or []
        assert [m.get_type() for m in bad] == ["BAD_DATA"]
        _steps(sim, plant, 10)
        n = len(sim.telemetry)
        _steps(sim, plant, 500)  # 2 s of vehicle time: about 100 ATTITUDE and 2 HEARTBEAT
        assert sum(m.get_type() == "ATTITUDE" for m in sim.telemetry[n:]) > 80
