"""Identification: synthetic SITL logs with the paper's identified ρ as truth, plus bad logs."""

import struct
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from codegen.spec import load_spec, parse_spec
from groundstation.profiles import make_profile
from hil.identify import IdentificationError, identify, load_csv
from hil.sim.inprocess import build_core, run
from hil.sim.plant import PlantOptions

from conftest import CONFIGS


def truth_spec():
    text = (CONFIGS / "paper_identified.toml").read_text()
    d = (CONFIGS / "default.toml").read_text()
    return parse_spec(tomllib.loads(text[: text.index("[control]")] + d[d.index("[control]") :]), "truth.toml")


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    """Four 15 s closed-loop experiments with chirp set-points (the recommended plan)."""
    spec = truth_spec()
    core = build_core(spec)
    d = tmp_path_factory.mktemp("logs")
    deg = np.deg2rad
    plans = [
        make_profile("chirp", axes="roll", amplitude_deg=15, freq=0.3, duration=15),
        make_profile("chirp", axes="pitch", amplitude_deg=15, freq=0.3, duration=15),
        make_profile("chirp", axes="yaw", amplitude_deg=30, freq=0.3, duration=15),
        lambda t: np.array(
            [
                deg(15) * np.sin(2 * np.pi * 0.3 * t),
                deg(15) * np.sin(2 * np.pi * 0.45 * t),
                deg(30) * np.sin(2 * np.pi * 0.2 * t),
            ]
        ),
    ]
    paths = []
    for i, prof in enumerate(plans):
        tr = run(spec, core, 15.0, prof, PlantOptions(seed=10 + i))
        paths.append(tr.write_log(d / f"exp{i}.csv"))
    return spec, paths


def test_recovers_every_parameter_from_the_nominal_start(experiments):
    spec, paths = experiments
    res = identify(spec, [load_csv(p) for p in paths], start=load_spec(CONFIGS / "paper.toml").rho)
    for name, true in spec.rho.items():
        assert res["rho"][name] == pytest.approx(true, rel=0.05), name  # within 5 %
    gains = ("alpha3", "beta3", "gamma2")
    for name in gains:
        assert res["rho"][name] == pytest.approx(spec.rho[name], rel=0.01), name  # input gains within 1 %
    for name, v in res["rho"].items():  # every parameter identified, with a small standard error
        assert res["stderr"][name] < 0.1 * abs(v), name


def test_a_single_channel_experiment_reports_what_it_cannot_identify(experiments):
    spec, paths = experiments
    res = identify(spec, [load_csv(paths[0])], start=load_spec(CONFIGS / "paper.toml").rho)
    assert res["rho"]["alpha3"] == pytest.approx(spec.rho["alpha3"], rel=0.02)
    assert res["warnings"], "a roll-only experiment must warn about the other channels"


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bad_logs_get_clear_errors(tmp_path, experiments):
    spec, _paths = experiments
    header = "t,cmd1,cmd2,cmd3,cmd4,p,q,r\n"
    with pytest.raises(IdentificationError, match="missing columns"):
        load_csv(_write(tmp_path, "t,cmd1\n0,0\n"))
    with pytest.raises(IdentificationError, match="too short"):
        load_csv(_write(tmp_path, header + "".join(f"{k * 0.004},0.3,0.3,0.3,0.3,0,0,0\n" for k in range(100))))
    rows = [f"{k * 0.004},0.3,0.3,0.3,0.3,0,0,0\n" for k in range(1000)]
    rows[500] = "2.0,0.3,nan,0.3,0.3,0,0,0\n"
    with pytest.raises(IdentificationError, match="NaN or Inf at line 502"):
        load_csv(_write(tmp_path, header + "".join(rows)))
    hover = load_csv(_write(tmp_path, header + "".join(f"{k * 0.004},0.3,0.3,0.3,0.3,0,0,0\n" for k in range(1000))))
    with pytest.raises(IdentificationError, match="no log excites"):
        identify(spec, [hover])
    with pytest.raises(IdentificationError, match="cannot read"):
        load_csv(tmp_path / "absent.csv")


def test_identify_cli_writes_a_loadable_identified_spec(experiments, tmp_path):
    spec, paths = experiments
    cfg = tmp_path / "truth.toml"
    text = (CONFIGS / "paper_identified.toml").read_text()
    d = (CONFIGS / "default.toml").read_text()
    cfg.write_text(text[: text.index("[control]")] + d[d.index("[control]") :])
    out = tmp_path / "rig_id.toml"
    r = subprocess.run([sys.executable, "-m", "codegen.cli", "identify", *map(str, paths), "--config", str(cfg),
                        "--start", str(CONFIGS / "paper.toml"), "-o", str(out)],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    got = load_spec(out)
    assert got.model_form == "identified"
    assert got.rho["alpha3"] == pytest.approx(spec.rho["alpha3"], rel=0.01)
    body = out.read_text()
    assert "sha256" in body and "stage alpha3, beta3, gamma2: RSS" in body
    bad = subprocess.run([sys.executable, "-m", "codegen.cli", "identify", "x.tlog", "--config", str(cfg), "-o",
                          str(tmp_path / "o.toml")], capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "x.tlog: cannot read" in bad.stderr


def test_fit_plots_are_written(experiments, tmp_path):
    from hil.identify import plot_fits

    spec, paths = experiments
    logs = [load_csv(paths[0])]
    res = identify(spec, logs, start=load_spec(CONFIGS / "paper.toml").rho)
    (png,) = plot_fits(spec, res, logs, tmp_path)
    assert png.stat().st_size > 20000


def test_prbs_profile_is_binary_and_deterministic():
    a = make_profile("prbs", axes="pitch", amplitude_deg=5, freq=2.0, duration=10)
    b = make_profile("prbs", axes="pitch", amplitude_deg=5, freq=2.0, duration=10)
    vals = {round(float(np.rad2deg(a(t)[1])), 9) for t in np.arange(0, 10, 0.01)}
    assert vals == {5.0, -5.0}
    assert all(np.array_equal(a(t), b(t)) for t in np.arange(0, 10, 0.1))


def test_identifies_from_a_ground_station_tlog(tmp_path):
    """A SITL run recorded by the ground-station library, streams at the control rate."""
    from pymavlink.dialects.v20 import common as mav

    from groundstation import commands
    from hil.build import build_firmware
    from hil.identify import load_tlog
    from hil.sim.lockstep import MavlinkSitl

    spec = truth_spec()
    exe = build_firmware(spec, tmp_path / "fw")
    tlog = tmp_path / "roll.tlog"
    us = round(spec.control.Ts * 1e6)
    with MavlinkSitl(exe, tlog=tlog) as sim:
        for msg_id in (mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS):
            commands.set_message_interval(sim.link, msg_id, us)
        prof = make_profile("chirp", axes="roll", amplitude_deg=15, freq=0.3, duration=8)
        sim.run(spec, 8.0, prof, PlantOptions(seed=21), (0,) * 6)
    log = load_tlog(tlog)
    assert len(log.t) > 1900 and np.allclose(np.diff(log.t), spec.control.Ts)
    res = identify(spec, [log], start=load_spec(CONFIGS / "paper.toml").rho)
    assert res["rho"]["alpha3"] == pytest.approx(spec.rho["alpha3"], rel=0.02)
    beats = tmp_path / "heartbeats.tlog"  # a telemetry log, but not of an identification flight
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav.MAVLink(None, srcSystem=1, srcComponent=1))
    beats.write_bytes(b"".join(struct.pack(">Q", 10**6 * k) + hb for k in range(5)))
    with pytest.raises(IdentificationError, match="needs HIGHRES_IMU and ACTUATOR_OUTPUT_STATUS"):
        load_tlog(beats)
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(IdentificationError, match=r"empty\.tlog: empty"):
        load_tlog(empty)
