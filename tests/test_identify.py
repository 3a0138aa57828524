"""Identification against a known truth (the paper's identified ρ on the default rig): unbiased
without noise, error bars that cover the truth with it, refusals where the data cannot tell,
the documented recording path end to end, and bad logs."""

import struct
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from codegen.spec import RHO_NAMES, load_spec
from groundstation.profiles import make_profile
from hil.identify import IdentificationError, identify, load_csv, load_log, load_tlog

from conftest import CONFIGS
from identify_data import fly_plan, truth_spec

pytestmark = pytest.mark.xdist_group("identify")  # its module fixtures are built once, on one worker


@pytest.fixture(scope="module")
def clean_logs(tmp_path_factory):
    """The plan without sensor noise or gyro bias (quantisation kept)."""
    spec = truth_spec(gyro_bias=False)
    return spec, fly_plan(spec, tmp_path_factory.mktemp("clean"), 10, noise=False)


@pytest.fixture(scope="module")
def noisy_runs(tmp_path_factory):
    """The plan with the declared sensor noise and gyro bias, three seeds."""
    spec = truth_spec()
    return spec, [fly_plan(spec, tmp_path_factory.mktemp(f"noisy{k}"), 100 + 10 * k) for k in range(3)]


def test_without_noise_every_parameter_is_within_a_fifth_of_a_percent(clean_logs):
    """What is left is the sensors' quantisation, which is not white: γ1, the weakest excited
    parameter, comes out about 0.1 % off (the flight's details move it by a few hundredths of a
    percent), the others within 0.03 %."""
    spec, logs = clean_logs
    fit = identify(spec, logs, start=load_spec(CONFIGS / "paper.toml").rho)
    for n in RHO_NAMES:
        assert fit.rho[n] == pytest.approx(spec.rho[n], rel=2e-3), n
        assert fit.identified[n]
    assert fit.tau == pytest.approx(spec.rotor.time_constant, rel=1e-3)


def test_with_noise_the_reported_errors_cover_the_truth(noisy_runs):
    """Three seeds (benchmarks/bench_identify.py runs eight): the truth within 3 reported standard
    errors for every parameter, and the errors neither far too small nor inflated."""
    spec, runs = noisy_runs
    z = []
    for logs in runs:
        fit = identify(spec, logs)
        assert all(fit.identified.values())
        z.append([abs(fit.rho[n] - spec.rho[n]) / fit.stderr[n] for n in RHO_NAMES])
        # estimated too: roll and pitch rate biases (the yaw rate's enters only the small inertial couplings)
        np.testing.assert_allclose(np.median(fit.gyro_bias, axis=0)[:2], spec.sensors.gyro.bias[:2], atol=2e-3)
    z = np.array(z)
    assert np.all(z < 3.0), z
    assert 0.3 < np.median(z) < 1.5, z  # honest normal errors give a median of 0.67


def test_a_wrong_rotor_time_constant_is_found_not_absorbed(tmp_path):
    """τ is fitted, and the input gains, where a wrong τ would be absorbed, keep the truth within 3σ;
    with τ held at the spec's wrong value they do not (the test can fail). The couplings' coverage
    is the noise test's."""
    rig = truth_spec(tau=0.07)  # the rig's rotors; the spec says 0.05 s
    logs = fly_plan(rig, tmp_path, 7)
    fit = identify(truth_spec(), logs)
    assert abs(fit.tau - 0.07) < 3 * fit.tau_stderr + 1e-4
    gains = ("alpha3", "beta3", "gamma2")
    for n in gains:
        assert abs(fit.rho[n] - rig.rho[n]) < 3 * fit.stderr[n], n
    held = identify(truth_spec(), logs, estimate_tau=False)
    assert max(abs(held.rho[n] - rig.rho[n]) / held.stderr[n] for n in gains) > 4.0


@pytest.mark.parametrize("case", ["noise", "rotor range"])
def test_a_model_or_noise_the_spec_does_not_describe_is_flagged(tmp_path, case):
    """The residual check: 10x the declared gyro noise, or Ω_max 10 % above the spec's."""
    spec = truth_spec()
    if case == "noise":
        rig = truth_spec(noise_scale=10.0)
    else:
        rig = replace(spec, rotor=replace(spec.rotor, omega_max=1.1 * spec.rotor.omega_max))
    fit = identify(spec, fly_plan(rig, tmp_path, 100))
    flagged = [w for w in fit.warnings if "the declared gyro noise" in w]
    assert flagged
    assert max(fit.residual_ratio.values()) > (5.0 if case == "noise" else 2.0)
    clean = identify(spec, fly_plan(spec, tmp_path, 100))
    assert max(clean.residual_ratio.values()) < 1.1 and not any("gyro noise" in w for w in clean.warnings)


def test_a_hover_log_is_refused_naming_what_to_fly(tmp_path):
    from hil.identify.plan import PLAN

    rig = truth_spec()
    (log,) = fly_plan(rig, tmp_path, 7, plan=[replace(PLAN[0], amplitude_deg=0.0)])
    fit = identify(rig, [log])
    assert set(fit.not_identified) >= {"alpha1", "alpha2", "beta1", "beta2", "gamma1"}
    for n in RHO_NAMES:  # what is still called identified is within its error bar
        if fit.identified[n]:
            assert abs(fit.rho[n] - rig.rho[n]) < 3 * fit.stderr[n], n
    cfg = tmp_path / "truth.toml"
    text, d = (CONFIGS / "paper_identified.toml").read_text(), (CONFIGS / "default.toml").read_text()
    cfg.write_text(text[: text.index("[control]")] + d[d.index("[control]") :])
    out = tmp_path / "rig_id.toml"
    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "identify", log.path, "--config", str(cfg), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and not out.exists()
    last = r.stderr.strip().splitlines()[-1]
    assert "not identified: alpha1, alpha2, beta1, beta2, gamma1" in last and "experiment 4" in last
    assert "--profile multisine --axes all" in last
    r = subprocess.run(
        [sys.executable, "-m", "codegen.cli", "identify", log.path, "--config", str(cfg), "-o", str(out), "--partial"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0 and "not identified here: the start value" in out.read_text()


def test_a_log_not_at_the_control_rate_is_refused(clean_logs):
    spec, logs = clean_logs
    slow = [replace(lg, t=lg.t[::25], cmd=lg.cmd[::25], rates=lg.rates[::25]) for lg in logs]
    with pytest.raises(IdentificationError, match="sampled at 10 Hz, the control rate is 250 Hz"):
        identify(spec, slow)


def test_the_documented_path_sitl_plan_then_identify_from_its_tlogs(tmp_path):
    """``lqigdg sitl --scenario identify`` records the plan through the MAVLink firmware and the
    ground-station library (streams at the control rate); ``lqigdg identify`` reads the tlogs."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "sitl",
            str(CONFIGS / "default.toml"),
            "--scenario",
            "identify",
            "--out",
            str(tmp_path / "logs"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    tlogs = sorted((tmp_path / "logs").glob("exp*.tlog"))
    assert len(tlogs) == 5 and "--stream HIGHRES_IMU=250 --stream ACTUATOR_OUTPUT_STATUS=250" in r.stdout
    fitted, check = tlogs[:4], tlogs[4]  # experiments 1-4; 5 is the validation flight
    assert check.name.startswith("exp5") and f"--validate {check}" in r.stdout
    out = tmp_path / "rig_id.toml"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "codegen.cli",
            "identify",
            *map(str, fitted),
            "--validate",
            str(check),
            "--config",
            str(CONFIGS / "default.toml"),
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "cluster-robust" in r.stdout and "held-out" in r.stdout
    line = r.stdout.split("never fitted (fit %):")[1].splitlines()[1]
    fit_pct = [float(x.split()[-1]) for x in line.split(": ", 1)[1].split(", ")]
    assert len(fit_pct) == 3 and min(fit_pct) > 95.0, line  # the flight no fit saw, predicted
    from codegen.model import RigModel

    truth = RigModel.from_spec(load_spec(CONFIGS / "default.toml")).rho
    got = load_spec(out)
    assert got.model_form == "identified"
    for line in r.stdout.splitlines():
        name = line.split(" ")[0]
        if name in truth:
            se = float(line.split("± ")[1].split(" ")[0])
            assert abs(got.rho[name] - truth[name]) < 3 * se, line


def test_a_tlog_whose_streams_changed_uses_its_steady_part_and_says_so(tmp_path):
    from pymavlink.dialects.v20 import common as mav

    from groundstation import commands
    from hil.build import build_firmware
    from hil.sim.lockstep import MavlinkSitl
    from hil.sim.plant import Plant, PlantOptions

    spec = truth_spec()
    exe = build_firmware(spec, tmp_path / "fw")
    tlog = tmp_path / "roll.tlog"
    prof = make_profile("chirp", axes="roll", amplitude_deg=15, freq=0.3, duration=8)
    plant = Plant(spec, PlantOptions(seed=21))
    with MavlinkSitl(exe, tlog=tlog) as sim:
        sim.arm(True)
        for k in range(round(8.0 / spec.control.Ts)):  # 2 s at the default rates, then 6 s at the control rate
            if k == round(2.0 / spec.control.Ts):
                for msg_id in (mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS):
                    commands.set_message_interval(sim.link, msg_id, round(spec.control.Ts * 1e6))
            if k % 250 == 0:
                sim.gcs_heartbeat()
            sim.set_attitude(*prof(plant.t))
            plant.step(sim.exchange(plant))
    log = load_tlog(tlog)
    assert np.allclose(np.diff(log.t), spec.control.Ts) and len(log.t) > 1400
    assert any("the longest stretch at one rate (250 Hz)" in n for n in log.notes)
    fit = identify(spec, [log], start=load_spec(CONFIGS / "paper.toml").rho)
    assert abs(fit.rho["alpha3"] - spec.rho["alpha3"]) < 3 * fit.stderr["alpha3"]
    assert any("longest stretch" in w for w in fit.warnings)  # said again with the result
    truncated = tmp_path / "cut.TLOG"  # a recording cut mid-packet, upper-case extension
    truncated.write_bytes(tlog.read_bytes()[:-7])
    cut = load_log(truncated)
    assert any("truncated packet" in n for n in cut.notes) and len(cut.t) > 1400


def _write(tmp_path, data, name="bad.csv"):
    p = tmp_path / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


HEADER = "t,cmd1,cmd2,cmd3,cmd4,p,q,r\n"
ROWS = [f"{k * 0.004:.3f},0.3,0.3,0.3,0.3,0,0,0\n" for k in range(1000)]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("t,cmd1\n0,0\n", "missing columns"),
        (HEADER + "".join(ROWS[:100]), "too short"),
        (HEADER + "".join(ROWS[:500]) + "2.0,0.3,nan,0.3,0.3,0,0,0\n" + "".join(ROWS[501:]), "line 502: NaN or Inf"),
        (HEADER + "".join(ROWS[:300]) + "1.2,0.3,0.3\n" + "".join(ROWS[301:]), "line 302: 3 values, the header has 8"),
        (
            HEADER.encode() + b"".join(r.encode() for r in ROWS[:10]) + b"0.04,0.3,\xff,0.3,0.3,0,0,0\n",
            "line 12: not UTF-8",
        ),
        (HEADER + "".join(ROWS[:10]) + "0.04,30,30,30,30,0,0,0\n" + "".join(ROWS[11:]), "line 12: rotor command 30"),
        (HEADER + "".join(ROWS[:10]) + "0.04,0.3,x,0.3,0.3,0,0,0\n", "line 12: a value is not a number"),
    ],
    ids=["columns", "short", "nan", "short-row", "utf8", "percent", "text"],
)
def test_bad_csv_logs_name_the_file_and_line(tmp_path, content, message):
    with pytest.raises(IdentificationError, match=message):
        load_csv(_write(tmp_path, content))


def test_a_csv_with_a_byte_order_mark_and_odd_extensions(tmp_path):
    p = _write(tmp_path, "\ufeff" + HEADER + "".join(ROWS), name="log.CSV")
    assert len(load_log(p).t) == 1000  # the BOM is not part of the first column's name
    with pytest.raises(IdentificationError, match=r"notes\.txt: not a log"):
        load_log(_write(tmp_path, HEADER, name="notes.txt"))


def test_the_identify_command_refuses_bad_input_in_one_line(tmp_path):
    bad = _write(tmp_path, HEADER + "".join(ROWS[:10]) + "0.04,30,30,30,30,0,0,0\n" + "".join(ROWS[11:]))
    for args, message in [([str(bad)], "outside 0..1"), (["x.tlog"], "x.tlog: cannot read")]:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "codegen.cli",
                "identify",
                *args,
                "--config",
                str(CONFIGS / "default.toml"),
                "-o",
                str(tmp_path / "o.toml"),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1


def test_tlogs_without_the_streams_or_empty_are_refused(tmp_path):
    from pymavlink.dialects.v20 import common as mav

    beats = tmp_path / "heartbeats.tlog"  # a telemetry log, but not of an identification flight
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav.MAVLink(None, srcSystem=1, srcComponent=1))
    beats.write_bytes(b"".join(struct.pack(">Q", 10**6 * k) + hb for k in range(5)))
    with pytest.raises(IdentificationError, match="needs HIGHRES_IMU and ACTUATOR_OUTPUT_STATUS"):
        load_tlog(beats)
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(IdentificationError, match=r"empty\.tlog: empty"):
        load_tlog(empty)


def test_fit_plots_are_written(clean_logs, tmp_path):
    from hil.identify import plot_fits

    spec, logs = clean_logs
    fit = identify(spec, logs)
    pngs = plot_fits(spec, fit, logs[:1], tmp_path)
    assert len(pngs) == 1 and pngs[0].name == f"{Path(logs[0].path).stem}_fit.png"
    import matplotlib.image

    img = matplotlib.image.imread(pngs[0])[..., :3]
    assert img.shape[:2] == (720, 810)  # 9 × 8 inches at 90 dpi

    def drawn(part, rgb):
        return int((np.abs(part - np.array(rgb)).max(axis=-1) < 0.05).sum())

    for k, panel in enumerate(np.array_split(img, 3, axis=0)):  # roll, pitch and yaw rate
        assert drawn(panel, (0.0, 0.0, 0.0)) > 200, k  # measured
        assert drawn(panel, (0.122, 0.467, 0.706)) > 200, k  # simulated with the identified ρ and τ
    assert drawn(img, (0.839, 0.153, 0.157)) > 0  # the start's, dashed, mostly under the identified one


def test_profiles_prbs_is_binary_and_multisine_moves_every_axis_at_its_own_frequency():
    a = make_profile("prbs", axes="pitch", amplitude_deg=5, freq=2.0, duration=10)
    vals = {round(float(np.rad2deg(a(t)[1])), 9) for t in np.arange(0, 10, 0.01)}
    assert vals == {5.0, -5.0}
    m = make_profile("multisine", axes="all", amplitude_deg=15, freq=0.3, duration=15)
    t = np.arange(0, 60, 0.004)
    x = np.array([m(tt) for tt in t])
    peaks = [np.fft.rfftfreq(len(t), 0.004)[np.argmax(np.abs(np.fft.rfft(x[:, i])))] for i in range(3)]
    np.testing.assert_allclose(peaks, [0.3, 0.45, 0.2], atol=0.02)
    np.testing.assert_allclose(np.degrees(np.abs(x).max(axis=0)), [15, 15, 30], rtol=1e-3)


def _heartbeat_tlog(path, size):
    """``size`` bytes of well-formed heartbeats: a telemetry log, of nothing to identify."""
    from pymavlink.dialects.v20 import common as mav

    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav.MAVLink(None, srcSystem=1, srcComponent=1))
    record = struct.pack(">Q", 10**15) + hb
    path.write_bytes(record * (size // len(record)))
    return path


def test_a_large_tlog_is_streamed_in_bounded_memory_and_a_noisy_one_refused_with_what_made_sense(tmp_path, monkeypatch):
    """The crafted logs of the hardening issue: 10 MB of tiny frames took 21 s and 620 MB; a log
    of noise parsed on. Streamed, the reader holds about two chunks whatever the file's size (here
    chunks of 64 KiB, 30 of them), and refuses noise once its first 4 MiB show it, with the count
    of the records that made sense."""
    import tracemalloc

    from groundstation import tlog

    monkeypatch.setattr(tlog, "CHUNK", 1 << 16)
    big = _heartbeat_tlog(tmp_path / "beats.tlog", 2_000_000)
    tracemalloc.start()
    reader = tlog.TlogReader(big)
    assert sum(1 for _ in reader.frames({105})) == 0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert reader.records == 2_000_000 // 29 and not reader.truncated  # every record, across 30 chunk boundaries
    assert peak < 4 * tlog.CHUNK, peak  # the buffer and a chunk, not the file
    with pytest.raises(IdentificationError, match="needs HIGHRES_IMU and ACTUATOR_OUTPUT_STATUS"):
        load_tlog(big)
    noisy = tmp_path / "noise.tlog"
    noisy.write_bytes(big.read_bytes()[:290] + np.random.default_rng(1).bytes(6_000_000))
    with pytest.raises(IdentificationError, match=r"noise\.tlog: mostly noise: \d+ records \(\d+ of \d+ bytes\) make"):
        load_tlog(noisy)
    with pytest.raises(
        IdentificationError,
        match=r"beats\.tlog: 1999985 bytes, over the 1000000 byte limit "
        r"\(raise it with --max-log-bytes\)",
    ):
        load_tlog(big, max_bytes=1_000_000)


def test_the_identify_command_takes_a_raised_log_limit(tmp_path):
    big = _heartbeat_tlog(tmp_path / "beats.tlog", 300_000)
    base = [
        sys.executable,
        "-m",
        "codegen.cli",
        "identify",
        str(big),
        "--config",
        str(CONFIGS / "default.toml"),
        "-o",
        str(tmp_path / "o.toml"),
    ]
    over = subprocess.run([*base, "--max-log-bytes", "100000"], capture_output=True, text=True, timeout=120)
    assert over.returncode == 2 and "over the 100000 byte limit" in over.stderr and over.stderr.count("\n") == 1
    raised = subprocess.run([*base, "--max-log-bytes", "1000000"], capture_output=True, text=True, timeout=120)
    assert raised.returncode == 2 and "needs HIGHRES_IMU" in raised.stderr  # read, and judged on its contents
