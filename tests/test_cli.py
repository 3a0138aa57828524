"""The ``lqigdg design`` command as a user runs it: output, JSON, exit status."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS, free_port, raw_config
from test_game import value_iteration


def run(*args):
    return subprocess.run([sys.executable, "-m", "codegen.cli", *args], capture_output=True, text=True, timeout=120)


def test_design_default_prints_tables_and_exits_0():
    r = run("design", str(CONFIGS / "default.toml"))
    assert r.returncode == 0, r.stderr
    for word in (
        "== roll",
        "== pitch",
        "== yaw",
        "saddle",
        "Rd minimum",
        "Ts maximum",
        "margins",
        "design FEASIBLE",
    ):
        assert word in r.stdout


def test_design_json_lets_anyone_rederive_the_gains():
    r = run("design", str(CONFIGS / "default.toml"), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["channels"]) == {"roll", "pitch", "yaw"}
    for c in out["channels"].values():
        assert c["state_order"] == ["rate", "angle_err", "int_angle_err"]
        A, Bu, Bd, Q, W, N = (np.array(c[k]) for k in ("A", "Bu", "Bd", "Q", "W", "N"))
        assert W[1, 1] < 0  # disturbance block negative
        B = np.hstack([Bu, Bd])
        P = value_iteration(A, B, Q, W, N)
        F = np.linalg.solve(W + B.T @ P @ B, B.T @ P @ A + N.T)
        np.testing.assert_allclose(np.array(c["K"]), F[:1], rtol=1e-6)
        np.testing.assert_allclose(np.array(c["Kd"]), -F[1:], rtol=1e-6)
        assert all(v["ok"] for v in c["checks"].values())
        assert c["rd_min"] < c["Rd"] and c["ts_max"] > c["Ts"]
        assert np.array(c["K_lqr"]).shape == (1, 3)


def test_design_continuous_json():
    r = run("design", str(CONFIGS / "default.toml"), "--json", "--continuous")
    c = json.loads(r.stdout)["channels"]["roll"]
    assert c["time"] == "continuous"
    A, Bu, Q, K = (np.array(c[k]) for k in ("A", "Bu", "Q", "K"))
    P = np.array(c["P"])
    S = Bu @ Bu.T * (1 / c["R"] - 1 / c["Rd"])
    np.testing.assert_allclose(A.T @ P + P @ A + Q - P @ S @ P, 0.0, atol=1e-9)
    np.testing.assert_allclose(K, Bu.T @ P / c["R"], rtol=1e-12)


def test_infeasible_paper_design_exits_2_and_emits_no_gains():
    r = run("design", str(CONFIGS / "paper.toml"), "--json")
    assert r.returncode == 2
    assert "pitch" in r.stderr and "saddle" in r.stderr
    assert "raise Rd" in r.stderr and "lower Ts" in r.stderr
    out = json.loads(r.stdout)
    assert out["feasible"] is False
    for c in out["channels"].values():
        assert c["K"] is None and c["Kd"] is None and c["P"] is None and c["K_lqr"] is None
    r = run("design", str(CONFIGS / "paper.toml"))
    assert r.returncode == 2 and "K      =" not in r.stdout


def test_bad_spec_exits_2_naming_file_and_key(tmp_path):
    import tomllib  # noqa: F401

    d = raw_config("default")
    text = (CONFIGS / "default.toml").read_text().replace("Ts = 0.004", "Ts = -0.004")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    r = run("design", str(bad))
    assert r.returncode == 2
    assert f"{bad}: control.Ts: must be > 0" in r.stderr
    assert d["control"]["Ts"] == 0.004


def test_paper_augmentation_mode_exits_2_naming_the_mode(tmp_path):
    text = (CONFIGS / "paper.toml").read_text().replace('augmentation = "integral_error"', 'augmentation = "paper"')
    p = tmp_path / "lit.toml"
    p.write_text(text)
    r = run("design", str(p))
    assert r.returncode == 2
    assert "not stabilisable" in r.stderr and "int_rate" in r.stderr


@pytest.mark.parametrize("args", [[], ["design"], ["nope"]])
def test_usage_errors_exit_2_with_a_usage_line_and_no_traceback(args):
    r = run(*args)
    assert r.returncode == 2
    assert r.stderr.startswith("usage: lqigdg") and "Traceback" not in r.stderr


HEAVY = ("numba", "pyarrow", "dask", "distributed", "bokeh", "matplotlib", "scipy", "control", "sympy", "jinja2")


def _heavy_loaded(argv, exit_code):
    """Run ``lqigdg ARGV`` in a fresh interpreter; returns the process (its stderr the command's
    own) and the heavy packages loaded by the time it exited with ``exit_code``."""
    code = (  # argparse exits (--help, a usage error); a command returns its exit status
        "import sys\n"
        "from codegen.cli import main\n"
        "try:\n"
        f"    rc = main({argv!r})\n"
        "except SystemExit as e:\n"
        "    rc = e.code\n"
        f"assert rc == {exit_code}, rc\n"
        f"print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r, set(r.stdout.splitlines()[-1].split()) if r.stdout.strip() else set()


@pytest.mark.parametrize(
    "command", [None, "design", "generate", "gcs", "mavproxy-modes", "sitl", "hil", "identify", "campaign"]
)
def test_help_loads_no_heavy_module(command):
    """``lqigdg [COMMAND] --help`` builds every subcommand's parser and prints, importing none of the
    numerical, distributed or plotting packages: each subcommand imports what it uses when it runs."""
    r, loaded = _heavy_loaded(["--help"] if command is None else [command, "--help"], 0)
    assert "usage: lqigdg" in r.stdout
    assert not loaded, f"--help loaded {' '.join(sorted(loaded))}"


@pytest.mark.parametrize(
    "bad", [["--runs", "0"], ["--controllers", "game,pid"], ["--vary", "inertia.Jxx=uniform(0.01,0.02)"]]
)
def test_a_refused_campaign_loads_neither_dask_nor_the_flight_code(tmp_path, bad):
    """Bad campaign input is refused (exit 2) before Dask, pyarrow and the simulator load."""
    argv = ["campaign", str(CONFIGS / "default.toml"), "--scenario", "level", "--runs", "2"]
    r, loaded = _heavy_loaded([*argv, "--out", str(tmp_path / "c"), *bad], 2)
    assert r.stderr.startswith("lqigdg: error: ") and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not {"numba", "pyarrow", "dask", "distributed"} & loaded, loaded


def test_a_replay_that_is_no_tlog_is_refused_before_the_dashboard_loads(tmp_path):
    """``gcs --replay`` of a file that is not a tlog is refused (exit 2) before Bokeh loads."""
    bad = tmp_path / "flight.tlog"
    bad.write_text("#!/bin/sh\n")
    r, loaded = _heavy_loaded(["gcs", "--replay", str(bad), "--web", "127.0.0.1:1"], 2)
    assert r.stderr.startswith("lqigdg: error: gcs: ") and str(bad) in r.stderr, r.stderr
    assert not {"bokeh", "matplotlib", "numba"} & loaded, loaded


def test_progress_is_a_bar_on_a_terminal_and_one_line_elsewhere():
    import io
    import os
    import pty
    import select

    from codegen.cli import ProgressBar

    pipe = io.StringIO()
    bar = ProgressBar(pipe, "level game ", every=0.0)
    for i in range(50):
        bar.update(i / 50)
    bar.done("PASS")
    assert pipe.getvalue() == "  level game  PASS\n"
    leader, follower = pty.openpty()
    with os.fdopen(follower, "w") as tty:
        bar = ProgressBar(tty, "level game ", every=0.0)
        for i in range(50):
            bar.update(i / 50)
        bar.done("PASS")
    shown = b""
    while select.select([leader], [], [], 0.2)[0]:
        try:
            shown += os.read(leader, 65536)
        except OSError:  # the terminal's other end is closed: everything has been read
            break
    shown = shown.decode()
    os.close(leader)
    assert shown.count("\r") >= 50 and "[###" in shown and shown.rstrip().endswith("PASS")


@pytest.mark.parametrize("name", ["bin/run.tlog", "sitl.elf", "bin/flight.TLOG"])
def test_a_log_path_is_read_never_run(tmp_path, name):
    """An executable named like a log (pymavlink's autodetection runs paths with /bin/ or .elf):
    replay, identify and --connect refuse it in one line, exit 2, and it never runs."""
    marker = tmp_path / "ran"
    exe = tmp_path / name
    exe.parent.mkdir(parents=True, exist_ok=True)
    exe.write_text(f"#!/bin/sh\ntouch {marker}\n")
    exe.chmod(0o755)
    for args in (
        ["gcs", "--replay", str(exe), "--web", "127.0.0.1:1"],
        ["identify", str(exe), "--config", "configs/default.toml", "-o", str(tmp_path / "o.toml")],
        ["gcs", "--no-web", "--connect", str(exe), "--duration", "1"],
    ):
        r = subprocess.run([sys.executable, "-m", "codegen.cli", *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
        assert str(exe) in r.stderr
    assert not marker.exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["gcs", "--no-web", "--connect", "udpin:nonsense", "--duration", "1"], "udpin:HOST:PORT"),
        (["gcs", "--no-web", "--connect", "udpin:127.0.0.1:99999", "--duration", "1"], "port from 1 to 65535"),
        (["gcs", "--no-web", "--connect", "tcp:127.0.0.1:abc", "--duration", "1"], "tcp:HOST:PORT"),
        (["gcs", "--web", "127.0.0.1:99999"], "port from 1 to 65535"),
        (["sitl", "configs/default.toml", "--live", "inf"], "finite"),
        (["sitl", "configs/default.toml", "--live", "5", "--gcs", "[::1]:14550"], "no IPv4 address"),
        (["sitl", "configs/default.toml", "--live", "5", "--gcs", "no.such.host.invalid:14550"], "no IPv4 address"),
        (["gcs", "--no-web", "--out", "nope", "--duration", "1"], "--out wants HOST:PORT"),
        (["gcs", "--no-web", "--out", "no.such.host.invalid:14551", "--duration", "1"], "no IPv4 address"),
        (["gcs", "--replay", "x.tlog", "--out", "127.0.0.1:14551"], "a replay has none"),
        (["gcs", "--calibrate", "gyro"], "headless options"),
        (["gcs", "--no-web", "--stream", "NO_SUCH_MESSAGE=5", "--duration", "1"], "--stream wants MESSAGE=HZ"),
        (["gcs", "--no-web", "--stream", "HIGHRES_IMU=0", "--duration", "1"], "--stream wants MESSAGE=HZ"),
        (["gcs", "--replay", "x.tlog", "--stream", "HIGHRES_IMU=250"], "a replay has none"),
        (["sitl", "configs/default.toml", "--build", "out/x", "--live", "5"], "only builds"),
        (["hil", "configs/microbit.toml", "--target", "qemu-microbit", "--numeric", "float"], "fixed core only"),
    ],
)
def test_bad_addresses_and_durations_are_one_line_and_exit_2(args, message):
    r = subprocess.run([sys.executable, "-m", "codegen.cli", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr


def test_replay_of_an_empty_or_foreign_file_is_one_line(tmp_path):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    text = tmp_path / "notes.tlog"
    text.write_text("these are not MAVLink packets\n")
    for path, reason in ((empty, "empty"), (text, "not a telemetry log")):
        r = subprocess.run(
            [sys.executable, "-m", "codegen.cli", "gcs", "--replay", str(path), "--web", "127.0.0.1:1"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 2 and reason in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_sitl_live_resolves_localhost_for_the_firmware():
    """`--gcs localhost:P` once waited 11 s for "the firmware did not connect"; it is 127.0.0.1."""
    import socket

    port = free_port(socket.SOCK_DGRAM)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "sitl",
            "configs/default.toml",
            "--live",
            "1",
            "--gcs",
            f"localhost:{port}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "final attitude (true)" in r.stdout and "udp 127.0.0.1:" in r.stderr


def test_the_printed_mode_map_is_json_even_when_the_shell_has_emptied_its_destination(tmp_path):
    """``lqigdg mavproxy-modes > ~/.pymavlink/custom_mode_map.json``: the shell truncates the file
    before pymavlink, imported by the command, reads it and complains on stdout."""
    (tmp_path / ".pymavlink").mkdir()
    dest = tmp_path / ".pymavlink" / "custom_mode_map.json"
    with dest.open("w") as f:
        r = subprocess.run(
            [sys.executable, "-m", "codegen.cli", "mavproxy-modes"],
            stdout=f,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
            env={**os.environ, "HOME": str(tmp_path)},
        )
    assert r.returncode == 0, r.stderr
    assert "STANDBY" in json.loads(dest.read_text())["2"].values()


def test_installing_the_mode_map_refuses_a_file_that_is_not_one_and_leaves_it(tmp_path):
    dest = tmp_path / "map.json"
    dest.write_text("[1, 2]")
    r = run("mavproxy-modes", "--install", str(dest))
    assert r.returncode == 2 and f"{dest} is not a mode map" in r.stderr and len(r.stderr.splitlines()) == 1
    assert dest.read_text() == "[1, 2]"
    fresh = tmp_path / "new" / "folder" / "map.json"
    r = run("mavproxy-modes", "--install", str(fresh))
    assert r.returncode == 0 and json.loads(fresh.read_text())["2"]["17039360"] == "STANDBY", r.stderr


def test_hil_lists_its_targets_with_part_core_and_links():
    from hil.targets import TARGETS

    r = run("hil", "--list-targets")
    assert r.returncode == 0, r.stderr
    rows = {line.split()[0]: line for line in r.stdout.splitlines()[1:]}
    assert set(rows) == {n for n, t in TARGETS.items() if t.bare_metal}
    assert "STM32F401RE, Cortex-M4F" in rows["nucleo-f401re"] and "a real board" in rows["nucleo-f401re"]
    assert "QEMU -M microbit" in rows["qemu-microbit"] and "1 link" in rows["qemu-microbit"]
    assert rows["qemu-microbit"].endswith("; fixed") and rows["qemu-mps2-an385"].endswith("; fixed/float")
    bare = run("hil")
    assert bare.returncode == 2 and "--list-targets" in bare.stderr and len(bare.stderr.splitlines()) == 1
