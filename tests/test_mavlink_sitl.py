"""The SITL firmware over real sockets: lockstep, streams, commands and the parameter protocol."""

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from codegen.params import parameters
from hil.build import build_firmware
from hil.sim.inprocess import build_core, run
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import PlantOptions
from hil.sim.scenarios import build

from conftest import free_port

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture()
def sim(firmware):
    with MavlinkSitl(firmware) as s:
        yield s


def test_mavlink_headers_are_generated_not_vendored(firmware):
    assert (firmware.parent / "mavlink" / "common" / "mavlink_msg_hil_sensor.h").exists()
    tracked = [p for p in ROOT.rglob("mavlink_msg_*.h") if ".venv" not in p.parts and "out" not in p.parts]
    assert tracked == []


def test_mavlink_lockstep_flies_exactly_like_the_in_process_loop(default_spec, firmware):
    sc = build(default_spec)["level"]
    with MavlinkSitl(firmware) as s:
        a = s.run(default_spec, 3.0, sc.reference, sc.plant, sc.x0)
        telemetry = list(s.telemetry)
    b = run(default_spec, build_core(default_spec), 3.0, sc.reference, sc.plant, sc.x0)
    np.testing.assert_array_equal(a.truth, b.truth)
    np.testing.assert_array_equal(a.rotor, b.rotor)
    counts = {}
    for m in telemetry:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["HEARTBEAT"] in (3, 4)  # 1 Hz of firmware time over 3 s
    assert 140 <= counts["ATTITUDE"] <= 151 and 140 <= counts["HIGHRES_IMU"] <= 151  # 50 Hz
    assert 28 <= counts["SERVO_OUTPUT_RAW"] <= 31  # 10 Hz
    assert counts["SYS_STATUS"] >= 3
    assert any(m.get_type() == "STATUSTEXT" and m.text == "armed" for m in telemetry)
    hb = [m for m in telemetry if m.get_type() == "HEARTBEAT"][-1]
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.type == mav.MAV_TYPE_QUADROTOR


def test_the_compiled_lockstep_flies_exactly_like_the_exchange_by_exchange_loop(default_spec, firmware):
    """The square scenario (set-point changes mid-run): truth, commands and moments bit-identical;
    the compiled run's estimate is the telemetry the firmware sent, held by its timestamps."""
    from hil.sim.telemetry_samples import held

    sc = build(default_spec)["square"]
    runs = {}
    for compiled in (False, True):
        with MavlinkSitl(firmware) as s:
            first = len(s.telemetry)
            runs[compiled] = s.run(default_spec, 6.0, sc.reference, sc.plant, sc.x0, compiled=compiled)
            decoded = s.telemetry[first:]
    a, b = runs[False], runs[True]
    assert len(np.unique(b.reference, axis=0)) >= 2  # the run crossed a set-point change
    for k in ("t", "truth", "rotor", "u", "disturbance", "reference"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    att = [
        (m.time_boot_ms * 1000, (m.rollspeed, m.pitchspeed, m.yawspeed, m.roll, m.pitch, m.yaw))
        for m in decoded
        if m.get_type() == "ATTITUDE"
    ]
    itg = [(m.time_usec, (m.x, m.y, m.z)) for m in decoded if m.get_type() == "DEBUG_VECT" and m.name == "INTEG"]
    est, integ = held(att, itg, np.rint(b.t * 1e6).astype(np.int64) + 1)
    np.testing.assert_array_equal(b.estimate, est)
    np.testing.assert_array_equal(b.integ, integ)
    assert np.abs(b.estimate[50:, 3:6] - b.truth[50:, 3:6]).max() < np.deg2rad(2)  # the estimate is the attitude
    # the exchange-by-exchange loop samples the same telemetry every 5 periods, so at most 5 periods late
    late = [np.abs(a.estimate[k, 3:6] - b.estimate[max(0, k - 5) : k + 1, 3:6]).min() for k in range(50, len(a.t))]
    assert max(late) < 1e-6


def test_disarmed_rotors_idle_and_arm_validation(sim, default_spec):
    p = default_spec.sensors
    g = np.array([0, 0, -p.gravity])
    for k in range(5):
        cmd = sim.step(1 + k * 4000, np.zeros(3), g, np.array(p.mag.field_ned))
        assert np.all(cmd == 0.0)  # disarmed: idle
    sim.send_gcs(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.5, 0, 0, 0, 0, 0, 0))
    ack = sim.await_gcs(lambda m: m.get_type() == "COMMAND_ACK")
    assert ack.result == mav.MAV_RESULT_DENIED
    sim.arm(True)
    cmd = sim.step(1 + 5 * 4000, np.zeros(3), g, np.array(p.mag.field_ned))
    assert np.all(cmd > 0.2)


def _params(sim, n):
    sim.send_gcs(mav.MAVLink_param_request_list_message(1, 1))
    got = {}
    while len(got) < n:
        m = sim.await_gcs(lambda m: m.get_type() == "PARAM_VALUE")
        got[m.param_id] = m
    return got


def test_parameter_protocol_lists_sets_and_refuses(sim, default_spec):
    table = parameters(default_spec)
    params = _params(sim, len(table))
    assert set(params) == {q.name for q in table}
    assert all(m.param_count == len(table) for m in params.values())
    sim.send_gcs(mav.MAVLink_param_set_message(1, 1, b"ATT_LIM_ROLL", 30.0, mav.MAV_PARAM_TYPE_REAL32))
    echo = sim.await_gcs(lambda m: m.get_type() == "PARAM_VALUE")
    assert echo.param_id == "ATT_LIM_ROLL" and echo.param_value == 30.0
    sim.send_gcs(mav.MAVLink_param_set_message(1, 1, b"ATT_LIM_ROLL", 500.0, mav.MAV_PARAM_TYPE_REAL32))
    refusal = sim.await_gcs(lambda m: m.get_type() == "STATUSTEXT")
    assert "refused" in refusal.text
    echo = sim.await_gcs(lambda m: m.get_type() == "PARAM_VALUE")
    assert echo.param_value == 30.0  # the old value is still in force
    sim.send_gcs(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32))
    assert "unknown" in sim.await_gcs(lambda m: m.get_type() == "STATUSTEXT").text
    sim.send_gcs(mav.MAVLink_param_request_read_message(1, 1, b"SR_IMU", -1))
    assert sim.await_gcs(lambda m: m.get_type() == "PARAM_VALUE").param_id == "SR_IMU"


def test_set_points_are_clamped_to_the_rig_and_reported(sim):
    sim.arm(True)  # set-points are taken in attitude mode only
    sim.send_gcs(mav.MAVLink_param_set_message(1, 1, b"ATT_LIM_PITCH", 20.0, mav.MAV_PARAM_TYPE_REAL32))
    sim.await_gcs(lambda m: m.get_type() == "PARAM_VALUE")
    echo = sim.set_attitude(0.0, np.deg2rad(45.0), 0.0)
    q = echo.q
    pitch = np.arcsin(2 * (q[0] * q[2] - q[3] * q[1]))
    assert np.rad2deg(pitch) == pytest.approx(20.0, abs=1e-3)
    assert any(m.get_type() == "STATUSTEXT" and "clamped" in m.text for m in sim.telemetry)
    sim.send_gcs(mav.MAVLink_set_attitude_target_message(0, 1, 1, 0x07, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.0))
    assert "quaternion norm not 1" in sim.await_gcs(lambda m: m.get_type() == "STATUSTEXT").text


@pytest.mark.parametrize(
    ("scale", "type_mask", "flown"),
    [(1.0, 0x07, True), (1.005, 0x07, True), (0.6, 0x07, False), (1.4, 0x07, False), (1.0, 0x87, False)],
)
def test_a_set_point_is_flown_only_when_its_attitude_is_meant(sim, scale, type_mask, flown):
    """A quaternion off unit by rounding (|q| = 1.005) is normalised and flown; one of norm 0.6 or
    1.4 is a broken sender's and is refused, as is a set-point whose type_mask says to ignore the
    attitude (ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, 128): this vehicle flies attitude only.
    Each is answered by the echo of what is in force."""
    from groundstation.attitude import euler_to_quaternion

    sim.arm(True)
    q = [scale * c for c in euler_to_quaternion(0.0, np.deg2rad(8.0), 0.0)]
    sim.send_gcs(mav.MAVLink_set_attitude_target_message(0, 1, 1, type_mask, q, 0, 0, 0, 0.5))
    echo = sim.await_gcs(lambda m: m.get_type() == "ATTITUDE_TARGET")  # no step flown: the echo alone
    pitch = np.rad2deg(np.arcsin(2 * (echo.q[0] * echo.q[2] - echo.q[3] * echo.q[1])))
    assert pitch == pytest.approx(8.0 if flown else 0.0, abs=1e-3)
    texts = [m.text for m in sim.telemetry if m.get_type() == "STATUSTEXT"]
    reason = "type_mask ignores attitude" if type_mask & 128 else "quaternion norm not 1"
    assert any(reason in t for t in texts) is not flown


def test_a_set_point_comes_back_as_it_was_sent(sim):
    """The firmware's attitude conversions, quaternion to Euler angles and back (by the core's sin,
    cos and atan2 in the fixed build): set-points across the rig's range echo within 1e-6 rad."""
    from groundstation.attitude import quaternion_to_euler

    sim.arm(True)
    for att in [(0.3, -0.2, 2.5), (-0.45, 0.1, -3.1), (0.0, 0.0, 0.0), (0.12, 0.45, -1.0), (-0.2, -0.4, 3.1)]:
        echo = sim.set_attitude(*att)
        assert np.ravel(quaternion_to_euler(*echo.q)).tolist() == pytest.approx(att, abs=1e-6)


def test_message_interval_switches_a_stream_off(sim, default_spec):
    sim.arm(True)
    p = default_spec.sensors
    g, field = np.array([0, 0, -p.gravity]), np.array(p.mag.field_ned)
    sim.send_gcs(
        mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_HIGHRES_IMU, -1, 0, 0, 0, 0, 0
        )
    )
    assert sim.await_gcs(lambda m: m.get_type() == "COMMAND_ACK").result == mav.MAV_RESULT_ACCEPTED
    n0 = len(sim.telemetry)
    for k in range(100):
        sim.step(1 + k * 4000, np.zeros(3), g, field)
    sim.drain()
    kinds = {m.get_type() for m in sim.telemetry[n0:]}
    assert "ATTITUDE" in kinds and "HIGHRES_IMU" not in kinds


def test_teardown_leaves_no_process(firmware):
    s = MavlinkSitl(firmware)
    pid = s.proc.pid
    s.close()
    assert s.proc.poll() is not None
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()


def test_flights_at_once_take_cpus_no_other_flight_holds(monkeypatch):
    """Two flights at once (two threads here) run on two CPUs where there are two; a flight's CPU
    is free again once it is released, and the thread's affinity is what it was."""
    import os
    import threading

    from hil.sim import firmware_process

    cpus = sorted(os.sched_getaffinity(0))
    monkeypatch.setattr(
        firmware_process, "CPU_CLAIM", f"\0lqigdg-test-{os.getpid()}-cpu-{{cpu}}"
    )  # apart from real flights
    first = []
    other = threading.Thread(target=lambda: first.append(firmware_process.share_one_cpu()))
    other.start()
    other.join()
    a, b = first[0], firmware_process.share_one_cpu()
    try:
        assert a.held and os.sched_getaffinity(0) == {b.cpu}
        if len(cpus) > 1:
            assert b.held and b.cpu != a.cpu
        else:  # every CPU held: the process id's choice, shared
            assert not b.held and b.cpu == a.cpu
    finally:
        b.release()
        a.release()
    assert sorted(os.sched_getaffinity(0)) == cpus
    c = firmware_process.share_one_cpu()  # both released: the first choice is free again
    try:
        assert c.held and c.cpu == a.cpu
    finally:
        c.release()


def test_firmware_runs_the_lqr_baseline_too(default_spec, tmp_path):
    exe = build_firmware(default_spec, tmp_path, controller="lqr")
    with MavlinkSitl(exe) as s:
        tr = s.run(default_spec, 2.0, lambda t: np.zeros(3), PlantOptions(seed=1), (0, 0, 0, 0.1, 0, 0))
    assert abs(tr.truth[-1, 3]) < 0.1 * 0.5


def _firmware_pids(parent=None):
    """Pids of the SITL firmware processes running (those of ``parent`` only, if given)."""
    pids = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if cmd and cmd[0].endswith(b"_sitl") and b"--sim" in cmd and parent in (None, ppid):
                pids.add(int(d.name))
    return pids


def _sitl_with_its_firmware(tmp_path):
    """``lqigdg sitl --scenario disturbance`` started, once its firmware runs: ``(process, pids
    already running before it, the firmware's pids)``."""
    import subprocess
    import sys
    import time

    from conftest import interruptible

    before = _firmware_pids()
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "sitl",
            str(ROOT / "configs" / "default.toml"),
            "--scenario",
            "disturbance",
            "--out",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=interruptible,
    )
    deadline = time.monotonic() + 60
    while not _firmware_pids(parent=p.pid) and time.monotonic() < deadline:  # its own, not another test's
        time.sleep(0.1)
    pids = _firmware_pids(parent=p.pid)
    assert pids, "the firmware never started"
    return p, before, pids


def test_ctrl_c_during_sitl_leaves_no_orphan_firmware(tmp_path):
    import signal
    import time

    p, _, pids = _sitl_with_its_firmware(tmp_path)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130 and "interrupted" in err
    deadline = time.monotonic() + 5  # the firmware's end, reaped by its parent before it exited
    while any(Path(f"/proc/{pid}").exists() for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not any(Path(f"/proc/{pid}").exists() for pid in pids)


def test_a_killed_firmware_is_one_line_with_its_own_exit_status(tmp_path):
    """kill -9 of the firmware mid-scenario: `lqigdg: firmware lost: ...killed by signal 9`, exit 3."""
    import os
    import signal
    import time

    p, before, _ = _sitl_with_its_firmware(tmp_path)
    deadline = time.monotonic() + 60
    while p.poll() is None and time.monotonic() < deadline:  # whichever firmware flies (game, then LQR) dies
        for pid in _firmware_pids(parent=p.pid) - before:  # this CLI's firmware only, not another test run's
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.02)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 3, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("lqigdg: firmware lost: sitl: ")
    assert "killed by signal 9" in err


def test_a_firmware_killed_under_sitl_live_is_exit_3_as_documented(tmp_path):
    """``sitl --live``: kill -9 of its firmware is "firmware lost", exit 3, like a scenario's."""
    import os
    import signal
    import subprocess
    import sys

    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "sitl",
            "configs/default.toml",
            "--live",
            "60",
            "--gcs",
            f"127.0.0.1:{free_port()}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert "SITL in real time" in p.stderr.readline()  # flying
        pids = _firmware_pids(parent=p.pid)
        assert len(pids) == 1
        os.kill(pids.pop(), signal.SIGKILL)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 3, err
    assert err.strip().startswith("lqigdg: firmware lost: sitl: ") and err.count("\n") == 1, err


def test_a_firmware_killed_mid_flight_ends_the_compiled_run_with_its_exit_status(default_spec, firmware):
    """SIGKILL once the run has flown its first compiled segment (the first second), so the next
    segment meets the closed link; the run's error says so, and how the firmware ended."""
    import os
    import signal

    from hil.sim.lockstep import LockstepError

    sc = build(default_spec)["level"]
    killed_at = []

    def kill_once(fraction):
        if not killed_at:
            killed_at.append(fraction)
            os.kill(s.proc.pid, signal.SIGKILL)

    with MavlinkSitl(firmware) as s:
        s.run(default_spec, 1.0, sc.reference, sc.plant, sc.x0)  # armed, flying
        with pytest.raises(LockstepError, match="killed by signal 9") as e:
            s.run(default_spec, 60.0, sc.reference, sc.plant, sc.x0, on_progress=kill_once)
    assert killed_at and 0 < killed_at[0] < 1
    assert "closed the simulator link" in str(e.value) or "no HIL_ACTUATOR_CONTROLS" in str(e.value)


def test_an_unwritable_report_directory_is_refused_before_flying(tmp_path):
    import subprocess
    import sys

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "sitl",
            str(ROOT / "configs" / "default.toml"),
            "--scenario",
            "level",
            "--out",
            str(blocker / "report"),
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "cannot write the report to" in r.stderr and "Not a directory" in r.stderr


def test_sitl_build_makes_a_firmware_any_px4_simulator_can_drive(tmp_path):
    """``lqigdg sitl --build DIR`` alone, DIR relative to the working directory, then the built
    program against a simulator of our own that listens where the printed command line says."""
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "sitl", str(ROOT / "configs" / "default.toml"), "--build", "rel"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    exe = tmp_path / "rel" / "lqg_sitl"
    assert f"built {exe}" in r.stdout and "--sim HOST:PORT --gcs HOST:PORT [--clock sim|wall]" in r.stdout
    with MavlinkSitl(exe) as s:
        s.arm(True)
        g = np.array([0.0, 0.0, -9.81])
        assert np.all(s.step(1000, np.zeros(3), g, np.array([21.0, 1.5, 43.0])) > 0.0)
    bad = subprocess.run([str(exe), "--clock", "fast"], capture_output=True, text=True, timeout=10)
    assert bad.returncode != 0 and "--clock sim|wall" in bad.stderr


def test_a_long_compiled_run_decodes_all_its_telemetry(default_spec, firmware):
    """300 s with no set-point change: more telemetry than the link's decode backlog holds.

    The compiled run decodes between its segments once the backlog is half full, so none of it
    is dropped undecoded and the estimate still comes from the firmware's own ATTITUDE stream.
    """
    from groundstation.link import DECODE_BACKLOG

    sc = build(default_spec)["level"]
    with MavlinkSitl(firmware) as s:
        tr = s.run(default_spec, 300.0, lambda t: (0.0, 0.0, 0.0), sc.plant, sc.x0)
        att = [m for m in s.telemetry if m.get_type() == "ATTITUDE"]
        total = len(s.telemetry)
        assert s.link.stats.undecoded == 0
    assert total > DECODE_BACKLOG
    stamps = np.array([m.time_boot_ms for m in att])
    assert np.all(np.diff(stamps) > 0) and stamps[-1] - stamps[0] > 299_000
    assert np.abs(np.rad2deg(tr.estimate[-1, 3:5] - tr.truth[-1, 3:5])).max() < 0.5


def _fly_against(peer, ours, theirs, spec, n):
    """``n`` periods of the compiled loop on socket ``ours`` against ``peer`` (a thread's target)
    answering on ``theirs``; returns ``(status, periods, seq, logs, SO_RCVLOWAT after)``."""
    import socket
    import threading

    from hil.sim.lockstep_runs import fly_segment
    from hil.sim.plant import Plant

    thread = threading.Thread(target=peer, daemon=True)
    thread.start()
    plant = Plant(spec, PlantOptions(seed=1))
    logs = (np.zeros(n), np.zeros((n, 6)), np.zeros((n, 4)), np.zeros((n, 3)))
    rx, rx_len = np.zeros(65536, dtype=np.uint8), np.zeros(1, dtype=np.int64)
    got, periods, seq = fly_segment(ours.fileno(), 2000, -1, rx, rx_len, plant, plant.draw_noise(n), logs)
    lowat = ours.getsockopt(socket.SOL_SOCKET, socket.SO_RCVLOWAT)
    ours.close()
    thread.join(timeout=5)
    theirs.close()
    return got, periods, seq, logs, lowat


@pytest.mark.parametrize(
    "shift, flags, status, done", [(0, 1, "OK", 6), (7, 1, "OUT_OF_STEP", 2), (0, 0, "OUT_OF_STEP", 2)]
)
def test_the_compiled_loop_stops_at_an_answer_out_of_step(default_spec, shift, flags, status, done):
    """A peer on a real socket pair answers each HIL_SENSOR; its third answer carries another
    ``time_usec`` (``shift``) or lacks the lockstep flag. The compiled loop stops right there."""
    import socket

    from hil.sim import lockstep_kernel

    ours, theirs = socket.socketpair()

    def peer():
        m, n = mav.MAVLink(None, srcSystem=1, srcComponent=1), 0
        while data := theirs.recv(4096):
            for msg in m.parse_buffer(data) or []:
                n += 1
                third = n == 3
                answer = mav.MAVLink_hil_actuator_controls_message(
                    msg.time_usec + (shift if third else 0), [0.3] * 16, 0, flags if third else 1
                )
                theirs.sendall(answer.pack(m))

    got, periods, seq, logs, _ = _fly_against(peer, ours, theirs, default_spec, 6)
    assert (got, periods) == (getattr(lockstep_kernel, status), done)
    assert seq == done + (0 if status == "OK" else 1) - 1  # the frames sent: one per period tried
    np.testing.assert_allclose(logs[2][:done], 0.3)  # the answered commands, as float32 carried them


def test_the_compiled_loop_takes_answers_sent_in_pieces_and_leaves_the_socket_as_it_was(default_spec):
    """A peer on a real TCP connection sends each answer in 5-byte segments, as a UART's stream
    arrives, after a signed HEARTBEAT (another message the loop steps over). The loop waits for
    whole frames (SO_RCVLOWAT), takes every answer, and leaves the socket's low-water mark at 1.
    (Segments of one byte would not do: their memory overhead makes Linux wake a reader early.)"""
    import socket

    from hil.sim import lockstep_kernel

    server = socket.create_server(("127.0.0.1", 0))
    ours = socket.create_connection(server.getsockname())
    theirs, _ = server.accept()
    server.close()
    theirs.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    ours.settimeout(5.0)  # non-blocking underneath, as MavlinkSitl's link

    def peer():
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        signer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        signer.signing.secret_key, signer.signing.sign_outgoing = bytes(range(32)), True
        while data := theirs.recv(4096):
            for msg in m.parse_buffer(data) or []:
                frames = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(signer)
                frames += mav.MAVLink_hil_actuator_controls_message(msg.time_usec, [0.3] * 16, 0, 1).pack(m)
                for i in range(0, len(frames), 5):
                    theirs.send(frames[i : i + 5])

    n = 20
    got, periods, _, logs, lowat = _fly_against(peer, ours, theirs, default_spec, n)
    assert (got, periods) == (lockstep_kernel.OK, n)
    np.testing.assert_allclose(logs[2], 0.3)
    assert lowat == 1


@pytest.mark.parametrize("compiled", [False, True])
def test_a_yaw_encoder_rig_flies_over_mavlink_exactly_as_in_process(tmp_path, built_firmware, compiled):
    """The encoder's count rides in HIL_SENSOR's pressure_alt: the firmware's heading is the
    encoder's, so the flight over MAVLink is bit-identical to the in-process one (whose core reads
    the count directly), and yaw is estimated, not left at its first guess."""
    from codegen.spec import load_spec

    from conftest import variant_text

    (tmp_path / "enc.toml").write_text(variant_text("ekf", "yaw_encoder"))
    spec = load_spec(tmp_path / "enc.toml")
    sc = build(spec)["level"]
    with MavlinkSitl(built_firmware(spec, numeric="fixed")) as s:
        a = s.run(spec, 4.0, sc.reference, sc.plant, sc.x0, compiled=compiled)
    b = run(spec, build_core(spec), 4.0, sc.reference, sc.plant, sc.x0)
    np.testing.assert_array_equal(a.truth, b.truth)
    np.testing.assert_array_equal(a.rotor, b.rotor)
    assert abs(sc.x0[5]) > np.deg2rad(5)  # level starts off in yaw: a heading-less estimate would stay off
    assert np.abs(a.estimate[-100:, 5] - a.truth[-100:, 5]).max() < np.deg2rad(1)
