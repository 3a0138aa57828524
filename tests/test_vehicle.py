"""What a ground station expects of an autopilot, asked over MAVLink of the SITL firmware: modes
in HEARTBEAT and their selection, AUTOPILOT_VERSION on request, honest SYS_STATUS sensor bits,
COMMAND_ACK to the sender, COMMAND_INT, PING, TIMESYNC, MAVLink FTP refused at once, PARAM_ERROR,
and the preflight calibration."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from codegen.modes import MODES, mode_of
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import Plant, PlantOptions

STANDBY, ATTITUDE, LEVEL_HOLD, FAILSAFE = (m.custom_mode for m in MODES)


def _steps(sim, plant, n, heartbeat_every=None):
    for k in range(n):
        if heartbeat_every and k % heartbeat_every == 0:
            sim.gcs_heartbeat()
        plant.step(sim.exchange(plant))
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
            m.command_long_send(
                1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
            )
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
    want = (
        mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
        | mav.MAV_SYS_STATUS_AHRS
        | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | mav.MAV_SYS_STATUS_PREARM_CHECK
        | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    )
    assert s.onboard_control_sensors_present == want
    assert s.onboard_control_sensors_enabled == want
    assert s.onboard_control_sensors_health == want | mav.MAV_SYS_STATUS_GEOFENCE  # no fence: none breached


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


def _command(sim, command, *params, target=(1, 1)):
    p = [*params, *[0.0] * (7 - len(params))]
    n0 = len(sim.telemetry)
    sim.link.mav.command_long_send(*target, command, 0, *p)
    return sim.await_gcs(
        lambda msg: msg.get_type() == "COMMAND_ACK" and msg.command == command and sim.telemetry.index(msg) >= n0
    )


def _mode(sim, plant):
    _steps(sim, plant, 260, heartbeat_every=250)  # a heartbeat goes out each firmware second
    return _last(sim, "HEARTBEAT").custom_mode


def test_modes_are_selected_by_do_set_mode_and_set_mode_and_gate_the_set_points(default_spec, firmware):
    plant = Plant(default_spec, PlantOptions(seed=25))
    px4 = {m.name: (m.custom_mode >> 16 & 0xFF, m.custom_mode >> 24) for m in MODES}
    with MavlinkSitl(firmware) as sim:
        sim.link._next_hb = math.inf
        _steps(sim, plant, 10)
        with pytest.raises(Exception, match="set-point refused: disarmed"):
            sim.set_attitude(0.0, 0.1, 0.0)  # standby takes no set-points
        sim.arm(True)
        assert mode_of(_mode(sim, plant)).name == "ATTITUDE"
        sim.set_attitude(0.0, 0.1, 0.0)
        # MAVSDK's form: PX4's main mode in param2, its sub mode in param3
        ack = _command(sim, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *px4["LEVEL_HOLD"])
        assert ack.result == mav.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
        assert _mode(sim, plant) == LEVEL_HOLD
        with pytest.raises(Exception, match="set-point refused: in LEVEL_HOLD; select ATTITUDE"):
            sim.set_attitude(0.0, 0.2, 0.0)
        _steps(sim, plant, 750, heartbeat_every=250)
        assert abs(plant.x[4]) < math.radians(2.0)  # level held, not the 0.1 rad set-point
        # MAVProxy's form: the whole custom_mode in param2
        ack = _command(sim, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(ATTITUDE))
        assert ack.result == mav.MAV_RESULT_ACCEPTED and _mode(sim, plant) == ATTITUDE
        sim.set_attitude(0.0, 0.1, 0.0)
        # the deprecated SET_MODE message, answered as DO_SET_MODE
        n0 = len(sim.telemetry)
        sim.link.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LEVEL_HOLD)
        ack = sim.await_gcs(lambda m: m.get_type() == "COMMAND_ACK" and sim.telemetry.index(m) >= n0)
        assert (ack.command, ack.result) == (mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_ACCEPTED)
        assert _mode(sim, plant) == LEVEL_HOLD
        for base, custom, why in [
            (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, STANDBY, "follow arming"),
            (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, FAILSAFE, "follow arming"),
            (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 7 << 16, "not a mode of this rig"),
            (mav.MAV_MODE_FLAG_SAFETY_ARMED, ATTITUDE, "only custom modes"),
        ]:
            ack = _command(sim, mav.MAV_CMD_DO_SET_MODE, base, float(custom))
            assert ack.result == mav.MAV_RESULT_DENIED
            assert any(why in m.text for m in sim.telemetry if m.get_type() == "STATUSTEXT")
        assert _mode(sim, plant) == LEVEL_HOLD  # nothing refused changed it
        for target in [(42, 1), (1, 99)]:  # addressed to another vehicle: ignored, unanswered
            sim.link.mav.command_long_send(
                *target,
                mav.MAV_CMD_DO_SET_MODE,
                0,
                mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                float(ATTITUDE),
                0,
                0,
                0,
                0,
                0,
            )
        sim.link.mav.set_mode_send(42, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ATTITUDE)
        assert _mode(sim, plant) == LEVEL_HOLD
        sim.arm(False)
        assert _mode(sim, plant) == STANDBY
        sim.arm(True)  # the selection survives disarming
        assert _mode(sim, plant) == LEVEL_HOLD


def test_an_unknown_or_out_of_range_parameter_gets_param_error(default_spec, firmware):
    plant = Plant(default_spec, PlantOptions(seed=26))
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 10)
        m = sim.link.mav
        m.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
        e = sim.await_gcs(lambda msg: msg.get_type() == "PARAM_ERROR")
        assert (e.param_id, e.param_index, e.error) == ("NO_SUCH_PARAM", -1, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
        assert (e.target_system, e.target_component) == (255, 190)
        m.param_request_read_send(1, 1, b"", 999)
        e = sim.await_gcs(lambda msg: msg.get_type() == "PARAM_ERROR" and msg.param_index == 999)
        assert e.error == mav.MAV_PARAM_ERROR_DOES_NOT_EXIST
        m.param_set_send(1, 1, b"SR_SERVO", 1e6, mav.MAV_PARAM_TYPE_REAL32)
        e = sim.await_gcs(lambda msg: msg.get_type() == "PARAM_ERROR" and msg.param_id == "SR_SERVO")
        assert e.error == mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE and e.param_index >= 0
        echo = sim.await_gcs(lambda msg: msg.get_type() == "PARAM_VALUE" and msg.param_id == "SR_SERVO")
        assert echo.param_value == 10.0  # and the value in force, for clients that read only the echo


def _attitude_error(sim, plant, seconds):
    """Mean estimated minus true roll and pitch (rad) over ``seconds`` of the resting rig."""
    err = []
    for k in range(round(seconds / plant.spec.control.Ts)):
        if k % 250 == 0:
            sim.gcs_heartbeat()
        plant.step(sim.exchange(plant))
        if k % 5 == 4:
            sim.drain()
            a = _last(sim, "ATTITUDE")
            err.append([a.roll - plant.x[3], a.pitch - plant.x[4]])
    return np.mean(err, axis=0)


def test_level_calibration_removes_the_accelerometer_bias_from_the_estimate(default_spec, firmware):
    """The plant's accelerometer carries a constant bias; after a gyro and level calibration of the
    resting rig the roll and pitch estimates lose the offset it caused."""
    bias = np.array(default_spec.sensors.accel.bias)
    plant = Plant(default_spec, PlantOptions(seed=27))
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 500)
        before = _attitude_error(sim, plant, 2.0)
        ack = _command(sim, mav.MAV_CMD_PREFLIGHT_CALIBRATION, 1, 0, 0, 0, 2)  # gyro and level
        assert ack.result == mav.MAV_RESULT_IN_PROGRESS
        with pytest.raises(Exception, match="refused"):
            sim.arm(True)  # not while calibrating
        _steps(sim, plant, round(2.5 / default_spec.control.Ts), heartbeat_every=250)
        acks = [a for a in sim.telemetry if a.get_type() == "COMMAND_ACK" and a.command == ack.command]
        assert acks[-1].result == mav.MAV_RESULT_ACCEPTED and acks[-1].progress == 100
        assert [a.progress for a in acks if a.result == mav.MAV_RESULT_IN_PROGRESS][-1] == 90
        cal = {m.param_id: m.param_value for m in sim.telemetry if m.get_type() == "PARAM_VALUE"}
        np.testing.assert_allclose([cal[f"CAL_ACC_{a}"] for a in "XYZ"], bias, atol=0.01)
        np.testing.assert_allclose([cal[f"CAL_GYRO_{a}"] for a in "XYZ"], default_spec.sensors.gyro.bias, atol=0.002)
        _steps(sim, plant, 500)  # the estimator settles on the corrected samples
        after = _attitude_error(sim, plant, 2.0)
    tilt = np.array([-bias[1], bias[0]]) / default_spec.sensors.gravity  # the roll and pitch a bias implies
    np.testing.assert_allclose(before, tilt, atol=0.3 * np.abs(tilt).max())
    assert np.all(np.abs(after) < 0.2 * np.abs(tilt).max()), (before, after)


@pytest.mark.parametrize(
    ("x0", "why"),
    [((0.3, 0, 0, 0, 0, 0), "the rig moved"), ((0, 0, 0, 0.3, 0, 0), "not level")],
)
def test_a_calibration_of_a_moving_or_tilted_rig_fails_and_changes_nothing(default_spec, firmware, x0, why):
    plant = Plant(default_spec, PlantOptions(seed=28), x0)
    with MavlinkSitl(firmware) as sim:
        _steps(sim, plant, 10)
        assert _command(sim, mav.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 2).result == mav.MAV_RESULT_IN_PROGRESS
        _steps(sim, plant, round(2.5 / default_spec.control.Ts))
        acks = [a for a in sim.telemetry if a.get_type() == "COMMAND_ACK" and a.result != mav.MAV_RESULT_IN_PROGRESS]
        assert acks[-1].result == mav.MAV_RESULT_FAILED
        assert any(f"calibration failed: {why}" == m.text for m in sim.telemetry if m.get_type() == "STATUSTEXT")
        assert not any(m.param_id.startswith("CAL_") for m in sim.telemetry if m.get_type() == "PARAM_VALUE")
        sim.arm(True)  # and the rig can be armed again
