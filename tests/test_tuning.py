"""Tuning the game on the rig: gain sets designed by the ground station, checked against the
compiled formats, refused or put in force by the firmware between two steps, and flown."""

import dataclasses
import hashlib
import math
import struct

import numpy as np
import pytest
from pymavlink import mavutil
from test_signing import _steps, _texts

from codegen import tune
from codegen.design import design
from codegen.design.flown import scenario_predictions
from codegen.errors import InfeasibleDesignError
from codegen.estimator import design_ekf
from codegen.fixedpoint.quantize import quantize
from codegen.spec import parse_spec
from groundstation import commands
from groundstation.commands import CommandRefusedError
from groundstation.tuning import Tuner, query_gains, send_gains
from hil.sim.lockstep import MavlinkSitl
from hil.sim.plant import Plant, PlantOptions
from hil.sim.scenarios import build, checks, metrics

from conftest import CONFIGS, SIGNING_KEY, raw_config

SPEC = CONFIGS / "default.toml"
SLOW_ROLL = {"roll": {"Q": [0.5, 1.0, 5.0]}}  #: feasible, within the default build's formats, settles ~50 % slower


@pytest.fixture(scope="module")
def tuner():
    return Tuner(SPEC)


# ---- the design side: known answers -----------------------------------------------------------
def test_tune_texts_parse_and_bad_ones_name_what_is_wrong():
    assert tune.parse_tune("roll:Q=0.2,5,20;R=1;Rd=10") == ("roll", {"Q": [0.2, 5.0, 20.0], "R": 1.0, "Rd": 10.0})
    assert tune.parse_tune(" yaw: rd=4 ") == ("yaw", {"Rd": 4.0})
    for text, says in (
        ("rol:Q=1,2,3", "roll:, pitch: or yaw:"),
        ("roll:Q=1,2", "takes 3"),
        ("roll:", "names no"),
        ("roll:R=-1", "R and Rd > 0"),
        ("roll:Q=1,x,3", "must be numbers"),
        ("roll:K=1", "not Q"),
        ("roll:Rd=nan", "finite"),
    ):
        with pytest.raises(tune.TuneSyntaxError, match=says):
            tune.parse_tune(text)


@pytest.mark.parametrize("numeric", ["fixed", "float"])
@pytest.mark.parametrize("controller", ["game", "lqr"])
def test_the_spec_own_weights_give_the_compiled_set_bit_for_bit(tuner, controller, numeric):
    """One source: the set the ground station designs from the spec's weights is the set the build
    boots with (the words of the plan the firmware was generated from), and has its id."""
    plan = tuner.plan(controller)
    same = tuner.propose({"roll": dict(tuner.weights("roll")), "yaw": {"Rd": 3.0}}, controller, numeric)
    assert same.spec.hash == tuner.spec.hash
    assert same.gains == tune.compiled_set(plan, tuner.spec, numeric)
    if numeric == "fixed":
        assert list(same.gains.words[:9]) == [c.value for c in plan.arrays["K"]]
    other = tuner.propose(SLOW_ROLL, controller, numeric)
    assert other.gains.set_id != same.gains.set_id
    assert other.gains.words[:3] != same.gains.words[:3] and other.gains.words[9] != same.gains.words[9]
    assert other.gains.words[3:9] + other.gains.words[10:] == same.gains.words[3:9] + same.gains.words[10:]


def test_a_set_id_is_the_hash_of_the_design_inputs(tuner):
    data = raw_config("default")
    data["control"]["roll"]["Q"] = [0.5, 1.0, 5.0]
    spec = parse_spec(data, "x.toml")
    assert (
        tuner.propose(SLOW_ROLL).gains.set_id
        == int(hashlib.sha256(__import__("json").dumps(data, sort_keys=True).encode()).hexdigest()[:8], 16)
        == tune.set_id(spec)
    )


def test_the_fixed_words_are_the_designed_gains_in_the_plans_formats(tuner):
    p = tuner.propose(SLOW_ROLL)
    K = p.design.gain_matrix("game").ravel()
    real = p.gains.values(tuner.plan("game"))
    plan = tuner.plan("game")
    for j in range(9):  # each within half an LSB of its format
        assert abs(real[j] - K[j]) <= 0.5 / 2.0 ** plan.arrays["K"][j].frac
    u_lim = p.design.model.moment_limits
    for i in range(3):
        assert abs(real[9 + i] - u_lim[i] / K[3 * i + 2]) <= 0.5 / 2.0 ** plan.f["I"]


def test_an_infeasible_rd_is_refused_with_the_nearest_feasible_one(tuner):
    with pytest.raises(InfeasibleDesignError, match=r"roll: .*raise Rd from 0.5 to above 1\.0"):
        tuner.propose({"roll": {"Rd": 0.5}})


@pytest.mark.parametrize(
    "weights, entry",
    [({"Q": [0.05, 20.0, 80.0]}, "roll angle gain"), ({"Q": [0.05, 0.5, 1.0]}, "roll integrator limit")],
)
def test_gains_beyond_the_compiled_formats_are_refused_and_the_margin_named_fits_them(tuner, weights, entry):
    """The margin the refusal names is the least that fits: the build regenerated with it takes the
    same set, and with 2 % less it does not."""
    with pytest.raises(tune.GainSetError, match=f"{entry} .* beyond its compiled limit .*regenerate with margin") as e:
        tuner.propose({"roll": weights})
    margin = float(e.value.args[0].split("regenerate with margin ")[1].split()[0])
    data = raw_config("default")
    data["codegen"]["margin"] = margin
    wider = parse_spec(data, "wider.toml")
    plan = quantize(design(wider), design_ekf(wider))
    data["control"]["roll"].update(weights)
    tuned = design(parse_spec(data, "tuned.toml"))
    assert tune.gain_set(plan, tuned, "game", "fixed").words  # fits now
    data["codegen"]["margin"] = margin * 0.98
    narrower = parse_spec(dict(data, control=raw_config("default")["control"]), "narrower.toml")
    with pytest.raises(tune.GainSetError):  # and a margin 2 % short does not
        tune.gain_set(quantize(design(narrower), design_ekf(narrower)), tuned, "game", "fixed")


# ---- the firmware side ---------------------------------------------------------------------------
def test_the_firmware_answers_with_the_compiled_set_and_takes_a_new_one(firmware, tuner):
    plan, spec = tuner.plan("game"), tuner.spec
    with MavlinkSitl(firmware) as sim:
        flying = query_gains(sim.link)
        assert (flying.accepted, flying.numeric, flying.controller) == (True, "fixed", "game")
        assert flying.gains == tune.compiled_set(plan, spec, "fixed")
        slow = tuner.propose(SLOW_ROLL).gains
        assert send_gains(sim.link, spec.hash, slow).gains == slow
        assert query_gains(sim.link).gains == slow
        assert [m.value & 0xFFFFFFFF for m in sim.telemetry if m.get_type() == "NAMED_VALUE_INT"] == [slow.set_id]
        assert f"gains: set {slow.set_id:08x} in force" in _texts(sim)
        # the spec's own weights again: the compiled words, the compiled id
        back = send_gains(sim.link, spec.hash, tuner.propose({"roll": tuner.weights("roll", {})}).gains)
        assert back.gains == flying.gains


def _refused(sim, payload, status, text):
    said = _texts(sim).count(text)
    sim.link.mav.tunnel_send(1, 1, tune.LAYOUT["payload_type"], len(payload), payload + bytes(128 - len(payload)))
    answer = sim.await_gcs(lambda m: m.get_type() == "TUNNEL" and tune.unpack_answer(bytes(m.payload[:56])))
    a = tune.unpack_answer(bytes(answer.payload[:56]))
    assert a.status == status, a.reason
    assert _texts(sim).count(text) == said + 1  # said before the answer
    return a


def test_the_firmware_refuses_a_set_whole_and_keeps_the_one_in_force(firmware, tuner, default_spec):
    spec = tuner.spec
    slow = tuner.propose(SLOW_ROLL).gains
    plant = Plant(default_spec, PlantOptions(seed=2))
    with MavlinkSitl(firmware) as sim:
        compiled = query_gains(sim.link).gains
        sim.gcs_heartbeat()
        _steps(sim, plant, 10)
        lim = tuner.plan("game").arrays["K_LIM"]
        for j, word in ((2, lim[2].value + 1), (0, -lim[0].value - 1), (5, -5), (10, 0)):  # beyond, beyond, sign, limit
            words = list(slow.words)
            words[j] = word
            a = _refused(
                sim,
                tune.pack_set(spec.hash, dataclasses.replace(slow, words=tuple(words))),
                4,
                "gains refused: beyond the compiled limits",
            )
            assert a.entry == j + 1 and a.gains == compiled
        _refused(sim, tune.pack_set("ab" * 8, slow), 1, "gains refused: designed for another build")
        _refused(sim, tune.pack_set(spec.hash, slow)[:-4], 5, "gains refused: malformed")
        sim.link.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 1, 0, 0, 0, 0, 0, 0)
        _steps(sim, plant, 5)
        _refused(sim, tune.pack_set(spec.hash, slow), 3, "gains refused: calibrating")
        _steps(sim, plant, 600)  # the calibration ends
        sim.arm(True)
        _refused(sim, tune.pack_set(spec.hash, slow), 2, "gains refused: armed in ATTITUDE")
        assert query_gains(sim.link).gains == compiled
        with pytest.raises(CommandRefusedError, match="armed in ATTITUDE"):
            send_gains(sim.link, spec.hash, slow)
        assert send_gains(sim.link, spec.hash, slow, even_armed=True).gains == slow  # asked explicitly
        commands.set_mode(sim.link, "LEVEL_HOLD")
        assert send_gains(sim.link, spec.hash, compiled).gains == compiled  # armed, in LEVEL_HOLD


def test_an_unsigned_or_wrongly_signed_set_is_refused_on_a_signed_build(built_firmware, default_spec, tuner):
    from pymavlink.dialects.v20 import common as mav
    from test_signing import REFUSED, packer

    slow = tuner.propose(SLOW_ROLL).gains
    payload = tune.pack_set(tuner.spec.hash, slow)
    padded = payload + bytes(128 - len(payload))
    msg = mav.MAVLink_tunnel_message(1, 1, tune.LAYOUT["payload_type"], len(payload), padded)
    plant = Plant(default_spec, PlantOptions(seed=2))
    with MavlinkSitl(built_firmware(default_spec, signing_key=SIGNING_KEY), signing_key=SIGNING_KEY) as sim:
        compiled = query_gains(sim.link).gains  # the operator's signed query is answered
        for key in (None, hashlib.sha256(b"wrong").digest()):
            sim.send_as_gcs(msg.pack(packer(key)))
            sim.await_gcs(lambda m: m.get_type() == "STATUSTEXT" and m.text == REFUSED + str(mav.MAVLINK_MSG_ID_TUNNEL))
            _steps(sim, plant, 5)
        assert query_gains(sim.link).gains == compiled
        assert send_gains(sim.link, tuner.spec.hash, slow).gains == slow  # signed: in force


# ---- flown -----------------------------------------------------------------------------------------
def test_a_tuned_roll_flies_its_new_prediction_without_reflashing(firmware, tuner, tmp_path):
    """square on roll with the spec's weights, then roll tuned slower on the same running firmware,
    then square again: each flight's settling and overshoot agree with its own design's prediction
    within the stated bands, and the tlog shows the set id change between two steps."""
    spec = tuner.spec
    sc = dataclasses.replace(build(spec)["square"], duration=35.0)  # its 20° step at 5 s and 40° step at 30 s
    slow = tuner.propose(SLOW_ROLL)
    predicted = {"before": scenario_predictions(tuner.design), "after": scenario_predictions(slow.design)}
    assert (
        predicted["after"]["square"]["roll"]["settling_time_2pct"]
        > 1.3 * predicted["before"]["square"]["roll"]["settling_time_2pct"]
    )  # clearly different
    log = tmp_path / "tuned.tlog"
    flown = {}
    with MavlinkSitl(firmware, tlog=log) as sim:
        tr = sim.run(spec, sc.duration, sc.reference, sc.plant, sc.x0)
        flown["before"] = metrics(sc, tr, spec.control.Ts)
        last_period = tr.t[-1]
        sim.arm(False)
        send_gains(sim.link, spec.hash, slow.gains)
        sim.clock_offset_usec = round((tr.t[-1] + 2 * spec.control.Ts) * 1e6)  # the firmware's clock goes on
        # from where the first flight left the rig; the square's first 5 s at level bring it back
        tr = sim.run(spec, sc.duration, sc.reference, sc.plant, tuple(tr.truth[-1]))
        flown["after"] = metrics(sc, tr, spec.control.Ts)
    for when in flown:
        roll = [
            k
            for k in checks(sc, {"game": flown[when]}, predicted[when])
            if k.what.startswith("roll") and k.predicted is not None
        ]
        assert len(roll) == 4  # settling and overshoot of both steps
        assert all(k.agrees for k in roll), [(when, k.what, k.value, k.predicted) for k in roll]
    s = {w: [st["settling_time"] for st in flown[w]["axes"]["roll"]["steps"]] for w in flown}
    assert all(b > 1.2 * a for a, b in zip(s["before"], s["after"], strict=True)), s
    # the tlog: the id changes once, stamped with the first flight's last period (the firmware's
    # clock then): in force from the next period on, the second flight's first
    ids = []
    mlog = mavutil.mavlink_connection(str(log))
    while (m := mlog.recv_match(type="NAMED_VALUE_INT")) is not None:
        if m.name == "GAIN_ID":
            ids.append((m.time_boot_ms, m.value & 0xFFFFFFFF))
    changes = [(t, v) for (t, v), (_, prev) in zip(ids[1:], ids[:-1], strict=True) if v != prev]
    assert ids[0][1] == tune.set_id(spec) and [v for _, v in changes] == [slow.gains.set_id]
    assert changes[0][0] == (round(last_period * 1e6) + 1) // 1000
    assert all(v == tune.set_id(spec) for t, v in ids if t < changes[0][0])
    assert all(v == slow.gains.set_id for t, v in ids if t > changes[0][0])
    sent = [m for m in _tunnel_frames(log) if m[0] == "sent"]
    assert any(p[: tune.LAYOUT["set_length"]] == tune.pack_set(spec.hash, slow.gains) for _, p in sent)


def _tunnel_frames(log):
    """``(direction, payload)`` of every TUNNEL in a tlog: sent by the ground station (system 255) or the vehicle."""
    mlog = mavutil.mavlink_connection(str(log))
    out = []
    while (m := mlog.recv_match(type="TUNNEL")) is not None:
        out.append(("sent" if m.get_srcSystem() == 255 else "answer", bytes(m.payload[: m.payload_length])))
    return out


def test_an_answer_payload_round_trips():
    words = tuple(range(-6, 6))
    body = bytes([3, 0, 0, 2]) + struct.pack("<I", 0xDEADBEEF) + struct.pack("<12i", *words)
    a = tune.unpack_answer(body)
    assert (a.accepted, a.controller, a.numeric, a.gains.set_id, a.gains.words) == (
        True,
        "lqr",
        "fixed",
        0xDEADBEEF,
        words,
    )
    assert tune.unpack_answer(body[:-1]) is None and tune.unpack_answer(b"\x01" + body[1:]) is None
    floats = tune.unpack_answer(bytes([3, 0, 0, 1]) + body[4:8] + struct.pack("<12f", *words))
    assert floats.numeric == "float" and math.isclose(floats.gains.words[0], -6)
    assert np.all(np.array(words) == np.array(a.gains.words))


# ---- the command line ----------------------------------------------------------------------------
def _gcs(*args, **kw):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "codegen.cli", "gcs", *args], capture_output=True, text=True, timeout=60, **kw
    )


@pytest.mark.parametrize(
    "args, says",
    [
        (["--tune", "roll:Rd=0.5", "--spec", str(SPEC)], "roll: the game has no stabilising saddle point"),
        (
            ["--tune", "roll:Q=0.05,20,80", "--spec", str(SPEC)],
            "is beyond its compiled limit 4: regenerate with margin",
        ),
        (["--tune", "roll:Q=1,2"], "--tune needs --spec"),
        (["--tune", "rol:Q=1,2,3", "--spec", str(SPEC)], "must start with roll:"),
        (["--tune", "roll:Rd=4", "--spec", "configs/nope.toml"], "nope.toml"),
    ],
)
def test_a_tune_the_build_cannot_take_is_refused_in_one_line_before_connecting(args, says):
    r = _gcs("--no-web", "--connect", "udpin:127.0.0.1:1", *args)
    assert r.returncode == 2 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_the_headless_ground_station_tunes_the_vehicle_and_records_it(tuner, tmp_path):
    """`lqigdg gcs --no-web --spec … --tune …` against `lqigdg sitl --live`: the set designed,
    uploaded, verified and recorded."""
    from conftest import free_port, live_sitl_process

    port, log = free_port(), tmp_path / "tune.tlog"
    slow = tuner.propose(SLOW_ROLL).gains
    sitl = live_sitl_process("120", "--gcs", f"127.0.0.1:{port}")
    try:
        r = _gcs(
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--no-web",
            "--duration",
            "0.5",
            "--log",
            str(log),
            "--spec",
            str(SPEC),
            "--tune",
            "roll:Q=0.5,1,5",
        )
    finally:
        sitl.terminate()
        sitl.communicate(timeout=30)
    errs = r.stderr
    assert r.returncode == 0, errs
    assert f"gains: set {tune.set_id(tuner.spec):08x} -> {slow.set_id:08x} in force" in errs
    assert "tuned roll: {'Q': [0.5, 1.0, 5.0], 'R': 1.0, 'Rd': 3.0}; predicted step" in errs
    frames = _tunnel_frames(log)
    assert ("sent", tune.pack_set(tuner.spec.hash, slow)) in frames  # what was sent, and what answered
    answers = [tune.unpack_answer(p) for d, p in frames if d == "answer"]
    assert answers[-1].accepted and answers[-1].gains == slow
    # replayed, the session shows the set that went in force, and nothing the ground station sent
    from groundstation.backend import Replay
    from groundstation.vehicle import vehicle_state

    replay = Replay(log, speed=1e9)
    tunnels = []
    while not replay.done:
        tunnels += [m for m in replay.poll() if m.get_type() == "TUNNEL"]
    replay.close()
    assert vehicle_state(replay.store.latest).gains == slow.set_id
    assert tunnels and all(m.get_srcSystem() == 1 for m in tunnels)  # the vehicle's answers only


def test_identification_reads_a_log_with_tuning_in_it_as_without(tmp_path):
    """The plant's inputs and outputs do not depend on the gains that produced them: a recording
    across a tuning is identified from the same samples as one without its tuning frames."""
    from pymavlink.dialects.v20 import common as mav

    from hil.identify.logs import load_tlog

    vehicle, station = (
        mav.MAVLink(None, srcSystem=1, srcComponent=1),
        mav.MAVLink(None, srcSystem=255, srcComponent=190),
    )
    rng = np.random.default_rng(3)
    plain, tuned = bytearray(), bytearray()
    payload = tune.pack_set("ab" * 8, tune.GainSet(7, tuple(range(12)), "fixed"))
    for k in range(2500):  # 10 s at 250 Hz
        usec = 4000 * k + 1
        gyro = rng.normal(0, 0.1, 3)
        imu = mav.MAVLink_highres_imu_message(usec, 0, 0, -9.8, *gyro, 0, 0, 0, 0, 0, 0, 0, 0)
        cmd = [0.3 + 0.01 * rng.normal() for _ in range(4)] + [0.0] * 28
        frames = [imu.pack(vehicle), mav.MAVLink_actuator_output_status_message(usec, 4, cmd).pack(vehicle)]
        extra = []
        if k == 1200:  # the tuning, mid-recording: the set sent, the answer, the id and the words
            extra = [
                mav.MAVLink_tunnel_message(
                    1, 1, tune.LAYOUT["payload_type"], len(payload), payload + bytes(128 - len(payload))
                ).pack(station),
                mav.MAVLink_tunnel_message(255, 190, tune.LAYOUT["payload_type"], 56, bytes(128)).pack(vehicle),
                mav.MAVLink_named_value_int_message(usec // 1000, b"GAIN_ID", 7).pack(vehicle),
                mav.MAVLink_statustext_message(6, b"gains: set 00000007 in force").pack(vehicle),
            ]
        for f in frames:
            plain += struct.pack(">Q", 10**15 + usec) + f
        for f in [*extra, *frames]:
            tuned += struct.pack(">Q", 10**15 + usec) + f
    (tmp_path / "plain.tlog").write_bytes(plain)
    (tmp_path / "tuned.tlog").write_bytes(tuned)
    a, b = load_tlog(tmp_path / "plain.tlog"), load_tlog(tmp_path / "tuned.tlog")
    assert len(a.t) == 2500 and not b.notes
    for field in ("t", "cmd", "rates"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
