"""Hostile input: malformed MAVLink frames at the firmware's ground-station port during a lockstep
flight, and the firmware built with AddressSanitizer and UndefinedBehaviorSanitizer."""

import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hil.build import build_firmware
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
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    corpus = list(malformed_corpus().values())
    out = []
    for k in range(500):
        if hostile and k % 10 == 5:
            peer.sendto(corpus[(k // 10) % len(corpus)], ("127.0.0.1", sim.firmware_gcs_port()))
        cmd = sim._exchange(plant)  # each HIL_SENSOR must still be answered
        out.append(cmd)
        plant.step(cmd)
    peer.close()
    sim.drain()
    return np.array(out), plant


@pytest.mark.parametrize("sanitized", [False, True])
def test_malformed_frames_change_nothing_and_the_loop_keeps_running(default_spec, tmp_path, sanitized):
    exe = build_firmware(default_spec, tmp_path / "fw", toolchain="sanitizers" if sanitized else None)
    with MavlinkSitl(exe) as sim:
        clean, _ = _fly(sim, default_spec, hostile=False)
    with MavlinkSitl(exe) as sim:
        dirty, plant = _fly(sim, default_spec, hostile=True)
        texts = [m.text for m in sim.telemetry if m.get_type() == "STATUSTEXT"]
        armed = [m for m in sim.telemetry if m.get_type() == "HEARTBEAT"][-1].base_mode & 128
    assert sim.proc.returncode == 0, sim.stderr()  # ended by itself when the simulator closed: no crash
    np.testing.assert_array_equal(dirty, clean)  # nothing in the corpus moved the rig
    assert armed and "set-point refused: quaternion not unit" in texts
    assert abs(plant.x[4] - 0.1) < 0.02
    if sanitized:
        err = sim.stderr()
        assert "runtime error" not in err and "AddressSanitizer" not in err and "LeakSanitizer" not in err, err


def test_the_sanitized_firmware_flies_a_scenario_with_zero_reports(default_spec, tmp_path):
    from hil.sim.scenarios import build, evaluate, metrics

    exe = build_firmware(default_spec, tmp_path / "fw", toolchain="sanitizers")
    sc = build(default_spec)["disturbance"]
    with MavlinkSitl(exe) as sim:
        tr = sim.run(default_spec, sc.duration, sc.reference, sc.plant, sc.x0)
    assert evaluate(sc, {"game": metrics(sc, tr, default_spec.control.Ts)}) == []
    assert sim.proc.returncode == 0 and sim.stderr() == "", sim.stderr()
