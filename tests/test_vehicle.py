"""What a ground station expects of an autopilot, asked over MAVLink of the SITL firmware: modes
in HEARTBEAT, AUTOPILOT_VERSION on request, honest SYS_STATUS sensor bits, COMMAND_ACK to the
sender, COMMAND_INT, PING, TIMESYNC, and MAVLink FTP refused at once."""

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from hil.build import build_firmware
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import Plant, PlantOptions

STANDBY, ATTITUDE, LEVEL_HOLD, FAILSAFE = 1, 2, 3, 4


@pytest.fixture(scope="module")
def firmware(default_spec, tmp_path_factory):
    return build_firmware(default_spec, tmp_path_factory.mktemp("fw"))


def _steps(sim, plant, n, heartbeat_every=None):
    for k in range(n):
        if heartbeat_every and k % heartbeat_every == 0:
            sim.gcs_heartbeat()
        plant.step(sim._exchange(plant))
    sim.drain()


def _last(sim, kind):
    return [m for m in sim.telemetry if m.get_type() == kind][-1]


def test_heartbeat_reports_the_mode_and_the_state_through_the_failsafes(default_spec, firmware):
    plant = Plant(default_spec, PlantOptions(seed=21))
    with MavlinkSitl(firmware) as sim:
        sim.link._next_hb = math.inf  # only the heartbeats this test sends, on simulated time
        _steps(sim, plant, 300, heartbeat_every=250)
        hb = _last(sim, "HEARTBEAT")
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert (hb.custom_mode, hb.system_status) == (STANDBY, mav.MAV_STATE_STANDBY)
        sim.arm(True)
        _steps(sim, plant, 300, heartbeat_every=250)
        hb = _last(sim, "HEARTBEAT")
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert (hb.custom_mode, hb.system_status) == (ATTITUDE, mav.MAV_STATE_ACTIVE)
        _steps(sim, plant, int(7.0 / default_spec.control.Ts))  # the ground station falls silent
        hb = _last(sim, "HEARTBEAT")
        assert (hb.custom_mode, hb.system_status) == (LEVEL_HOLD, mav.MAV_STATE_CRITICAL)
        _steps(sim, plant, int(5.0 / default_spec.control.Ts))  # and stays silent: disarmed, latched
        hb = _last(sim, "HEARTBEAT")
        assert (hb.custom_mode, hb.system_status) == (FAILSAFE, mav.MAV_STATE_EMERGENCY)
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize("how", ["request_message", "capabilities"])
def test_autopilot_version_on_request_says_which_controller_is_flashed(default_spec, firmware, how):
    plant = Plant(default_spec, PlantOptions(seed=22))
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 10)
        m = sim.link.mav
        if how == "request_message":
            m.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                                0, 0)  # fmt: skip
        else:
            m.command_long_send(1, 1, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)
        v = sim.await_gcs(lambda msg: msg.get_type() == "AUTOPILOT_VERSION")
        ack = next(a for a in sim.telemetry if a.get_type() == "COMMAND_ACK")
    assert ack.result == mav.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    for bit in ("MAVLINK2", "PARAM_FLOAT", "COMMAND_INT", "SET_ATTITUDE_TARGET"):
        assert v.capabilities & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    assert bytes(v.flight_custom_version) == bytes.fromhex(default_spec.hash[:16])
    assert v.uid == int(default_spec.hash[:16], 16)
    assert v.flight_sw_version >> 8 == 0x000100  # 0.1.0


def test_sys_status_says_which_sensors_are_there_and_healthy(default_spec, firmware):
    plant = Plant(default_spec, PlantOptions(seed=23))
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 600)
        s = _last(sim, "SYS_STATUS")
    want = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)  # fmt: skip
    assert s.onboard_control_sensors_present == want
    assert s.onboard_control_sensors_enabled == want
    assert s.onboard_control_sensors_health == want


def test_command_int_ping_timesync_and_ftp_are_answered(default_spec, firmware):
    plant = Plant(default_spec, PlantOptions(seed=24))
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 10)
        m = sim.link.mav
        m.command_int_send(1, 1, 0, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = sim.await_gcs(lambda msg: msg.get_type() == "COMMAND_ACK")
        assert ack.command == mav.MAV_CMD_COMPONENT_ARM_DISARM and ack.result == mav.MAV_RESULT_ACCEPTED
        m.ping_send(123456, 77, 0, 0)
        pong = sim.await_gcs(lambda msg: msg.get_type() == "PING")
        assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456, 77, 255, 190)
        m.timesync_send(0, 987654321)
        ts = sim.await_gcs(lambda msg: msg.get_type() == "TIMESYNC")
        assert ts.ts1 == 987654321 and ts.tc1 > 0
        request = bytes([7, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0]) + b"@PARAM/param.pck"  # seq 7, OpenFileRO
        m.file_transfer_protocol_send(0, 1, 1, list(request.ljust(251, b"\0")))
        nak = sim.await_gcs(lambda msg: msg.get_type() == "FILE_TRANSFER_PROTOCOL")
        p = bytes(nak.payload)
        assert (p[0] | p[1] << 8, p[3], p[5], p[12]) == (8, 129, 4, 10)  # seq + 1, NAK, to OpenFileRO, FileNotFound
        assert (nak.target_system, nak.target_component) == (255, 190)
