"""The real clients people use, against the SITL firmware flying in real time (``lqigdg sitl --live``):
MAVSDK (its C++ core, from the PyPI wheel) and MAVProxy, each in its own process, as a user runs them."""

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from codegen.params import parameters
from groundstation.vehicle import mavproxy_mode_map

from conftest import free_port, live_sitl_process

HERE = Path(__file__).parent


@pytest.fixture
def live_sitl():
    """A SITL firmware flying in real time; yields the UDP port its telemetry goes to."""
    port = free_port(socket.SOCK_DGRAM)
    sitl = live_sitl_process("120", "--gcs", f"127.0.0.1:{port}")
    try:
        yield port
    finally:
        sitl.terminate()
        sitl.communicate(timeout=30)


def test_mavsdk_knows_the_vehicle_its_health_mode_and_parameters(live_sitl, default_spec):
    r = subprocess.run(
        [sys.executable, str(HERE / "clients" / "mavsdk_session.py"), str(live_sitl)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["discovered"] and s["armable"]
    h = s["health"]
    assert h["is_gyrometer_calibration_ok"] and h["is_accelerometer_calibration_ok"]
    assert h["is_magnetometer_calibration_ok"] and h["is_armable"]
    # a test stand has no position: MAVSDK's position and home flags stay false (docs/groundstation.md)
    assert not (h["is_local_position_ok"] or h["is_global_position_ok"] or h["is_home_position_ok"])
    assert s["version"] == [0, 1, 0] and s["uid"] == int(default_spec.hash[:16], 16)
    assert s["params"] == sorted(q.name for q in parameters(default_spec))
    assert s["set_in_range"]["error"] is None and s["read_back"] == 20.0
    assert s["set_out_of_range"]["error"] == "VALUE_OUT_OF_RANGE"  # a refusal, not a TIMEOUT after retries
    assert s["set_unknown"]["error"] == "DOES_NOT_EXIST"
    assert s["mode_disarmed"] == "READY" and s["mode_armed"] == "OFFBOARD"  # STANDBY, ATTITUDE
    assert s["offboard_start"]["error"] is None and s["mode_offboard"] == "OFFBOARD"
    assert abs(s["pitch_offboard"] - 10.0) < 1.5  # MAVSDK's attitude set-point, flown
    assert s["offboard_stop"]["error"] is None and s["mode_after_stop"] == "HOLD"  # LEVEL_HOLD
    assert s["disarm"]["error"] is None and not s["armed_after_disarm"] and s["mode_after_disarm"] == "READY"


def _mavproxy(port, home, steps, timeout=30.0):
    """MAVProxy with its default modules: after the parameters arrive, each ``(command, answer)``
    of ``steps`` is typed once the answer to the one before has been printed (or, for an answer
    that is a function, once it returns true: an effect outside MAVProxy's output). Returns its
    output lines, each with the seconds since start at which it came."""
    env = {**os.environ, "HOME": str(home)}
    p = subprocess.Popen(
        [
            str(Path(sys.executable).parent / "mavproxy.py"),
            f"--master=udpin:127.0.0.1:{port}",
            f"--state-basedir={home}",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=home,
    )
    t0, lines, arrived = time.monotonic(), [], threading.Condition()

    def read():
        for ln in p.stdout:
            with arrived:
                lines.append((time.monotonic() - t0, ln))
                arrived.notify_all()

    def await_text(text, after):
        with arrived:
            ok = arrived.wait_for(lambda: any(text in ln for _, ln in lines[after:]), timeout=timeout)
        assert ok, f"MAVProxy printed no {text!r} within {timeout:g} s: {''.join(ln for _, ln in lines)}"

    reader = threading.Thread(target=read)
    reader.start()
    try:
        await_text("Received", 0)  # connected, and the parameters fetched
        for command, answer in steps:
            mark = len(lines)
            p.stdin.write(command + "\n")
            p.stdin.flush()
            if callable(answer):
                end = time.monotonic() + timeout
                while not answer():
                    assert time.monotonic() < end, f"{command!r}: no effect within {timeout:g} s"
                    time.sleep(0.1)
            else:
                await_text(answer, mark)
        p.stdin.close()
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        reader.join(timeout=10)
    return lines


def _when(lines, text):
    return next(t for t, ln in lines if text in ln)


def test_mavproxy_fetches_the_parameters_shows_mode_and_version_arms_and_disarms(live_sitl, tmp_path, default_spec):
    # the map installed where pymavlink reads it, as the README says, beside an entry of the user's own
    (tmp_path / ".pymavlink").mkdir()
    (tmp_path / ".pymavlink" / "custom_mode_map.json").write_text('{"1": {"0": "MANUAL"}}')
    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "mavproxy-modes", "--install"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "HOME": str(tmp_path)},
    )
    assert r.returncode == 0 and "kept 1 other entries" in r.stdout, r.stderr
    installed = json.loads((tmp_path / ".pymavlink" / "custom_mode_map.json").read_text())
    assert installed == {"1": {"0": "MANUAL"}, **mavproxy_mode_map()}
    # each answer as MAVProxy prints it once the vehicle's next heartbeat shows the change
    steps = [
        ("version", "AP: lqigdg"),
        ("arm throttle", "ARMED"),
        ("mode LEVEL_HOLD", "Mode LEVEL_HOLD"),
        ("mode ATTITUDE", "Mode ATTITUDE"),
        ("disarm", "DISARMED"),
    ]
    lines = _mavproxy(live_sitl, tmp_path, steps)
    out = "".join(ln for _, ln in lines)
    n = len(parameters(default_spec))
    assert f"Received {n} parameters" in out, out
    # over the parameter protocol, at once: the FTP download MAVProxy tries first was refused with a NAK
    assert _when(lines, "Received") - _when(lines, "Detected vehicle") < 4.0
    assert "Mode STANDBY" in out and "Mode ATTITUDE" in out and "Mode LEVEL_HOLD" in out
    assert f"AP: lqigdg 0.1.0 default {default_spec.hash[:16]}" in out  # `version`
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in out and re.search(r"\bARMED\b", out) and "DISARMED" in out
    assert out.count("DO_SET_MODE: ACCEPTED") == 2
    assert "fence breach" not in out  # SYS_STATUS no longer reads as a breached fence


def test_the_ground_station_passes_the_link_on_to_mavsdk_while_it_watches(live_sitl):
    """Two ground stations at once: ``lqigdg gcs --out`` forwards the vehicle to a MAVSDK script,
    which flies it through the forward while the headless ground station records and summarises."""
    port = free_port(socket.SOCK_DGRAM)
    gcs = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "gcs",
            "--no-web",
            "--connect",
            f"udpin:127.0.0.1:{live_sitl}",
            "--out",
            f"127.0.0.1:{port}",
            "--duration",
            "600",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        r = subprocess.run(
            [sys.executable, str(HERE / "clients" / "mavsdk_session.py"), str(port)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        gcs.terminate()  # MAVSDK is done: SIGTERM ends the session as its duration would, with its summary
        out, err = gcs.communicate(timeout=60)
    finally:
        if gcs.poll() is None:
            gcs.kill()
            gcs.wait()
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["discovered"] and s["arm"]["error"] is None and s["mode_offboard"] == "OFFBOARD"
    assert abs(s["pitch_offboard"] - 10.0) < 1.5
    assert gcs.returncode == 0, err
    assert "recording ended by SIGTERM after" in err
    assert "vehicle: disarmed STANDBY STANDBY | gyro ok, accel ok, mag ok, estimate ok, motors ok, pre-arm ok" in out
    assert "event: armed" in out and "event: disarmed" in out  # MAVSDK's commands, seen by the watcher too


def _fenced(doc, lang):
    return re.findall(rf"```{lang}\n(.*?)```", doc.read_text(), re.S)


def test_the_mavsdk_script_of_the_clients_page_flies_and_prints_what_the_page_says(live_sitl, tmp_path):
    """docs/clients.md: its script run as a user would, its output the page's, line for line
    (the pitch within 1.5°), the mode chosen last being the one the next arm enters."""
    doc = Path(__file__).parent.parent / "docs" / "clients.md"
    (script,) = _fenced(doc, "python")
    (printed,) = [b for b in _fenced(doc, "text") if "vehicle found" in b]
    path = tmp_path / "mavsdk_attitude.py"
    path.write_text(script)
    r = subprocess.run([sys.executable, str(path), str(live_sitl)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    got = r.stdout.strip().splitlines()
    want = [line.strip() for line in printed.strip().splitlines()]
    assert len(got) == len(want), (got, want)
    for g, w in zip(got, want, strict=True):
        if w.startswith("pitch held:"):
            assert abs(float(g.split()[2]) - 10.0) < 1.5, g
        else:
            assert g == w


def test_a_parameter_mavproxy_sets_is_kept_across_a_reboot_of_the_vehicle(tmp_path, default_spec):
    """MAVProxy sets a parameter on a vehicle with storage (MAVProxy sends the set in its own
    time, so the test waits for the vehicle's stored record to hold it); the vehicle is stopped and
    started again on the same storage, and a second MAVProxy fetches the value back. The firmware
    stores a set parameter at once, as ArduPilot does: nothing but the set is needed."""
    from hil.build.fuzz import read_storage_record

    store = tmp_path / "vehicle.store"

    def stored_servo_rate():
        """SR_SERVO is 7 in the newest whole record of the two slots."""
        paths = (tmp_path / f"vehicle.store.{k}" for k in (0, 1))
        records = [read_storage_record(default_spec, p.read_bytes()) for p in paths if p.exists()]
        records = [r for r in records if r is not None]
        return bool(records) and max(records, key=lambda r: r[0])[1]["SR_SERVO"] == 7.0

    for steps in ([("param set SR_SERVO 7", stored_servo_rate)], [("param fetch SR_SERVO", "SR_SERVO = 7.0000000")]):
        port = free_port(socket.SOCK_DGRAM)
        sitl = live_sitl_process("60", "--gcs", f"127.0.0.1:{port}", "--store", str(store))
        try:
            lines = _mavproxy(port, tmp_path, steps)
        finally:
            sitl.terminate()
            sitl.communicate(timeout=30)
    assert any("SR_SERVO = 7.0000000" in ln for _, ln in lines)
