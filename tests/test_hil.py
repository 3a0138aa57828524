"""HIL on QEMU's emulated Cortex-M3 (mps2-an385, netduino2's STM32F205) and Cortex-M4 (mps2-an386,
netduinoplus2's STM32F405): the cross-compiled firmware flies over its emulated UARTs, replays
bit-exactly against the host build, and is profiled instruction by instruction; the serial
budget is checked against hand counts."""

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from hil.build import build_firmware
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import PlantOptions
from hil.targets.budget import BudgetError, Stream, check_budget, firmware_streams, frame_bytes, serial_budget
from hil.targets.profile import PARTS, profile
from hil.targets.qemu import qemu_launcher

from conftest import CONFIGS, free_port

pytestmark = pytest.mark.cross


def test_frame_sizes_are_mavlink2_header_payload_and_crc():
    # payload lengths from the MAVLink common.xml definitions (with extensions)
    assert frame_bytes("HEARTBEAT") == 10 + 9 + 2
    assert frame_bytes("ATTITUDE") == 10 + 28 + 2
    assert frame_bytes("HIL_SENSOR") == 10 + 65 + 2
    assert frame_bytes("HIL_ACTUATOR_CONTROLS") == 10 + 81 + 2
    assert frame_bytes("HEARTBEAT", signed=True) == 21 + 13


def test_budget_sums_each_direction_and_names_what_does_not_fit(default_spec):
    streams = [
        Stream("sim", "up", "HIL_SENSOR", 250.0),
        Stream("sim", "down", "HIL_ACTUATOR_CONTROLS", 250.0),
        Stream("gcs", "down", "ATTITUDE", 50.0),
    ]
    b = serial_budget(streams, baud=921600, links=2)
    assert b[("sim", "up")]["bytes_per_s"] == 77 * 250 and b[("gcs", "down")]["bytes_per_s"] == 40 * 50
    assert b[("sim", "up")]["capacity"] == pytest.approx(92160 * 0.8)
    shared = serial_budget(streams, baud=921600, links=1)
    assert shared[("shared", "down")]["bytes_per_s"] == 93 * 250 + 40 * 50
    check_budget(serial_budget(firmware_streams(default_spec), baud=921600))  # the default rig fits
    with pytest.raises(BudgetError, match=r"sim link down: .*HIL_ACTUATOR_CONTROLS"):
        check_budget(serial_budget(firmware_streams(default_spec), baud=115200))


def test_hil_cli_refuses_a_budget_that_does_not_fit():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "hil",
            "configs/default.toml",
            "--target",
            "qemu-mps2-an385",
            "--baud",
            "57600",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "serial budget exceeded" in r.stderr and "DOES NOT FIT" in r.stderr


LEVEL_RUNS = [
    ("qemu-mps2-an385", "fixed", "default"),
    ("qemu-mps2-an386", "float", "default"),
    ("qemu-netduinoplus2", "fixed", "default"),
    ("qemu-netduino2", "fixed", "default"),
    ("qemu-microbit", "fixed", "microbit"),
]
REPLAYS = [
    ("fixed", "qemu-mps2-an385", "default"),
    ("float", "qemu-mps2-an386", "default"),
    ("float", "qemu-netduinoplus2", "default"),
    ("fixed", "qemu-netduino2", "default"),
    ("fixed", "qemu-microbit", "microbit"),
]


@pytest.mark.parametrize(("target", "numeric", "config"), LEVEL_RUNS)
def test_hil_level_scenario_passes_on_the_emulated_mcu(target, numeric, config, tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "hil",
            f"configs/{config}.toml",
            "--target",
            target,
            "--numeric",
            numeric,
            "--scenario",
            "level",
            "--out",
            str(tmp_path),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads(r.stdout)["level"]
    assert m["passed"] and not m["failures"]
    assert (tmp_path / "index.html").read_text().count(target) >= 1


def test_the_default_rig_at_1_khz_levels_on_the_emulated_m3(tmp_path):
    """The 1 kHz variant of the default rig (Ts = 1 ms): its design, fixed-point plan and firmware,
    flown through the level scenario on the emulated Cortex-M3. Its simulator link needs more
    than 921 600 baud (HIL_SENSOR and HIL_ACTUATOR_CONTROLS at 1 kHz: 93 kB/s one way)."""
    text = (CONFIGS / "default.toml").read_text()
    assert "Ts = 0.004" in text
    config = tmp_path / "default_1khz.toml"
    config.write_text(text.replace("Ts = 0.004", "Ts = 0.001").replace('name = "default"', 'name = "default_1khz"'))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "hil",
            str(config),
            "--target",
            "qemu-mps2-an385",
            "--scenario",
            "level",
            "--baud",
            "2000000",
            "--out",
            str(tmp_path / "out"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads(r.stdout)["level"]
    assert m["passed"] and not m["failures"]


@pytest.mark.parametrize(("numeric", "target", "config"), REPLAYS)
def test_a_recorded_sensor_sequence_gives_identical_outputs_on_host_and_qemu(built_firmware, numeric, target, config):
    from codegen.spec import load_spec

    spec = load_spec(f"configs/{config}.toml")
    host = built_firmware(spec, numeric=numeric)
    mcu = built_firmware(spec, numeric=numeric, target=target)
    n = round(2.0 / spec.control.Ts)
    with MavlinkSitl(host) as sim:
        sim.record = []
        flown = sim.run(spec, 2.0, lambda t: np.array([0.1 if t > 1 else 0.0, 0.05, 0.0]), PlantOptions(seed=3))
        recorded = sim.record
    setpoints = {0: (0.0, 0.05, 0.0), n // 2: (0.1, 0.05, 0.0)}
    with MavlinkSitl(host) as sim:
        on_host = sim.replay(recorded, setpoints)
    with MavlinkSitl(mcu, launcher=qemu_launcher(target, icount_shift=6), timeout=15) as sim:
        on_mcu = sim.replay(recorded, setpoints)
    assert len(recorded) == n and np.array_equal(on_host, flown.rotor)  # the replay reproduces the flight
    assert np.ptp(on_host[:, 0]) > 0.01  # the commands move: the comparison is not of constants
    np.testing.assert_array_equal(on_mcu, on_host)


@pytest.mark.parametrize("target", ["qemu-netduinoplus2", "qemu-netduino2"])
def test_an_stm32_whose_pll_does_not_lock_boots_on_hsi_and_says_so(default_spec, built_firmware, target):
    """QEMU 7.2 models no RCC, so the PLL never reports lock: the board layer's bounded wait gives
    up, the chip stays on HSI, and the vehicle says so at boot, again to the first ground-station
    heartbeat, and in SYS_STATUS (the attitude control loop unhealthy); it flies all the same."""
    from pymavlink.dialects.v20 import common as mav

    elf = built_firmware(default_spec, target=target)
    with MavlinkSitl(elf, launcher=qemu_launcher(target, icount_shift=6), timeout=15) as sim:
        sim.arm(True)
        g, m = np.array([0.0, 0.0, -default_spec.sensors.gravity]), np.array(default_spec.sensors.mag.field_ned)
        for k in range(300):
            if k % 250 == 0:
                sim.gcs_heartbeat()
            cmd = sim.step(1 + 4000 * k, np.zeros(3), g, m)
        sim.drain()
        texts = [x.text for x in sim.telemetry if x.get_type() == "STATUSTEXT"]
        status = [x for x in sim.telemetry if x.get_type() == "SYS_STATUS"][-1]
    assert texts.count("clock: PLL did not lock; running on HSI 16 MHz") == 2, texts
    bit = mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    assert status.onboard_control_sensors_present & bit and not status.onboard_control_sensors_health & bit
    assert np.all(cmd > 0.0)  # armed and flying on the fallback clock


def test_profile_counts_instructions_with_a_known_answer(default_spec):
    r = profile(default_spec, "qemu-mps2-an385", "fixed", steps=100)
    assert r["nop1000"] == pytest.approx(1002.0, abs=0.5)  # BL + 1000 NOP + BX LR
    ins = r["instructions"]
    parts = sum(ins[p] for p in ("convert", "ekf_predict", "ekf_update", "control_law", "mixer", "integrator"))
    assert parts == pytest.approx(ins["core_step"], rel=0.03)  # the parts add up to the whole step
    assert all(ins[p] > 0 for p in PARTS)
    assert r["sizes"]["flash"] < 64 * 1024 and r["sizes"]["ram"] < 16 * 1024


def test_the_worst_step_takes_the_saturating_forms_and_gives_the_same_integers(default_spec):
    """With no bound on the covariance at each step, the predict and every rank-one update take
    their saturating forms, which the benchmark times as the worst step; on the emulated M3 the
    core answers what it answers with the proofs, integer for integer."""
    proven = profile(default_spec, "qemu-mps2-an385", "fixed", steps=50)
    worst = profile(default_spec, "qemu-mps2-an385", "fixed", steps=50, unproven=True)
    assert worst["check"] == proven["check"]
    for part in ("ekf_predict", "ekf_update"):
        assert worst["instructions"][part] > 1.2 * proven["instructions"][part], part
    with pytest.raises(ValueError, match="fixed full EKF"):
        profile(default_spec, "qemu-mps2-an386", "float", steps=50, unproven=True)


def _pty_of(qemu):
    """The pseudo-terminal QEMU's ``-serial pty`` opened, as it prints it."""
    import re

    line = ""
    while "/dev/pts" not in line:
        line = qemu.stdout.readline()
        assert line, "QEMU printed no pty"
    return re.search(r"(/dev/pts/\d+)", line).group(1)


# size: three processes (QEMU, lqigdg hil --port, lqigdg gcs) started, watched and stopped in one flight
def test_a_board_on_a_serial_line_flies_for_a_ground_station_in_real_time(default_spec, tmp_path):
    """`lqigdg hil --port` against a one-link build on QEMU's UART0 exposed as a pty (a real
    serial line), while `lqigdg gcs --no-web` commands a pitch step through the forwarded link.

    The flight ends when the rig has held the step for a second, as the ground station's own
    forwarded telemetry shows (`gcs --out`), by SIGTERM: the HIL then prints the plant's true pitch.
    """
    import signal
    import socket

    from pymavlink import mavutil

    from hil.targets.qemu import qemu_binary

    elf = build_firmware(default_spec, tmp_path / "fw", target="qemu-mps2-an385", links=1)
    qemu = subprocess.Popen(
        [
            qemu_binary(),
            "-M",
            "mps2-an385",
            "-display",
            "none",
            "-monitor",
            "none",
            "-nodefaults",
            "-kernel",
            str(elf),
            "-serial",
            "pty",
            "-icount",
            "shift=6,sleep=off",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    gcs = hil = None
    watch_port = free_port(socket.SOCK_DGRAM)
    watch = mavutil.mavlink_connection(f"udpin:127.0.0.1:{watch_port}", dialect="common")
    try:
        pty = _pty_of(qemu)
        port = free_port(socket.SOCK_DGRAM)
        gcs = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "gcs",
                "--no-web",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--profile",
                "step",
                "--axes",
                "pitch",
                "--amplitude",
                "10",
                "--duration",
                "60",
                "--arm",
                "--out",
                f"127.0.0.1:{watch_port}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        hil = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "hil",
                "configs/default.toml",
                "--port",
                pty,
                "--duration",
                "60",
                "--gcs",
                f"127.0.0.1:{port}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        held_since, t_end = None, time.monotonic() + 50
        while time.monotonic() < t_end:  # the step, held for a second of vehicle time
            m = watch.recv_match(type="ATTITUDE", blocking=True, timeout=1.0)
            if m is None:
                continue
            if abs(math.degrees(m.pitch) - 10.0) < 0.5:
                held_since = m.time_boot_ms if held_since is None else held_since
                if m.time_boot_ms - held_since >= 1000:
                    break
            else:
                held_since = None
        hil.send_signal(signal.SIGTERM)
        hil_out, hil_err = hil.communicate(timeout=30)
        gcs.send_signal(signal.SIGTERM)  # ends its session as its duration would: disarm, summary
        out, _ = gcs.communicate(timeout=30)
    finally:
        watch.close()
        qemu.kill()
        qemu.wait()
        for p in (gcs, hil):
            if p is not None and p.poll() is None:
                p.kill()
    assert hil.returncode == 0, hil_err
    assert "shared down" in hil_err  # the one-link budget was checked
    pitch = float(hil_out.split("pitch ")[1].split("°")[0])
    assert abs(pitch - 10.0) < 1.0  # the step commanded by the ground station, flown on the emulated board
    assert "event: armed" in out and "lost 0 " in out


@pytest.mark.parametrize("numeric", ["fixed", "float"])
def test_the_nucleo_f401re_firmware_builds_with_warnings_as_errors(default_spec, tmp_path, numeric):
    """The real board cannot run here; it must build: .elf and .bin, vectors at the flash origin,
    no heap, and room to spare in the F401RE's 512 KiB flash and 96 KiB RAM."""
    from hil.targets.profile import elf_sizes

    elf = build_firmware(default_spec, tmp_path, numeric=numeric, target="nucleo-f401re")
    assert elf.with_suffix(".bin").stat().st_size > 10_000
    heads = subprocess.run(["arm-none-eabi-objdump", "-h", str(elf)], capture_output=True, text=True, check=True)
    vec = next(ln.split() for ln in heads.stdout.splitlines() if ".isr_vector" in ln)
    assert vec[3] == "08000000" and int(vec[2], 16) == 4 * (16 + 85)  # 16 exceptions + 85 STM32F401 IRQs
    syms = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    assert "USART2_IRQHandler" in syms and " malloc" not in syms and "_sbrk" not in syms
    sizes = elf_sizes(elf)
    assert sizes["flash"] < 512 * 1024 // 4 and sizes["ram"] < 96 * 1024 // 4
    cli = [sys.executable, "-m", "codegen.cli", "hil", "configs/default.toml", "--target", "nucleo-f401re"]
    r = subprocess.run([*cli, "--build", str(tmp_path / "cli"), "--numeric", numeric], capture_output=True, text=True)
    assert r.returncode == 0 and "st-flash write" in r.stdout


class _QemuBoard:
    """A QEMU ``machine`` running ``elf``, its ground-station UART a pty that a pymavlink link
    reads (the machine's other UARTs, ``others``, unconnected), its monitor a Unix socket;
    ``preload`` maps flash addresses to bytes that QEMU's loader writes before the firmware starts
    (the state a power cut left in the flash)."""

    def __init__(self, elf, tmp_path, machine="microbit", preload=(), baud=1_000_000, others=0):
        from hil.targets.qemu import qemu_binary

        self.monitor = tmp_path / "monitor.sock"
        loaders = []
        for k, (addr, data) in enumerate(preload):
            image = tmp_path / f"preload{k}.bin"
            image.write_bytes(data)
            loaders += ["-device", f"loader,file={image},addr={addr:#x},force-raw=on"]
        self.baud = baud
        self.qemu = subprocess.Popen(
            [
                qemu_binary(),
                "-M",
                machine,
                "-display",
                "none",
                "-nodefaults",
                "-kernel",
                str(elf),
                *loaders,
                "-serial",
                "pty",
                *["-serial", "null"] * others,
                "-monitor",
                f"unix:{self.monitor},server=on,wait=off",
                "-icount",
                "shift=4,sleep=off",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.texts = []
        self.link = None

    def __enter__(self):
        from pymavlink import mavutil

        import groundstation  # noqa: F401  (MAVLink 2 framing, before mavutil is imported)

        try:
            self.link = mavutil.mavlink_connection(
                _pty_of(self.qemu), baud=self.baud, source_system=255, source_component=190, dialect="common"
            )
        except BaseException:
            self.qemu.kill()
            raise
        return self

    def __exit__(self, *exc):
        if self.link is not None:
            self.link.close()
        self.qemu.kill()
        self.qemu.wait()

    def wait(self, want, timeout=20.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.link.recv_match(blocking=True, timeout=0.5)
            if m is not None and m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m is not None and want(m):
                return m
        raise AssertionError(f"no answer from the board; it said {self.texts}")

    def reset(self):
        import socket

        with socket.socket(socket.AF_UNIX) as s:  # QEMU's monitor: the machine reset, as a power cycle
            s.connect(str(self.monitor))
            s.settimeout(10.0)
            s.sendall(b"system_reset\n")
            said = b""
            while said.count(b"(qemu)") < 2:  # its prompt again: the command has run
                chunk = s.recv(4096)
                assert chunk, said
                said += chunk
        self.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("lqigdg "))

    def read(self, name):
        for _ in range(10):  # the board may still be starting: asked again until it answers
            self.link.mav.param_request_read_send(1, 1, name.encode(), -1)
            try:
                return self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 2.0).param_value
            except AssertionError:
                continue
        raise AssertionError(f"no PARAM_VALUE {name}; the board said {self.texts}")


@pytest.fixture(scope="module")
def microbit_build(tmp_path_factory):
    from codegen.spec import load_spec

    spec = load_spec(CONFIGS / "microbit.toml")
    return spec, build_firmware(spec, tmp_path_factory.mktemp("microbit"), target="qemu-microbit")


def test_the_micro_bit_keeps_its_parameters_in_flash_across_a_reset(microbit_build, tmp_path):
    """The nRF51's NVMC, as QEMU emulates it: a parameter set over the serial line is written to
    a flash page, and after the machine is reset the firmware boots with it; MAV_CMD_PREFLIGHT_STORAGE
    reset (param 1 = 2) stores the defaults, which the next boot then has."""
    from pymavlink import mavutil

    with _QemuBoard(microbit_build[1], tmp_path) as board:
        assert board.read("SR_IMU") == 50.0 and "storage: parameters loaded" not in board.texts  # erased flash
        board.link.mav.param_set_send(1, 1, b"SR_IMU", 25.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        board.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SR_IMU" and m.param_value == 25.0)
        board.texts.clear()
        board.reset()
        assert board.read("SR_IMU") == 25.0
        assert "storage: parameters loaded" in board.texts
        board.link.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_STORAGE, 0, 2, 0, 0, 0, 0, 0, 0)
        ack = board.wait(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavutil.mavlink.MAV_CMD_PREFLIGHT_STORAGE
        )
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        board.reset()
        assert board.read("SR_IMU") == 50.0


def _flash_page(record, length_written=True):
    """A 1 KiB storage page as the nRF51 board writes it: the length word, then the record's words,
    the rest erased (0xFF); with ``length_written`` False, as a power cut before that last word leaves it."""
    import struct

    length = struct.pack("<I", len(record) if length_written else 0xFFFFFFFF)
    return (length + record).ljust(1024, b"\xff")


def test_a_power_cut_in_a_micro_bit_flash_write_leaves_the_previous_record(microbit_build, tmp_path):
    """The flash states a power cut leaves in the newer page, written into the emulated flash
    before boot: a page whose length word was never written, and one whose words were half
    programmed (a programmed bit goes from 1 to 0, so a cut word keeps 1s it should have cleared).
    The board boots with the older, whole record in both; the whole newer page is taken (the control)."""
    from hil.build.fuzz import storage_record

    spec, elf = microbit_build
    slot0, slot1 = 0x3F800, 0x3FC00  # the last two 1 KiB pages of the 256 KiB flash
    older = _flash_page(storage_record(spec, 1, values={"SR_IMU": 25.0}))
    newer = storage_record(spec, 2, values={"SR_IMU": 40.0})
    half = bytearray(_flash_page(newer))
    half[40:48] = bytes(b | 0xF0 for b in half[40:48])  # two words of the parameters, half programmed
    assert bytes(half) != _flash_page(newer)
    cases = [(_flash_page(newer, length_written=False), 25.0), (bytes(half), 25.0), (_flash_page(newer), 40.0)]
    for page, want in cases:
        with _QemuBoard(elf, tmp_path, preload=[(slot0, older), (slot1, page)]) as board:
            assert board.read("SR_IMU") == want, board.texts


def test_an_stm32_board_under_qemu_says_its_flash_does_not_write(default_spec, tmp_path):
    """QEMU's STM32F205 has no model of the flash interface: the sector the storage driver erases
    stays as it was, the driver's check finds it so, and the vehicle says that its storage write
    failed, once, and answers PREFLIGHT_STORAGE write with FAILED rather than claiming a save.
    (On a real part the same driver programs the sector; that is compiled here, not run.)"""
    from pymavlink import mavutil

    elf = build_firmware(default_spec, tmp_path / "fw", target="qemu-netduino2")
    with _QemuBoard(elf, tmp_path, machine="netduino2", baud=921_600, others=1) as board:
        board.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == "storage: write failed, off until reboot")
        board.link.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert board.read("SR_IMU") == 50.0
        board.link.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_STORAGE, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = board.wait(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavutil.mavlink.MAV_CMD_PREFLIGHT_STORAGE
        )
        assert ack.result == mavutil.mavlink.MAV_RESULT_FAILED
        assert board.texts.count("storage: write failed, off until reboot") == 1
