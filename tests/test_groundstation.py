"""Ground-station library against the SITL firmware and small pymavlink peers on loopback."""

import itertools
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

import groundstation.link as gslink
from codegen.params import parameters
from groundstation import commands
from groundstation.attitude import euler_to_quaternion
from groundstation.link import Link
from groundstation.store import TelemetryStore
from hil.sim.lockstep import MavlinkSitl

from conftest import free_port, live_sitl_process


def _read_tlog(path):
    """Records of a tlog through pymavlink's own reader (what mavlogdump uses)."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        out.append(m)


def test_tlog_records_both_directions_on_a_udp_link(default_spec, firmware, tmp_path):
    tlog = tmp_path / "run.tlog"
    with MavlinkSitl(firmware, tlog=tlog) as sim:
        sim.run(default_spec, 1.0, lambda t: np.array([0.0, 0.1 if t > 0.5 else 0.0, 0.0]), _opts(), (0,) * 6)
    msgs = _read_tlog(tlog)
    kinds = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "ATTITUDE", "HIGHRES_IMU", "COMMAND_ACK"} <= kinds  # received
    assert {"COMMAND_LONG", "SET_ATTITUDE_TARGET"} <= kinds  # sent
    stamps = [m._timestamp for m in msgs]
    assert all(b >= a for a, b in itertools.pairwise(stamps)) and stamps[0] > 1.6e9  # µs since 1970, in order
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "ATTITUDE", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert dump.returncode == 0 and dump.stdout.count("ATTITUDE") >= 40


def _opts():
    from hil.sim.plant import PlantOptions

    return PlantOptions(seed=1)


def _heartbeat_peer(port, n, period=0.05, gap_after=None, seq_skip=0):
    """A vehicle on UDP that sends ``n`` heartbeats; optionally skips sequence numbers."""
    code = f"""
import os, socket, time
from pymavlink.dialects.v20 import common as mav
m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for i in range({n}):
    if {seq_skip} and i == 5:
        m.seq = (m.seq + {seq_skip}) % 256
    s.sendto(mav.MAVLink_heartbeat_message(2, 0, 0, 0, 3, 3).pack(m), ('127.0.0.1', {port}))
    m.seq = (m.seq + 1) % 256
    time.sleep({period})
"""
    return subprocess.Popen([sys.executable, "-c", code])


def _peers(n, blocking=True):
    """``n`` UDP sockets on loopback ports of their own: a vehicle, an attacker, a flooder."""
    out = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(blocking)
        out.append(s)
    return out


def _port():
    return free_port(socket.SOCK_DGRAM)


def test_losses_counted_from_sequence_numbers():
    port = _port()
    with Link(f"udpin:127.0.0.1:{port}") as link:
        peer = _heartbeat_peer(port, 20, period=0.01, seq_skip=3)
        deadline = time.monotonic() + 5
        while link.stats.per_type.get("HEARTBEAT", 0) < 20 and time.monotonic() < deadline:
            link.poll()
            time.sleep(0.01)
        peer.wait()
        assert link.stats.per_type["HEARTBEAT"] == 20
        assert link.stats.lost == 3


def test_link_loss_is_declared_and_recovered(monkeypatch):
    monkeypatch.setattr(gslink, "LINK_LOSS_AFTER", 0.3)
    port = _port()
    with Link(f"udpin:127.0.0.1:{port}") as link:
        _heartbeat_peer(port, 3).wait()
        link.poll()
        t0 = time.monotonic()
        while not link.lost and time.monotonic() - t0 < 3:
            link.poll()
            time.sleep(0.02)
        assert link.lost and link.events[-1][1] == "link lost"
        _heartbeat_peer(port, 2).wait()
        link.poll()
        assert not link.lost and link.events[-1][1] == "link regained"


def test_params_set_verified_and_refusals_raise(firmware, default_spec):
    with MavlinkSitl(firmware) as sim:
        link = sim.link
        assert set(commands.get_params(link)) == {q.name for q in parameters(default_spec)}
        assert commands.set_param(link, "SR_SERVO", 5.0) == 5.0
        with pytest.raises(commands.CommandRefusedError, match="remains in force"):
            commands.set_param(link, "SR_SERVO", 1e9)
        with pytest.raises(commands.CommandRefusedError):
            link.target = (1, 1)
            commands._command(link, 12345)  # unsupported command


def test_store_is_bounded_and_stamped_by_the_messages():
    st = TelemetryStore(capacity=5)
    m = mav.MAVLink(None)
    for i in range(12):
        msg = mav.MAVLink_attitude_message(i * 10, 0.1 * i, 0, 0, 0, 0, 0)
        msg.pack(m)
        st.add(msg)
    t, roll = st.series("ATTITUDE", "roll")
    np.testing.assert_array_equal(t, [70000, 80000, 90000, 100000, 110000])
    np.testing.assert_allclose(roll, [0.7, 0.8, 0.9, 1.0, 1.1])


def test_a_killed_recorder_leaves_a_readable_tlog(tmp_path):
    port = _port()
    tlog = tmp_path / "killed.tlog"
    code = f"""
import time
from groundstation.link import Link

link = Link('udpin:127.0.0.1:{port}', tlog={str(tlog)!r})
while True:
    link.poll()
    time.sleep(0.005)
"""
    rec = subprocess.Popen([sys.executable, "-c", code])
    time.sleep(1.0)
    _heartbeat_peer(port, 30, period=0.01).wait()
    time.sleep(0.2)
    rec.send_signal(signal.SIGKILL)
    rec.wait()
    msgs = _read_tlog(tlog)
    assert sum(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in msgs) == 30


def test_tlog_on_a_tcp_link(tmp_path):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    tlog = tmp_path / "tcp.tlog"
    link = Link(f"tcp:127.0.0.1:{port}", tlog=tlog)
    peer, _ = srv.accept()
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    for _ in range(5):
        peer.sendall(mav.MAVLink_heartbeat_message(2, 0, 0, 0, 3, 3).pack(m))
    link.wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 1)
    time.sleep(0.1)
    link.poll()
    link.close()
    peer.close()
    srv.close()
    msgs = _read_tlog(tlog)
    assert sum(x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 1 for x in msgs) == 5
    assert any(x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 255 for x in msgs)  # our own, sent


def test_unwritable_tlog_is_reported(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    if os.geteuid() == 0:
        target = "/proc/version"  # root ignores permission bits: use a file no one may write
    else:
        target = str(d / "x.tlog")
    with pytest.raises(OSError, match="cannot open the telemetry log"):
        Link(f"udpin:127.0.0.1:{_port()}", tlog=target)


def test_a_new_recording_never_goes_into_an_old_tlog(tmp_path):
    old = tmp_path / "run.tlog"
    old.write_bytes(b"an earlier flight")
    with pytest.raises(OSError, match="already holds a recording"):
        Link(f"udpin:127.0.0.1:{_port()}", tlog=old)
    assert old.read_bytes() == b"an earlier flight"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "gcs",
            "--no-web",
            "--connect",
            f"udpin:127.0.0.1:{_port()}",
            "--log",
            str(old),
            "--duration",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "already holds a recording" in r.stderr and r.stderr.count("\n") == 1


def test_headless_gcs_flies_a_step_on_the_sitl_firmware(default_spec, firmware, tmp_path):
    """An operator's session: `lqigdg gcs --no-web --log --profile step --arm` against the firmware
    while the simulator flies in real time; the attitude follows the commanded step."""
    gcs_port = _port()
    tlog = tmp_path / "op.tlog"
    # started first: it waits for the vehicle's first heartbeat, as an operator's would
    gcs = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "gcs",
            "--connect",
            f"udpin:127.0.0.1:{gcs_port}",
            "--no-web",
            "--log",
            str(tlog),
            "--profile",
            "step",
            "--axes",
            "pitch",
            "--amplitude",
            "10",
            "--duration",
            "5",
            "--arm",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    with MavlinkSitl(firmware, gcs_port=gcs_port, own_gcs=False) as sim:
        rows = sim.run_realtime(default_spec, 6.5, _opts(), (0,) * 6)
        out, errs = gcs.communicate(timeout=30)
    assert gcs.returncode == 0, errs
    assert "packets received" in out and "ATTITUDE" in out and "event: armed" in out
    assert "lost 0 " in out  # the firmware's ground-station messages have a sequence of their own
    assert "\r" not in errs and "  profile 5 s" in errs.splitlines()  # a pipe: one line, no bar frames
    pitch = np.rad2deg(rows[:, 2])
    t = rows[:, 0]
    # the step went out about 1 s into the gcs session; 3 s later the rig holds ~10°
    assert np.max(pitch) > 8.0
    kinds = {m.get_type() for m in _read_tlog(tlog)}
    assert {"SET_ATTITUDE_TARGET", "COMMAND_LONG", "ATTITUDE", "HEARTBEAT"} <= kinds
    held = np.abs(pitch - 10.0) < 1.5  # and held it: a second on end within 1.5° of the step
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate(([0], held.astype(int), [0])))))[::2]
    assert runs.size and runs.max() * np.median(np.diff(t)) > 1.0, runs


def test_headless_gcs_exits_1_naming_the_failsafe_that_disarmed_the_vehicle(default_spec, firmware):
    """Once the ground station has armed the vehicle, the simulator pauses for 1 s (longer than
    FS_SENS_T, on the vehicle's wall clock): the vehicle fails safe and disarms. The ground station
    prints each event as it comes, names the failures at the end, and exits 1."""
    import threading

    from hil.sim.lockstep import fly_realtime

    class PausingOnce:
        """The simulator, paused for 1 s once the vehicle says it is armed; done 2 s after."""

        def __init__(self, sim, armed):
            self.sim, self.armed, self.resumed, self.done = sim, armed, None, threading.Event()

        def step(self, time_usec, *sensors):
            if self.resumed is None and self.armed.is_set():
                time.sleep(1.0)
                self.resumed = time_usec
            elif self.resumed is not None and time_usec - self.resumed > 2_000_000:
                self.done.set()
            return self.sim.step(time_usec, *sensors)

    gcs_port = _port()
    lines, armed = [], threading.Event()

    def read(stream):
        for line in stream:
            lines.append(line)
            if line.rstrip().endswith("] armed"):
                armed.set()

    gcs = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "gcs",
            "--connect",
            f"udpin:127.0.0.1:{gcs_port}",
            "--no-web",
            "--profile",
            "step",
            "--axes",
            "pitch",
            "--amplitude",
            "5",
            "--duration",
            "60",
            "--arm",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    reader = threading.Thread(target=read, args=(gcs.stderr,))
    reader.start()
    with MavlinkSitl(firmware, gcs_port=gcs_port, own_gcs=False, clock="wall") as sim:
        driver = PausingOnce(sim, armed)
        fly_realtime(driver, default_spec, 30.0, _opts(), stop=driver.done)
        gcs.terminate()
        out = gcs.stdout.read()
        gcs.wait(timeout=30)
        reader.join(timeout=10)
    errs = "".join(lines)
    assert driver.done.is_set(), errs  # it armed, paused and flew on
    assert gcs.returncode == 1, errs
    assert "] failsafe: sensor stream lost" in errs.split("failed:")[0]  # printed as it happened
    assert "failed: the vehicle failsafed (failsafe: sensor stream lost)" in errs
    assert "failed: the vehicle disarmed itself" in errs
    assert "event: failsafe: sensor stream lost" in out  # and in the summary


def test_the_ground_station_takes_as_vehicle_only_a_source_that_beats_like_an_autopilot(tmp_path):
    """A flood that starts before the vehicle speaks (telemetry, a ground station's heartbeat, a
    heartbeat that says it is no autopilot) is not taken for the vehicle; the first autopilot
    heartbeat is, and the flooder is not heard after it."""

    from pymavlink.dialects.v20 import common as mav

    port = _port()
    with Link(f"udpin:127.0.0.1:{port}") as link:
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        flooder, vehicle = _peers(2)
        flood = [
            mav.MAVLink_attitude_message(0, 0.5, 0.5, 0.5, 0, 0, 0).pack(m),
            mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(m),  # a ground station's
            mav.MAVLink_heartbeat_message(2, 8, 0, 0, 3, 3).pack(m),
        ]  # MAV_AUTOPILOT_INVALID
        for k in range(300):
            flooder.sendto(flood[k % 3], ("127.0.0.1", port))
        link.wait_for(lambda msg: msg.get_type() == "HEARTBEAT" and msg.autopilot == 8 and msg.type == 2, timeout=5)
        assert link.vehicle_address is None and link.stats.last_heartbeat is None
        vehicle.sendto(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(m), ("127.0.0.1", port))
        link.wait_for(lambda msg: msg.get_type() == "HEARTBEAT" and msg.autopilot == 12, timeout=5)
        assert link.vehicle_address == vehicle.getsockname()
        flooder.close()
        vehicle.close()


def test_a_flood_spoofed_from_the_vehicles_address_leaves_the_tlog_readable(tmp_path):
    """Datagrams from the vehicle's own address that carry truncated frames, frames with a bad
    checksum and bytes that only look like a start, between its real ATTITUDE frames: every real
    frame is in the tlog, and pymavlink reads them all back (a truncated frame written whole had
    thrown its reader out of step: 8 of 1 666 ATTITUDE frames found)."""
    import socket

    from pymavlink.dialects.v20 import common as mav

    port = _port()
    tlog = tmp_path / "flood.tlog"
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with Link(f"udpin:127.0.0.1:{port}", tlog=tlog) as link:
        vehicle.sendto(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(m), ("127.0.0.1", port))
        link.wait_for(lambda msg: msg.get_type() == "HEARTBEAT", timeout=5)
        for k in range(500):
            real = mav.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(m)
            bad_crc = bytearray(real)
            bad_crc[-1] ^= 0xFF
            junk = [real[: 5 + k % 20], bytes(bad_crc), b"\xfd\xff\x00\xfe\x09" * 3, real[:-1]]
            vehicle.sendto(junk[k % 4], ("127.0.0.1", port))
            vehicle.sendto(real, ("127.0.0.1", port))
            vehicle.sendto(b"\xfd" + real, ("127.0.0.1", port))  # a false start byte before a real frame
        end = mav.MAVLink_statustext_message(6, b"end", 0, 0).pack(m)
        for _ in range(10):  # the decoder may be inside a frame the junk opened: one of these ends it
            vehicle.sendto(end, ("127.0.0.1", port))
        link.wait_for(lambda msg: msg.get_type() == "STATUSTEXT" and msg.text == "end", timeout=10)
    vehicle.close()
    stamps = [r.time_boot_ms for r in _read_tlog(tlog) if r.get_type() == "ATTITUDE"]
    assert stamps == sorted(2 * list(range(500)))  # each real frame twice (alone, and after the false start)


def test_profiles():
    from groundstation.profiles import make_profile

    sq = make_profile("square")  # the paper's: 0.02 Hz, ±20° on roll and pitch
    assert np.allclose(np.rad2deg(sq(1.0)), [20, 20, 0]) and np.allclose(np.rad2deg(sq(26.0)), [-20, -20, 0])
    st = make_profile("step", axes="yaw", amplitude_deg=5)
    assert st(0.5)[2] == 0 and np.rad2deg(st(1.5)[2]) == pytest.approx(5)
    ch = make_profile("chirp", axes="roll", amplitude_deg=1, freq=0.1, duration=10)
    assert abs(ch(3.3)[0]) <= np.deg2rad(1) + 1e-12
    with pytest.raises(ValueError, match="unknown profile"):
        make_profile("triangle")


def test_csv_profile_and_its_errors(tmp_path):
    from groundstation.profiles import make_profile

    good = tmp_path / "p.csv"
    good.write_text("t,roll,pitch,yaw\n0,0,0,0\n2,10,-5,0\n")
    p = make_profile(f"csv:{good}")
    assert np.allclose(np.rad2deg(p(1.0)), 0) and np.allclose(np.rad2deg(p(3.0)), [10, -5, 0])
    bad = tmp_path / "b.csv"
    bad.write_text("t,roll,pitch\n0,0,0\n")
    with pytest.raises(ValueError, match="missing columns"):
        make_profile(f"csv:{bad}")
    bad.write_text("t,roll,pitch,yaw\n0,x,0,0\n")
    with pytest.raises(ValueError, match="line 2: not a number"):
        make_profile(f"csv:{bad}")
    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "gcs", "--no-web", "--profile", f"csv:{bad}"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "not a number" in r.stderr


def test_a_full_disk_is_reported_by_the_headless_ground_station():
    """/dev/full accepts the open and fails every write with ENOSPC: the run stops with the reason."""
    port = _port()
    peer = _heartbeat_peer(port, 40, period=0.05)
    try:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "gcs",
                "--no-web",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--log",
                "/dev/full",
                "--duration",
                "2",
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
    finally:
        peer.kill()
        peer.wait()
    assert r.returncode == 2
    assert "telemetry log write failed: No space left on device" in r.stderr


def test_the_set_point_echo_is_told_apart_from_streamed_attitude_targets():
    """Streamed ATTITUDE_TARGETs still in flight carry the old reference; the echo is the one with
    the requested attitude (the race that made a live dashboard report 0° for a 10° set-point)."""
    port = _port()
    with Link(f"udpin:127.0.0.1:{port}") as link:
        veh = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        level = euler_to_quaternion(0, 0, 0)
        target = euler_to_quaternion(0, np.deg2rad(10), 0)
        for q in (level, level, level, target):
            peer.sendto(mav.MAVLink_attitude_target_message(0, 7, q, 0, 0, 0, 0).pack(veh), ("127.0.0.1", port))
        time.sleep(0.1)
        echo = commands.set_attitude(link, 0, np.deg2rad(10), 0, timeout=2.0)
        peer.close()
    assert np.allclose(echo.q, target, atol=1e-6)


def test_attitude_conversions_are_the_models_zyx_rotation():
    """The quaternion of Euler angles rotates as the model's R = Rz(ψ) Ry(θ) Rx(φ) (an independent
    closed form), is scipy's, sign included, and converting back gives the angles, element-wise
    over arrays."""
    from scipy.spatial.transform import Rotation

    from codegen.model import rotation_nb
    from groundstation.attitude import quaternion_to_euler

    rng = np.random.default_rng(4)
    angles = np.column_stack([rng.uniform(-3, 3, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(-3, 3, 200)])
    qs = np.array([euler_to_quaternion(*a) for a in angles])
    for (w, x, y, z), a in zip(qs, angles, strict=True):
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(R, rotation_nb(a), atol=1e-12)
    x, y, z, w = Rotation.from_euler("ZYX", angles[:, ::-1]).as_quat().T  # scipy's: the sign as well
    np.testing.assert_allclose(qs, np.column_stack([w, x, y, z]), atol=1e-12)
    back = np.column_stack(quaternion_to_euler(*qs.T))
    np.testing.assert_allclose(back, angles, atol=1e-9)


def test_vehicle_text_reaches_the_terminal_without_control_characters():
    """A STATUSTEXT carrying a terminal escape (clear screen) and a bell: the event log, which the
    headless ground station prints, shows them as escapes."""
    import socket

    from pymavlink.dialects.v20 import common as mav

    port = free_port(socket.SOCK_DGRAM)
    with Link(f"udpin:127.0.0.1:{port}") as link:
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(mav.MAVLink_statustext_message(4, b"\x1b[2Jowned\x07", 0, 0).pack(m), ("127.0.0.1", port))
        s.close()
        link.wait_for(lambda msg: msg.get_type() == "STATUSTEXT", timeout=5)
        texts = [t for _, t in link.events]
    assert texts == ["\\x1b[2Jowned\\x07"]


def test_the_ground_station_talks_to_the_vehicle_only_and_refuses_a_held_port():
    """pymavlink's udpin answers every address that ever sent it a datagram; the link answers the
    vehicle's (that of its first autopilot heartbeat) only, drops the rest, and a second ground station on the same
    port is refused rather than sharing it silently (SO_REUSEADDR)."""

    from pymavlink.dialects.v20 import common as mav

    port = _port()
    with Link(f"udpin:127.0.0.1:{port}") as link:
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        vehicle, attacker = _peers(2, blocking=False)
        hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        vehicle.sendto(hb.pack(m), ("127.0.0.1", port))
        link.wait_for(lambda msg: msg.get_type() == "HEARTBEAT", timeout=5)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.5:
            attacker.sendto(hb.pack(m), ("127.0.0.1", port))
            vehicle.sendto(hb.pack(m), ("127.0.0.1", port))
            link.poll()
            time.sleep(0.05)

        def heard(s):
            n = 0
            while True:
                try:
                    s.recv(4096)
                except BlockingIOError:
                    return n
                n += 1

        assert heard(vehicle) >= 2 and heard(attacker) == 0
        assert link.vehicle_address == vehicle.getsockname() == link.conn.port.getpeername()
        with pytest.raises(OSError, match="address in use"):
            Link(f"udpin:127.0.0.1:{port}")
        vehicle.close()
        attacker.close()


def test_the_dashboard_breaks_a_line_at_a_gap_and_finds_a_restart_by_the_clock():
    from groundstation.dashboard import GAP_S, _decimated, _restart

    t = np.array([10.0, 10.1, 10.2, 11.0, 11.1])  # 0.8 s without a sample between 10.2 and 11.0
    out = _decimated(t, {"a": np.arange(5.0)}, 0.01, before=9.9)
    assert np.isnan(out["a"]).sum() == 1 and np.isnan(out["a"][3])  # one break, just before 11.0
    assert out["t"].tolist() == [10.0, 10.1, 10.2, 11.0, 11.0, 11.1]
    assert not np.isnan(_decimated(t[:3], {"a": np.zeros(3)}, 0.01, before=9.9)["a"]).any()
    assert np.isnan(_decimated(t[3:], {"a": np.zeros(2)}, 0.01, before=10.2)["a"][0])  # the gap before a batch
    assert GAP_S < 0.8
    assert _restart(None, t) is None and _restart(10.0, t) is None
    assert _restart(250.0, t) == 0  # the clock 240 s behind the last sample streamed: a new session
    assert _restart(9.9, np.array([10.0, 10.1, 0.3, 0.4])) == 2
    assert _restart(9.9, np.array([10.0, 9.5])) is None  # a little behind is jitter, not a restart


def test_message_rates_are_of_the_last_seconds_and_a_silent_stream_falls_to_zero():
    from groundstation.link import LinkStats

    class Msg:
        def get_type(self):
            return "ATTITUDE"

        def get_srcSystem(self):
            return 1

        def get_srcComponent(self):
            return 1

        def get_seq(self):
            return 0

    s = LinkStats()
    for k in range(100):  # 50 Hz for 2 s
        s.count(Msg(), k / 50)
        if k % 25 == 0:
            s.recent_rates(k / 50)
    assert s.recent_rates(2.0)["ATTITUDE"] == pytest.approx(50.0, rel=0.05)
    s.recent_rates(3.0)
    assert s.recent_rates(4.5)["ATTITUDE"] == 0.0  # silent since 2 s: no messages in the window
    assert s.rates(4.5)["ATTITUDE"] == pytest.approx(100 / 4.5)  # the session's average stays that


def test_headless_gcs_exits_1_when_the_vehicle_refuses_its_profile_or_the_link_is_lost():
    """Two sessions on a live SITL: one that selects LEVEL_HOLD and plays a profile (every set-point
    refused, and the vehicle says which mode takes them), one whose vehicle is killed under it."""
    port = free_port(socket.SOCK_DGRAM)
    sitl = live_sitl_process("120", "--gcs", f"127.0.0.1:{port}")
    try:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "gcs",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--no-web",
                "--arm",
                "--mode",
                "LEVEL_HOLD",
                "--profile",
                "step",
                "--axes",
                "pitch",
                "--amplitude",
                "5",
                "--duration",
                "3",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 1, r.stderr
        assert (
            "failed: the vehicle refused the profile's set-points (set-point refused: in LEVEL_HOLD; select "
            "ATTITUDE)" in r.stderr
        )
        gcs = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "gcs",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--no-web",
                "--duration",
                "120",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        lines = []
        for line in gcs.stderr:  # the vehicle found, then killed
            lines.append(line)
            if line.startswith("vehicle "):
                sitl.kill()
                sitl.wait()
            if "] link lost" in line:
                gcs.terminate()  # the session ends with its summary, as its duration would
                break
        out, rest = gcs.communicate(timeout=60)
        errs = "".join(lines) + rest
        assert gcs.returncode == 1, errs
        assert "failed: the link to the vehicle was lost" in errs and "packets received" in out
    finally:
        if sitl.poll() is None:
            sitl.kill()
        sitl.communicate(timeout=30)
