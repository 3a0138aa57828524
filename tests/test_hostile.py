"""Hostile input: malformed MAVLink frames at the firmware's ground-station port during a lockstep
flight, the firmware built with AddressSanitizer and UndefinedBehaviorSanitizer, and what an
attacker without the key, or with the wrong address, tries on a signed rig."""

import hashlib
import math
import os
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav
from test_signing import _steps, _texts

from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import Plant, PlantOptions


def malformed_corpus():
    """Named byte strings a hostile or broken peer might send, each a whole UDP datagram."""
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    good_sp = mav.MAVLink_set_attitude_target_message(0, 1, 1, 0x07, [0.98, 0.2, 0.0, 0.0], 0, 0, 0, 0).pack(m)
    arm = mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m)
    corpus = {
        "bad_crc": good_sp[:-2] + bytes([good_sp[-2] ^ 0xFF, good_sp[-1]]),
        "truncated": good_sp[: len(good_sp) // 2],
        "length_too_long": good_sp[:1] + bytes([250]) + good_sp[2:],
        "length_zero": good_sp[:1] + bytes([0]) + good_sp[2:],
        "unknown_id": bytes([0xFD, 4, 0, 0, 7, 255, 190, 0x39, 0x30, 0x00, 1, 2, 3, 4, 0xAB, 0xCD]),
        "other_system_setpoint": mav.MAVLink_set_attitude_target_message(
            0, 42, 1, 0x07, [0.9, 0.43, 0, 0], 0, 0, 0, 0
        ).pack(m),
        "other_system_arm": mav.MAVLink_command_long_message(7, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(m),
        "nan_quaternion": mav.MAVLink_set_attitude_target_message(0, 1, 1, 0x07, [float("nan")] * 4, 0, 0, 0, 0).pack(
            m
        ),
        "zero_quaternion": mav.MAVLink_set_attitude_target_message(0, 1, 1, 0x07, [0.0] * 4, 0, 0, 0, 0).pack(m),
        "disarm_bad_param": mav.MAVLink_command_long_message(1, 1, 400, 0, 0.5, 0, 0, 0, 0, 0, 0).pack(m),
        "param_set_nan": mav.MAVLink_param_set_message(1, 1, b"SR_IMU", float("nan"), 9).pack(m),
        "param_set_unknown": mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9).pack(m),
        "param_read_bad_index": mav.MAVLink_param_request_read_message(1, 1, b"", 999).pack(m),
        "interval_negative": mav.MAVLink_command_long_message(1, 1, 511, 0, 30, -5, 0, 0, 0, 0, 0).pack(m),
        "mavlink1_frame": bytes([0xFE, 9, 0, 255, 190, 0]) + bytes(9) + b"\x00\x00",
        "garbage": bytes(range(256)) * 2,
        "magic_storm": bytes([0xFD]) * 300,
        "zeros": bytes(300),
    }
    corpus["two_frames_glued"] = corpus["bad_crc"] + arm[: len(arm) - 3]
    return corpus


def _fly(sim, spec, hostile, seed=6):
    plant = Plant(spec, PlantOptions(seed=seed))
    sim.arm(True)
    sim.set_attitude(0.0, 0.1, 0.0)
    corpus = list(malformed_corpus().values())
    out = []
    for k in range(500):
        if hostile and k % 10 == 5:  # from the ground station's own address: the firmware hears no other
            sim.send_as_gcs(corpus[(k // 10) % len(corpus)])
        cmd = sim.exchange(plant)  # each HIL_SENSOR must still be answered
        out.append(cmd)
        plant.step(cmd)
    sim.drain()
    return np.array(out), plant


@pytest.mark.parametrize("sanitized", [False, True])
def test_malformed_frames_change_nothing_and_the_loop_keeps_running(default_spec, built_firmware, sanitized):
    exe = built_firmware(default_spec, toolchain="sanitizers") if sanitized else built_firmware(default_spec)
    with MavlinkSitl(exe) as sim:
        clean, _ = _fly(sim, default_spec, hostile=False)
    with MavlinkSitl(exe) as sim:
        dirty, plant = _fly(sim, default_spec, hostile=True)
        texts = [m.text for m in sim.telemetry if m.get_type() == "STATUSTEXT"]
        armed = [m for m in sim.telemetry if m.get_type() == "HEARTBEAT"][-1].base_mode & 128
    assert sim.proc.returncode == 0, sim.stderr()  # ended by itself when the simulator closed: no crash
    np.testing.assert_array_equal(dirty, clean)  # nothing in the corpus moved the rig
    assert armed and "set-point refused: quaternion norm not 1" in texts
    assert abs(plant.x[4] - 0.1) < 0.02
    if sanitized:
        err = sim.stderr()
        assert "runtime error" not in err and "AddressSanitizer" not in err and "LeakSanitizer" not in err, err


def test_the_sanitized_firmware_flies_a_scenario_with_zero_reports(default_spec, built_firmware):
    from hil.sim.scenarios import build, evaluate, metrics

    exe = built_firmware(default_spec, toolchain="sanitizers")
    sc = build(default_spec)["disturbance"]
    with MavlinkSitl(exe) as sim:
        tr = sim.run(default_spec, sc.duration, sc.reference, sc.plant, sc.x0)
    assert evaluate(sc, {"game": metrics(sc, tr, default_spec.control.Ts)}) == []
    assert sim.proc.returncode == 0 and sim.stderr() == "", sim.stderr()


def _udp_local_addresses(port):
    """Local addresses (hex, as /proc/net/udp writes them) of the UDP sockets bound to ``port``."""
    out = set()
    for line in open("/proc/net/udp").readlines()[1:]:
        addr, hex_port = line.split()[1].split(":")
        if int(hex_port, 16) == port:
            out.add(addr)
    return out


def test_the_firmware_hears_its_ground_station_only_and_binds_to_loopback(default_spec, firmware):
    """An unsigned build: an ARM and a 20° set-point from another socket change nothing, and the
    firmware's ground-station socket is bound to 127.0.0.1, not every interface. A
    PARAM_REQUEST_LIST from there (14 bytes that draw 750 from the operator's ground station) is
    not answered, to it or anyone: the vehicle cannot be made to reflect a flood at a third party."""
    plant = Plant(default_spec, PlantOptions(seed=8))
    with MavlinkSitl(firmware) as sim:
        sim.gcs_heartbeat()
        _steps(sim, plant, 20)
        assert _udp_local_addresses(sim.firmware_gcs_port()) == {"0100007F"}
        m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for _ in range(5):
                peer.sendto(
                    mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m),
                    ("127.0.0.1", sim.firmware_gcs_port()),
                )
                peer.sendto(
                    mav.MAVLink_set_attitude_target_message(0, 1, 1, 0x07, [0.985, 0.0, 0.17, 0.0], 0, 0, 0, 0).pack(m),
                    ("127.0.0.1", sim.firmware_gcs_port()),
                )
                peer.sendto(
                    mav.MAVLink_param_request_list_message(1, 1).pack(m), ("127.0.0.1", sim.firmware_gcs_port())
                )
                _steps(sim, plant, 50)
            peer.setblocking(False)
            with pytest.raises(BlockingIOError):
                peer.recv(4096)
        finally:
            peer.close()
        assert not any(m.get_type() == "PARAM_VALUE" for m in sim.telemetry)
        assert "armed" not in _texts(sim)
        assert not any(m.get_type() == "COMMAND_ACK" for m in sim.telemetry)
        assert all(abs(m.q[2]) < 1e-6 for m in sim.telemetry if m.get_type() == "ATTITUDE_TARGET")


def test_three_byte_datagrams_do_not_make_a_signed_vehicle_deaf(default_spec, signed_firmware):
    """`fd ff 00` opens a frame of 255 bytes; a datagram is a unit, so the next datagram, a signed
    set-point or DISARM, is heard all the same (before, 1 in 10 was)."""
    from test_signing import KEY

    plant = Plant(default_spec, PlantOptions(seed=9))
    with MavlinkSitl(signed_firmware, signing_key=KEY) as sim:
        sim.gcs_heartbeat()
        _steps(sim, plant, 20)
        sim.arm(True)
        for k in range(10):
            sim.send_as_gcs(b"\xfd\xff\x00")
            echo = sim.set_attitude(0.0, 0.05 * (k % 2), 0.0)  # raises if the echo never comes
            assert abs(echo.q[2] - math.sin(0.025 * (k % 2))) < 1e-6
            _steps(sim, plant, 25)
        for arm in (False, True) * 5:
            sim.send_as_gcs(b"\xfd\xff\x00")
            sim.arm(arm)  # the COMMAND_ACK arrives: the command was heard


def test_a_false_start_byte_on_a_stream_costs_only_itself(default_spec, firmware):
    """On a byte stream (the simulator's TCP link, as on a serial line) a false start byte opens a
    255-byte frame that swallows the real ones after it; when its checksum fails, the parser scans
    again from the byte after it and finds every real frame."""
    from hil.sim.codec import SIM_COMPID, SIM_SYSID, ControlsReader, hil_sensor_frame
    from hil.sim.lockstep import plant_reading

    plant = Plant(default_spec, PlantOptions(seed=10))
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 5)
        t, gy, ac, mg, _ = plant_reading(plant)
        frames = [hil_sensor_frame(100 + k, SIM_SYSID, SIM_COMPID, t + 4000 * k, gy, ac, mg) for k in range(5)]
        sim.sim.sendall(b"\xfd\xff\x00" + b"".join(frames))
        answers, deadline, reader = [], time.monotonic() + 5.0, ControlsReader()
        while len(answers) < 5 and time.monotonic() < deadline:
            answers += [time_usec for time_usec, _, _ in reader.feed(sim.sim.recv(4096))]
        assert answers == [t + 4000 * k for k in range(5)]


def test_a_message_the_vehicle_does_not_take_is_dropped_and_the_frames_after_it_are_not(default_spec, firmware):
    """Well-formed frames of messages outside the parser's table (codegen/render/shell.py,
    TAKEN_MESSAGES) ahead of real ones on the simulator's byte stream. Each fails the vehicle's
    checksum, as a frame of an unknown dialect does, and is dropped; the start bytes and long
    lengths inside their payloads do not swallow the HIL_SENSOR frames after them."""
    from codegen.render.shell import TAKEN_MESSAGES
    from hil.sim.codec import SIM_COMPID, SIM_SYSID, ControlsReader, hil_sensor_frame
    from hil.sim.lockstep import plant_reading

    m = mav.MAVLink(None, srcSystem=SIM_SYSID, srcComponent=SIM_COMPID)
    untaken = [
        mav.MAVLink_statustext_message(6, b"\xfd\xff\x00\x00" * 12, 0, 0),
        mav.MAVLink_system_time_message(2**63 - 1, 0xFDFDFDFD),
        mav.MAVLink_debug_vect_message(b"\xfd\xf0\xfd\xf0", 1, 2.0, 3.0, 4.0),
    ]
    assert not {u.get_type() for u in untaken} & set(TAKEN_MESSAGES)
    plant = Plant(default_spec, PlantOptions(seed=10))
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 5)
        t, gy, ac, mg, _ = plant_reading(plant)
        frames = [hil_sensor_frame(100 + k, SIM_SYSID, SIM_COMPID, t + 4000 * k, gy, ac, mg) for k in range(3)]
        sim.sim.sendall(b"".join(u.pack(m) + f for u, f in zip(untaken, frames, strict=True)))
        answers, deadline, reader = [], time.monotonic() + 5.0, ControlsReader()
        while len(answers) < 3 and time.monotonic() < deadline:
            answers += [time_usec for time_usec, _, _ in reader.feed(sim.sim.recv(4096))]
        assert answers == [t + 4000 * k for k in range(3)]


@pytest.mark.parametrize("forgery", ["unsigned", "wrong key", "operator's stream, forged signature"])
def test_heartbeats_that_do_not_verify_do_not_hold_off_the_ground_station_failsafe(
    default_spec, signed_firmware, forgery
):
    """The operator is gone; someone without the key sends GCS heartbeats from the operator's
    address: unsigned, signed with another key, or carrying the operator's own stream (system,
    component, link id) and timestamp with forged signature bytes. On a signed vehicle none counts:
    level hold comes at FS_GCS_T all the same, and the signed forgeries are refused and reported."""
    from test_signing import KEY, REFUSED, packer

    plant = Plant(default_spec, PlantOptions(seed=11))
    m = packer(None if forgery == "unsigned" else hashlib.sha256(b"guess").digest(), ahead=1.0)
    with MavlinkSitl(signed_firmware, signing_key=KEY) as sim:
        sim.link._next_hb = math.inf  # only the heartbeats this test sends, on simulated time
        sim.gcs_heartbeat()
        _steps(sim, plant, 20)
        sim.arm(True)
        sim.set_attitude(0.0, 0.15, 0.0)
        for k in range(int(7.0 / default_spec.control.Ts)):
            if k % 60 == 0:
                frame = bytearray(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 4).pack(m))
                if forgery == "operator's stream, forged signature":
                    frame[-6:] = os.urandom(6)  # the 48-bit signature: anything but the key's
                sim.send_as_gcs(bytes(frame))
            plant.step(sim.exchange(plant))
        sim.drain()
        texts = _texts(sim)
        assert "failsafe: ground station lost, level hold" in texts
        assert (REFUSED + "0" in texts) == (forgery != "unsigned")


@pytest.mark.parametrize("where", ["system", "component"])
def test_messages_addressed_elsewhere_are_ignored(default_spec, firmware, where):
    """Every addressed message, to system 42 or to component 99 of system 1: nothing is changed,
    armed, steered or answered. Broadcast (0) is obeyed."""
    plant = Plant(default_spec, PlantOptions(seed=12))
    sys_id, comp = (42, 1) if where == "system" else (1, 99)
    with MavlinkSitl(firmware) as sim:
        sim.gcs_heartbeat()
        _steps(sim, plant, 20)
        m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        n_values = sum(t.get_type() == "PARAM_VALUE" for t in sim.telemetry)
        q = [0.985, 0.0, 0.17, 0.0]
        for msg in (
            mav.MAVLink_param_set_message(sys_id, comp, b"SR_SERVO", 3.0, 9),
            mav.MAVLink_param_request_list_message(sys_id, comp),
            mav.MAVLink_param_request_read_message(sys_id, comp, b"SR_IMU", -1),
            mav.MAVLink_command_long_message(sys_id, comp, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            mav.MAVLink_set_attitude_target_message(0, sys_id, comp, 0x07, q, 0, 0, 0, 0),
        ):
            sim.send_as_gcs(msg.pack(m))
            _steps(sim, plant, 30)
        assert sum(t.get_type() == "PARAM_VALUE" for t in sim.telemetry) == n_values
        assert not any(t.get_type() == "COMMAND_ACK" for t in sim.telemetry) and "armed" not in _texts(sim)
        assert all(abs(t.q[2]) < 1e-6 for t in sim.telemetry if t.get_type() == "ATTITUDE_TARGET")
        sim.send_as_gcs(mav.MAVLink_param_request_read_message(0, 0, b"SR_IMU", -1).pack(m))  # broadcast
        _steps(sim, plant, 30)
        assert sum(t.get_type() == "PARAM_VALUE" for t in sim.telemetry) == n_values + 1


def test_signing_streams_are_evicted_oldest_first_and_only_by_the_key(default_spec, signed_firmware):
    """More signed streams than the table holds (16): each new one, correctly signed_firmware, takes the
    slot of the one seen least recently; bad signatures from new streams evict no one."""
    from test_signing import KEY, REFUSED, packer

    plant = Plant(default_spec, PlantOptions(seed=13))
    with MavlinkSitl(signed_firmware, signing_key=KEY) as sim:
        sim.gcs_heartbeat()
        _steps(sim, plant, 20)
        for link_id in range(1, 25):  # 24 new streams, each setting SR_SERVO to its link id
            sim.send_as_gcs(
                mav.MAVLink_param_set_message(1, 1, b"SR_SERVO", float(link_id % 20), 9).pack(
                    packer(KEY, link_id=link_id)
                )
            )
            _steps(sim, plant, 5)
        values = [t.param_value for t in sim.telemetry if t.get_type() == "PARAM_VALUE"]
        assert values[-24:] == [float(k % 20) for k in range(1, 25)]
        wrong = hashlib.sha256(b"guess").digest()
        for link_id in range(100, 130):  # a flood of new streams without the key
            sim.send_as_gcs(mav.MAVLink_param_set_message(1, 1, b"SR_SERVO", 1.0, 9).pack(packer(wrong, link_id)))
        _steps(sim, plant, 20)
        assert sum(t.startswith(REFUSED) for t in _texts(sim)) >= 5
        sim.arm(True)  # the operator's own stream (link 0) was kept


def test_a_forged_dashboard_session_token_is_refused_without_an_exception():
    """The page's websocket carries Bokeh's session token. Forged ones (bad base64, a payload of
    the wrong type, no expiry, no signature) made Bokeh raise into the server's log (TypeError,
    binascii.Error, ProtocolError). Sessions are signed by the ground station's process now, and
    a token that is not one of its own is refused by closing the socket, with nothing logged."""
    import base64
    import json
    import subprocess
    import sys

    from tornado.httpclient import HTTPRequest
    from tornado.ioloop import IOLoop
    from tornado.websocket import websocket_connect

    from conftest import free_port

    web = free_port(socket.SOCK_STREAM)
    gcs = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "gcs",
            "--connect",
            f"udpin:127.0.0.1:{free_port()}",
            "--web",
            f"127.0.0.1:{web}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        while not (line := gcs.stderr.readline()).startswith("dashboard: "):
            assert line, "the ground station ended before it served the page"

        def b64(obj):
            return base64.urlsafe_b64encode(json.dumps(obj).encode()).decode().rstrip("=")

        forged = [
            "AAAAA",
            b64(5),
            b64({"session_id": "x"}),
            b64({"session_id": "x", "session_expiry": 2e9}) + ".AAAA",
            "a.b.c",
        ]

        async def answer(token):
            req = HTTPRequest(
                f"ws://127.0.0.1:{web}/ws",
                headers={"Sec-WebSocket-Protocol": f"bokeh, {token}", "Origin": f"http://127.0.0.1:{web}"},
            )
            conn = await websocket_connect(req)
            return await conn.read_message(), conn.close_code

        answers = [IOLoop.current().run_sync(lambda t=t: answer(t)) for t in forged]
    finally:
        gcs.terminate()
        _, err = gcs.communicate(timeout=20)
    assert answers == [(None, 1008)] * len(forged)  # closed: "invalid session token", no session opened
    assert "Traceback" not in err and "Error" not in err and "Uncaught" not in err, err
