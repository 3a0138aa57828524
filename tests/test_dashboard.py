"""The browser dashboard in a real browser: Debian's Chromium driven by Playwright, against the
SITL firmware flying in real time (`lqigdg sitl --live`) and a `lqigdg gcs --web` process."""

import os
import shutil
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import free_port, listening_addresses

# alone, after the parallel run (make test): the page's display lag is measured, and under xdist the
# flight's real-time steps lagged (the level-hold wait timed out) even with the other worker idle
pytestmark = pytest.mark.serial

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]


def _cli(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "codegen.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
    )


def _page_url(proc):
    """The dashboard's address with its token, as the ground station prints it once it listens."""
    while True:
        line = proc.stderr.readline()
        assert line, "the ground station ended before it served the page"
        if line.startswith("dashboard: "):
            return line.split()[1]


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """Debian's Chromium through Playwright, with a home of its own (it writes there, and the
    suite's HOME may be unwritable)."""
    from playwright.sync_api import sync_playwright

    home, previous = tmp_path_factory.mktemp("chromium_home"), os.environ.get("HOME")
    os.environ["HOME"] = str(home)  # Playwright's driver and the browser it starts inherit it
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            yield b
            b.close()
    finally:
        if previous is None:
            os.environ.pop("HOME", None)
        else:
            os.environ["HOME"] = previous


def _model(page, name, expr="d.t.length"):
    return page.evaluate(f"() => {{ const d = Bokeh.documents[0].get_model_by_name('{name}').data; return {expr}; }}")


def _open(browser, url):
    page = browser.new_page(viewport={"width": 1500, "height": 1000})
    page.goto(url)
    page.wait_for_function(
        "() => window.Bokeh && Bokeh.documents.length > 0 && "
        "Bokeh.documents[0].get_model_by_name('src_attitude').data.t.length > 0",
        timeout=20000,
    )
    return page


def _div(page, name):
    return page.evaluate(f"() => Bokeh.documents[0].get_model_by_name('{name}').text")


def _page_said(page, *names):
    """What the divs ``names`` and the event log show now: the message of a wait that failed."""
    return "; ".join(f"{n}: {_div(page, n)!r}" for n in (*names, "events"))


def _wait_div(page, name, *texts, timeout=15000):
    """Wait until the div ``name`` shows every one of ``texts``."""
    from playwright.sync_api import TimeoutError as PageTimeout

    try:
        page.wait_for_function(
            "([n, ts]) => { const t = Bokeh.documents[0].get_model_by_name(n).text;"
            " return ts.every((x) => t.includes(x)); }",
            arg=[name, list(texts)],
            timeout=timeout,
        )
    except PageTimeout:
        raise AssertionError(f"{name} never showed {texts} in {timeout} ms; {_page_said(page, name)}") from None


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _wait_event(page, text, timeout=15000):
    """Wait until the page's event log shows ``text`` (a command's verified outcome)."""
    from playwright.sync_api import TimeoutError as PageTimeout

    try:
        page.wait_for_function(
            "(t) => Bokeh.documents[0].get_model_by_name('events').text.includes(t)", arg=text, timeout=timeout
        )
    except PageTimeout:
        raise AssertionError(f"the event log never showed {text!r} in {timeout} ms; {_page_said(page)}") from None


# size: the browser session's fixture: the SITL, the ground station and Chromium started and torn down
@pytest.fixture(scope="module")
def live_session(browser, tmp_path_factory):
    """An operator at the page: arms, sends pitch 10°, edits a parameter; the SITL flies it.

    Every step waits for the state it brings about (an outcome in the event log, a value on a plot);
    the SITL flies until the test ends its flight with SIGTERM, so no step races a wall-clock window.
    """
    tmp = tmp_path_factory.mktemp("dash")
    gcs_port, web_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    tlog = tmp / "session.tlog"
    sitl = _cli("sitl", "configs/default.toml", "--live", "300", "--gcs", f"127.0.0.1:{gcs_port}")
    gcs = _cli(
        "gcs",
        "--connect",
        f"udpin:127.0.0.1:{gcs_port}",
        "--web",
        f"127.0.0.1:{web_port}",
        "--log",
        str(tlog),
        "--spec",
        "configs/default.toml",
    )
    obs = {}
    try:
        url = _page_url(gcs)
        obs["listen"] = listening_addresses(web_port)
        denied = browser.new_page()  # a process on this machine without the token is not the operator
        denied.goto(f"http://127.0.0.1:{web_port}/")
        denied.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=20000)
        obs["denied_locally"] = denied.evaluate(
            "() => Bokeh.documents[0].get_model_by_name('denied') !== null"
            " && Bokeh.documents[0].get_model_by_name('btn_arm') === null"
        )
        denied.close()
        page = _open(browser, url)
        t0 = time.monotonic()
        page.evaluate("() => 1")
        obs["first_call_s"] = time.monotonic() - t0  # the page answers a script call at once after loading
        t_a = _model(page, "src_attitude", "d.t[d.t.length - 1]")
        page.wait_for_function(
            "(t) => { const d = Bokeh.documents[0].get_model_by_name('src_attitude').data;"
            " return d.t[d.t.length - 1] > t + 0.5; }",
            arg=t_a,
            timeout=10000,
        )
        obs["imu_points"] = _model(page, "src_imu")
        _wait_div(page, "vehicle", "disarmed", "STANDBY", "pre-arm")
        obs["vehicle_disarmed"] = _div(page, "vehicle")
        page.get_by_role("button", name="Calibrate gyro").click()
        _wait_event(page, "calibration (gyro): done")
        page.get_by_role("button", name="Calibrate level").click()
        _wait_event(page, "calibration (level): done")
        page.get_by_role("button", name="Arm", exact=True).click()
        _wait_event(page, "arm: ok")
        _wait_div(page, "vehicle", "ARMED", "ATTITUDE", "ACTIVE")
        obs["vehicle_armed"] = _div(page, "vehicle")
        page.get_by_label("pitch (°)").fill("10")
        page.get_by_role("button", name="Send set-point").click()
        _wait_event(page, "echoed")
        page.get_by_label("parameter").fill("SR_SERVO")
        page.get_by_label("value").fill("20")
        page.get_by_role("button", name="Set", exact=True).click()
        _wait_event(page, "parameter SR_SERVO = 20:")
        page.get_by_label("value").fill("1e9")  # out of range: the firmware refuses it
        page.get_by_role("button", name="Set", exact=True).click()
        _wait_event(page, "parameter SR_SERVO = 1e+09:")
        for text in ("nan", "inf"):  # refused here, never sent: NaN would pass for any echo
            page.get_by_label("value").fill(text)
            page.get_by_role("button", name="Set", exact=True).click()
            _wait_event(page, f"parameter SR_SERVO: FAILED: {text} is not a finite number")
        page.wait_for_function(
            "() => { const d = Bokeh.documents[0].get_model_by_name('src_attitude').data;"
            " return d.pitch[d.pitch.length - 1] > 9.0; }",
            timeout=15000,
        )
        page.wait_for_function(  # the health panel (2 Hz) has caught up with the parameter echoes
            "() => Bokeh.documents[0].get_model_by_name('health').text.includes('SERVO_OUTPUT_RAW')", timeout=5000
        )
        ages = []  # how old the newest plotted sample is, seen from the browser, once the page has settled
        for _ in range(15):
            ages.append(_model(page, "src_clock", "Date.now() / 1000 - d.wall[0]"))
            time.sleep(0.2)
        obs["ages"] = ages
        obs["pitch_page"] = _model(page, "src_attitude", "d.pitch[d.pitch.length - 1]")
        obs["setpoint_page"] = _model(page, "src_setpoint", "d.pitch[d.pitch.length - 1]")
        obs["events"] = _div(page, "events")
        obs["lag"] = _div(page, "lag")
        obs["health"] = _div(page, "health")
        page.get_by_label("mode").select_option("LEVEL_HOLD")
        page.get_by_role("button", name="Set mode").click()
        _wait_event(page, "mode LEVEL_HOLD: accepted")
        _wait_div(page, "vehicle", "ARMED", "LEVEL_HOLD")
        obs["vehicle_level_hold"] = _div(page, "vehicle")
        page.wait_for_function(  # level hold brings the rig back to level, and it stays there
            "() => { const d = Bokeh.documents[0].get_model_by_name('src_attitude').data;"
            " return d.pitch.length > 60 && d.pitch.slice(-60).every((p) => Math.abs(p) < 0.4); }",
            timeout=20000,
        )
        obs["events"] = _div(page, "events")
        page.screenshot(path=str(tmp / "dashboard.png"), full_page=True)
        if os.environ.get("LQIGDG_SCREENSHOT"):
            shutil.copy(tmp / "dashboard.png", os.environ["LQIGDG_SCREENSHOT"])
        obs.update(_tuning_session(page, tmp))
        sitl.terminate()  # ends the flight: the SITL prints the plant's true attitude and exits 0
        out, err = sitl.communicate(timeout=40)
        obs["sitl"] = (sitl.returncode, out, err)
    finally:
        _stop(sitl)
        _stop(gcs)
    obs["tlog"] = tlog
    return obs


def _tuning_session(page, tmp):
    """In LEVEL_HOLD, armed: an infeasible weight refused on the page; slower roll weights predicted
    (plotted beside the design flying), applied, and the new set id read in the vehicle panel."""
    obs = {}
    page.wait_for_function("() => Bokeh.documents[0].get_model_by_name('src_tune').data.t.length > 0", timeout=20000)
    obs["tune_loaded"] = {
        n: page.get_by_label(label).input_value() for n, label in (("q2", "Q integral"), ("rd", "Rd"))
    }
    page.get_by_label("Rd").fill("0.5")
    page.get_by_role("button", name="Predict").click()
    _wait_div(page, "tune_status", "refused")
    obs["tune_refused"] = _div(page, "tune_status")
    obs["apply_after_refusal"] = page.get_by_role("button", name="Apply gains").is_disabled()
    for label, value in (("Rd", "3"), ("Q rate", "0.5"), ("Q angle", "1"), ("Q integral", "5")):
        page.get_by_label(label).fill(value)
    page.get_by_role("button", name="Predict").click()
    _wait_div(page, "tune_status", "predicted")
    obs["tune_predicted"] = _div(page, "tune_status")
    obs["tune_curves"] = page.evaluate(
        "() => { const d = Bokeh.documents[0].get_model_by_name('src_tune').data;"
        " return [Array.from(d.flying), Array.from(d.new)]; }"
    )
    page.screenshot(path=str(tmp / "tuning.png"), full_page=True)
    if os.environ.get("LQIGDG_TUNING_SCREENSHOT"):
        shutil.copy(tmp / "tuning.png", os.environ["LQIGDG_TUNING_SCREENSHOT"])
    sid = obs["tune_predicted"].split("set ")[1].split()[0]
    page.get_by_role("button", name="Apply gains").click()
    _wait_event(page, f": set {sid} in force", timeout=15000)
    obs["tune_events"] = _div(page, "events")
    _wait_div(page, "vehicle", f"gains <b>{sid}</b>")
    obs["vehicle_tuned"] = _div(page, "vehicle")
    return obs


def test_page_binds_to_localhost_and_its_plots_advance(live_session):
    assert live_session["listen"] == {"0100007F"}  # 127.0.0.1 only
    assert live_session["denied_locally"]  # even there, the page without its token shows nothing to press
    assert live_session["imu_points"] > 10
    assert live_session["first_call_s"] < 3.0  # the legend bug kept the page busy for many seconds at a time
    # half a refresh period (50 ms), half a message period, the server's callback and the browser's
    # render beside the simulator on two cores: medians of 0.12-0.21 s in seven runs on the CI
    # machine (2026-12-21), one over 0.2 s. The bound, three refresh periods, fails a page that
    # lags its data by more than two refreshes
    assert np.median(live_session["ages"]) < 0.3


def test_a_setpoint_from_the_page_reaches_the_firmware_and_the_rig_follows(live_session):
    rc, out, err = live_session["sitl"]
    assert rc == 0, err
    assert "echoed 0.0/10.0/0.0°" in live_session["events"]
    assert abs(live_session["setpoint_page"] - 10.0) < 0.05  # the firmware's ATTITUDE_TARGET, plotted
    assert abs(live_session["pitch_page"] - 10.0) < 1.0  # its estimate, plotted
    true_pitch = float(out.split("pitch ")[1].split("°")[0])  # the plant's true attitude at the end
    assert abs(true_pitch) < 0.5  # level hold, chosen on the page last, took the rig back to level


def test_the_page_shows_armed_state_mode_status_and_sensor_health(live_session):
    sensors = ("gyro", "accel", "mag", "estimate", "motors", "pre-arm")
    before, armed, held = (
        live_session["vehicle_disarmed"],
        live_session["vehicle_armed"],
        live_session["vehicle_level_hold"],
    )
    assert "disarmed" in before and "STANDBY" in before
    assert "ARMED" in armed and "mode <b>ATTITUDE</b>" in armed and "ACTIVE" in armed
    assert all(f"&#10004; {s}" in armed for s in sensors) and "&#10008;" not in armed  # every sensor healthy
    assert "mode <b>LEVEL_HOLD</b>" in held


def test_calibration_from_the_page_reports_the_offsets(live_session):
    ev = live_session["events"]
    gyro = ev.split("calibration (gyro): done: ")[1].split("<br>")[0]
    level = ev.split("calibration (level): done: ")[1].split("<br>")[0]
    assert gyro.count("CAL_GYRO_") == 3 and "CAL_ACC" not in gyro
    offsets = dict(item.split() for item in level.split(", "))
    bias = (0.05, -0.04, 0.03)  # configs/default.toml's true accelerometer bias
    assert all(abs(float(offsets[f"CAL_ACC_{a}"]) - b) < 0.01 for a, b in zip("XYZ", bias, strict=True)), level


def test_parameters_from_the_page_are_verified_and_refusals_shown(live_session):
    ev = live_session["events"]
    assert "parameter SR_SERVO = 20: 20 in force" in ev
    assert "parameter SR_SERVO = 1e+09: FAILED" in ev and "remains in force" in ev
    assert "FAILED: nan is not a finite number" in ev and "FAILED: inf is not a finite number" in ev
    assert "nan in force" not in ev and "5 in force" not in ev
    assert "link ok" in live_session["health"] and "lost 0" in live_session["health"]


def test_the_session_tlog_replays_into_the_dashboard(live_session, browser):
    web_port = free_port(socket.SOCK_STREAM)
    gcs = _cli("gcs", "--replay", str(live_session["tlog"]), "--speed", "16", "--web", f"127.0.0.1:{web_port}")
    try:
        page = _open(browser, _page_url(gcs))
        page.wait_for_function(
            "() => Bokeh.documents[0].get_model_by_name('health').text.includes('finished')", timeout=20000
        )
        peak_sp = _model(page, "src_setpoint", "Math.max(...d.pitch)")
        assert abs(peak_sp - 10.0) < 0.05
        assert _model(page, "src_attitude", "Math.max(...d.pitch)") > 9.0  # the flight to 10°
        assert abs(_model(page, "src_attitude", "d.pitch[d.pitch.length - 1]")) < 1.0  # then level hold
        _wait_div(page, "vehicle", "ARMED", "LEVEL_HOLD")  # the recording's last word on the vehicle
        assert page.get_by_role("button", name="Arm", exact=True).is_disabled()
        assert page.get_by_role("button", name="Calibrate gyro").is_disabled()
    finally:
        _stop(gcs)


def test_beyond_localhost_the_page_wants_its_token_and_its_own_origin(browser, live_session):
    """Listening on another address than localhost (127.0.0.2 here): the page opens only with the
    token printed at start, and a websocket from another site's page is refused."""
    import asyncio
    import concurrent.futures

    from tornado.httpclient import HTTPClientError, HTTPRequest
    from tornado.websocket import websocket_connect

    web_port = free_port(socket.SOCK_STREAM)
    gcs = _cli("gcs", "--replay", str(live_session["tlog"]), "--speed", "4", "--web", f"127.0.0.2:{web_port}")
    try:
        url = None
        while url is None:
            line = gcs.stderr.readline()
            assert line, "the ground station ended before it served the page"
            if line.startswith("dashboard: "):
                url = line.split()[1]
        assert url.startswith(f"http://127.0.0.2:{web_port}/?token=") and len(url.split("token=")[1]) >= 20
        page = browser.new_page()
        page.goto(f"http://127.0.0.2:{web_port}/")
        page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=20000)
        assert page.evaluate(
            "() => Bokeh.documents[0].get_model_by_name('denied') !== null"
            " && Bokeh.documents[0].get_model_by_name('btn_arm') === null"
        )
        page.close()
        page = _open(browser, url)
        assert page.evaluate("() => Bokeh.documents[0].get_model_by_name('btn_arm') !== null")
        page.close()

        async def foreign():
            request = HTTPRequest(f"ws://127.0.0.2:{web_port}/ws", headers={"Origin": "http://evil.example"})
            try:
                await websocket_connect(request)
            except HTTPClientError as e:
                return e.code
            return None

        with concurrent.futures.ThreadPoolExecutor(1) as pool:  # Playwright's loop owns this thread
            assert pool.submit(lambda: asyncio.run(foreign())).result(timeout=30) == 403
    finally:
        _stop(gcs)


def test_a_vehicle_that_goes_away_turns_the_panel_red_and_its_restart_starts_the_plots_again(browser):
    """Kill the SITL mid-session: the vehicle panel turns red with the age of the last message and
    the rates fall to zero. Start it again: the panel is the new vehicle's, the plots hold only the
    new session, the mode selector follows the vehicle's mode, and a refused set-point names the
    mode that would take it."""
    gcs_port, web_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    live = ["sitl", "configs/default.toml", "--live", "300", "--gcs", f"127.0.0.1:{gcs_port}"]
    sitl = _cli(*live)
    gcs = _cli("gcs", "--connect", f"udpin:127.0.0.1:{gcs_port}", "--web", f"127.0.0.1:{web_port}")
    try:
        page = _open(browser, _page_url(gcs))
        _wait_div(page, "vehicle", "disarmed", "STANDBY")
        page.get_by_role("button", name="Arm", exact=True).click()
        _wait_event(page, "arm: ok")
        page.get_by_label("mode").select_option("LEVEL_HOLD")
        page.get_by_role("button", name="Set mode").click()
        _wait_div(page, "vehicle", "ARMED", "LEVEL_HOLD")
        page.get_by_label("pitch (°)").fill("10")  # not level: level hold's own target cannot pass for its echo
        page.get_by_role("button", name="Send set-point").click()  # LEVEL_HOLD refuses set-points, and says why
        _wait_event(page, "FAILED: set-point refused: in LEVEL_HOLD; select ATTITUDE")
        old_end = _model(page, "src_attitude", "d.t[d.t.length - 1]")
        sitl.kill()
        sitl.wait()
        _wait_div(page, "vehicle", "LINK LOST", "last message", "last known: ARMED LEVEL_HOLD")
        page.wait_for_function(  # the rate table is of the last two seconds: a silent stream reads 0
            "() => /<td>ATTITUDE<\\/td><td align=right>0\\.0<\\/td>/.test("
            "Bokeh.documents[0].get_model_by_name('health').text)",
            timeout=15000,
        )
        lost = _div(page, "vehicle")
        sitl = _cli(*live)  # the same vehicle started again: a fresh firmware, its clock from zero
        _wait_div(page, "vehicle", "disarmed", "STANDBY", timeout=60000)
        page.wait_for_function(
            "(end) => { const d = Bokeh.documents[0].get_model_by_name('src_attitude').data;"
            " return d.t.length > 10 && Math.max(...d.t) < end; }",
            arg=old_end,
            timeout=30000,
        )
        assert page.evaluate("() => Bokeh.documents[0].get_model_by_name('mode').value") == "LEVEL_HOLD"
        page.get_by_role("button", name="Arm", exact=True).click()  # a fresh vehicle arms in ATTITUDE
        _wait_div(page, "vehicle", "ARMED", "ATTITUDE")
        page.wait_for_function("() => Bokeh.documents[0].get_model_by_name('mode').value === 'ATTITUDE'", timeout=5000)
    finally:
        _stop(sitl)
        _stop(gcs)
    assert "background:#d62728" in lost and "disarmed" not in lost.split("last known")[0]


def test_the_page_predicts_a_tuned_design_before_sending_it_and_shows_the_set_in_force(live_session):
    from groundstation.tuning import Tuner

    s = live_session
    tuner = Tuner("configs/default.toml")
    compiled, slow = tuner.propose({}), tuner.propose({"roll": {"Q": [0.5, 1.0, 5.0]}})
    assert s["tune_loaded"] == {"q2": "8", "rd": "3"}  # the spec's weights, in force
    assert "refused" in s["tune_refused"] and "raise Rd from 0.5 to above" in s["tune_refused"]
    assert s["apply_after_refusal"]  # nothing to send
    flying, new = (np.array(c, dtype=float) for c in s["tune_curves"])
    _, y = slow.step_response()
    np.testing.assert_allclose(new, y[:, 0], rtol=1e-9)  # the new design's step, plotted before sending
    np.testing.assert_allclose(flying, compiled.step_response()[1][:, 0], rtol=1e-9)
    assert np.abs(new - flying).max() > 0.05
    set_id = f"{slow.gains.set_id:08x}"
    assert f"set {set_id} predicted" in s["tune_predicted"] and "flying 17.9 % overshoot" in s["tune_predicted"]
    assert f"gains {set_id}: set {set_id} in force" in s["tune_events"]
    assert (
        "gains query: set 30ba420f (fixed game build)" in s["tune_events"]
        and "gains query: FAILED" not in s["tune_events"]
    )  # asked once the vehicle was heard
    assert f"gains <b>{set_id}</b>" in s["vehicle_tuned"]
