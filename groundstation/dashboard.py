"""The live dashboard: a Bokeh server page over a :class:`~groundstation.backend.Backend`.

Bokeh's JavaScript ships inside the ``bokeh`` wheel and the server serves it itself, so the
page works offline. Every 100 ms each plot is streamed what arrived since the last refresh,
reduced to min/max buckets of ``window / BUCKETS`` seconds so spikes stay visible (the store
itself keeps every sample); a new page starts from the store's whole window.

Models carry names (``src_att_roll_est``, ``btn_arm``, …) so tests and users' scripts can
find them in the browser through ``Bokeh.documents[0].get_model_by_name``.
"""

import hmac
import html
import itertools
import math
import secrets
import socket
import time

import numpy as np
from bokeh.application import Application
from bokeh.application.handlers.function import FunctionHandler
from bokeh.layouts import column, row
from bokeh.models import (
    Button,
    ColumnDataSource,
    Div,
    Range1d,
    Select,
    Spinner,
    TextInput,
)
from bokeh.plotting import figure
from bokeh.server.server import Server

from codegen.modes import SELECTABLE

from . import commands
from .attitude import quaternion_to_euler
from .profiles import AXES as PROFILE_AXES
from .profiles import PROFILES, make_profile
from .store import minmax_decimate
from .vehicle import vehicle_state

__all__ = ["SOURCES", "serve"]

UPDATE_MS = 100
BUCKETS = 300
AXES = ("roll", "pitch", "yaw")
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")

#: data source -> (store key, fields read); one source per key, its lines share the times
SOURCES = {
    "src_attitude": ("ATTITUDE", list(AXES)),
    "src_setpoint": ("ATTITUDE_TARGET", ["q0", "q1", "q2", "q3"]),
    "src_imu": ("HIGHRES_IMU", ["xgyro", "ygyro", "zgyro", "xacc", "yacc", "zacc"]),
    "src_rotor": ("ACTUATOR_OUTPUT_STATUS", [f"actuator{i}" for i in range(4)]),
    "src_integ": ("DEBUG_VECT.INTEG", ["x", "y", "z"]),
}


def _columns(name, v):
    """The plotted columns of source ``name`` from the store's fields (degrees for angles)."""
    if name == "src_attitude":
        return {a: np.degrees(v[a]) for a in AXES}
    if name == "src_setpoint":
        eul = quaternion_to_euler(v["q0"], v["q1"], v["q2"], v["q3"])
        return {a: np.degrees(x) for a, x in zip(AXES, eul, strict=True)}
    if name == "src_imu":
        gyro = {f: np.degrees(v[f]) for f in ("xgyro", "ygyro", "zgyro")}
        return {**gyro, **{f: v[f] for f in ("xacc", "yacc", "zacc")}}
    return dict(v)


#: plot -> (title, source, [(column, legend)])
PLOTS = {
    "gyro": ("gyro (°/s)", "src_imu", [("xgyro", "x"), ("ygyro", "y"), ("zgyro", "z")]),
    "accel": ("accelerometer (m/s²)", "src_imu", [("xacc", "x"), ("yacc", "y"), ("zacc", "z")]),
    "rotor": ("rotor commands (0..1)", "src_rotor", [(f"actuator{i}", f"rotor {i + 1}") for i in range(4)]),
    "integ": ("integrator states", "src_integ", [("x", "roll"), ("y", "pitch"), ("z", "yaw")]),
}


class _Page:
    """One browser session's document."""

    def __init__(self, backend, doc, window, tuner=None, tune_armed=False):
        from .tuning_panel import TuningPanel

        self.backend, self.doc, self.window = backend, doc, window
        self.sources = {}
        # one explicit x range, moved once per refresh: a shared auto-range would be recomputed
        # over every line of every plot at each of the refresh's stream events
        self.x_range = Range1d(0.0, window)
        for name, (_, fields) in SOURCES.items():
            cols = _columns(name, {f: np.array([]) for f in fields})
            self.sources[name] = ColumnDataSource(data={"t": [], **{c: [] for c in cols}}, name=name)
        att = [self._attitude_plot(i, a) for i, a in enumerate(AXES)]
        other = [self._plot(*PLOTS[name]) for name in PLOTS]
        plots = [att[0], other[0], att[1], other[1], att[2], other[2], other[3]]  # attitude left, the rest right
        self.vehicle = Div(name="vehicle", width=360, height=70)  # armed, mode, status and sensors at a glance
        self.health = Div(name="health", width=360, height=380, styles={"overflow-y": "auto"})
        self.log = Div(name="events", width=360, height=240, styles={"overflow-y": "auto"})
        self.lag = Div(name="lag", text="", width=360, height=20)
        self.clock = ColumnDataSource(data={"wall": [0.0]}, name="src_clock")  # arrival time of the newest sample
        grid = column(*[row(*plots[i : i + 2]) for i in range(0, len(plots), 2)])
        self.tuning = TuningPanel(backend, tuner, even_armed=tune_armed)
        doc.add_root(
            row(grid, column(self.vehicle, self._controls(), self.health, self.lag, self.log), self.tuning.layout())
        )
        doc.add_root(self.clock)
        doc.title = "lqigdg ground station"
        self.seen, self.tick, self.t_end = {}, 0, {}
        self.vehicle_mode = None  #: the mode the vehicle last reported
        #: what the mode selector showed when it last followed the vehicle (or was submitted): while
        #: it shows something else, the operator has picked a mode not yet sent, which is kept
        self.mode_followed = None
        self.rollover = int(4 * BUCKETS + 2 * window / (UPDATE_MS / 1000))
        doc.add_periodic_callback(self.update, UPDATE_MS)

    # ---- layout -------------------------------------------------------------------------
    def _figure(self, title):
        return figure(
            title=title,
            width=520,
            height=200,
            x_range=self.x_range,
            tools="xpan,xwheel_zoom,reset,save",
            x_axis_label="vehicle time (s)",
        )

    def _attitude_plot(self, i, axis):
        f = self._figure(f"{axis} (°): set-point and estimate")
        f.step("t", axis, source=self.sources["src_setpoint"], color="black", mode="after", line_dash="dashed")
        f.line("t", axis, source=self.sources["src_attitude"], color=COLORS[i])
        return column(_key([("set-point (dashed)", "black"), ("estimate", COLORS[i])]), f)

    def _plot(self, title, source, lines):
        f = self._figure(title)
        for (col, _), color in zip(lines, COLORS, strict=False):
            f.line("t", col, source=self.sources[source], color=color)
        return column(_key([(label, color) for (_, label), color in zip(lines, COLORS, strict=False)]), f)

    def _controls(self):
        b = self.backend
        arm = Button(label="Arm", button_type="danger", name="btn_arm")
        disarm = Button(label="Disarm", button_type="success", name="btn_disarm")
        arm.on_click(lambda: b.submit("arm", lambda link: commands.arm(link, True) and None))
        disarm.on_click(lambda: b.submit("disarm", lambda link: commands.arm(link, False) and None))
        self.sp = {a: Spinner(title=f"{a} (°)", value=0.0, step=1.0, width=90, name=f"sp_{a}") for a in AXES}
        send = Button(label="Send set-point", name="btn_setpoint")
        send.on_click(self._send_setpoint)
        self.profile = Select(title="profile", value="square", options=list(PROFILES), name="profile", width=100)
        self.profile_axes = Select(
            title="axes", value="roll+pitch", options=list(PROFILE_AXES), name="profile_axes", width=100
        )
        self.amplitude = Spinner(title="amplitude (°)", value=20.0, step=1.0, low=0.0, width=90, name="amplitude")
        self.freq = Spinner(title="freq (Hz)", value=0.02, step=0.01, low=0.001, width=90, name="freq")
        self.duration = Spinner(title="duration (s)", value=100.0, step=10.0, low=1.0, width=90, name="duration")
        start = Button(label="Start profile", name="btn_profile_start")
        stop = Button(label="Stop profile", name="btn_profile_stop")
        start.on_click(self._start_profile)
        stop.on_click(b.stop_profile)
        self.param_name = TextInput(title="parameter", name="param_name", width=120)
        self.param_value = TextInput(title="value", name="param_value", width=100)
        pset = Button(label="Set", name="btn_param_set")
        pset.on_click(self._set_param)
        plist = Button(label="List parameters", name="btn_param_list")
        plist.on_click(lambda: b.submit("parameters", _param_listing))
        self.mode = Select(
            title="mode", value=SELECTABLE[0].name, options=[m.name for m in SELECTABLE], name="mode", width=120
        )
        self.mode_followed = self.mode.value
        set_mode = Button(label="Set mode", name="btn_mode")
        set_mode.on_click(self._submit_mode)
        cal_gyro = Button(label="Calibrate gyro", name="btn_cal_gyro")
        cal_level = Button(label="Calibrate level", name="btn_cal_level")
        cal_gyro.on_click(lambda: b.submit("calibration (gyro)", lambda link: _calibration(link, gyro=True)))
        cal_level.on_click(lambda: b.submit("calibration (level)", lambda link: _calibration(link, level=True)))
        widgets = [
            row(arm, disarm),
            row(*self.sp.values()),
            send,
            row(self.profile, self.profile_axes),
            row(self.amplitude, self.freq, self.duration),
            row(start, stop),
            row(self.param_name, self.param_value),
            row(pset, plist),
            row(self.mode, set_mode),
            row(cal_gyro, cal_level),
        ]
        if b.replay:
            for w in (arm, disarm, send, start, stop, pset, plist, set_mode, cal_gyro, cal_level):
                w.disabled = True
        return column(Div(text="<b>replay</b>" if b.replay else "<b>commands</b>"), *widgets)

    # ---- callbacks (Bokeh's thread; the link is only touched through the backend) --------
    def _send_setpoint(self):
        deg = [float(self.sp[a].value or 0.0) for a in AXES]
        rad = [math.radians(v) for v in deg]
        label = "set-point " + "/".join(f"{v:g}" for v in deg) + "°"
        self.backend.submit(label, lambda link: _echoed_setpoint(link, rad))

    def _start_profile(self):
        try:
            fn = make_profile(
                self.profile.value,
                axes=self.profile_axes.value,
                amplitude_deg=float(self.amplitude.value),
                freq=float(self.freq.value),
                duration=float(self.duration.value),
            )
        except (TypeError, ValueError) as e:
            self.backend.note(f"profile: FAILED: {e}")
            return
        self.backend.start_profile(fn, self.duration.value, self.profile.value)

    def _submit_mode(self):
        """Send the mode the selector shows; from then on it follows the vehicle again."""
        mode = self.mode_followed = self.mode.value
        self.backend.submit(f"mode {mode}", lambda link: _mode_set(link, mode))

    def _set_param(self):
        name = (self.param_name.value or "").strip()
        try:
            value = float(self.param_value.value)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            self.backend.note(f"parameter {name}: FAILED: {self.param_value.value.strip()} is not a finite number")
            return
        self.backend.submit(f"parameter {name} = {value:g}", lambda link: _param_set(link, name, value))

    def _forget_session_before(self, t_new):
        """Clear every source whose newest sample is the old session's (later than ``t_new``, the
        first sample of the vehicle's new session, by more than a second)."""
        for name, (key, _) in SOURCES.items():
            if self.t_end.get(key, -math.inf) > t_new + 1.0:
                self.sources[name].data = {c: [] for c in self.sources[name].data}
                del self.t_end[key]

    # ---- the 100 ms refresh -------------------------------------------------------------
    def update(self):
        """Stream what arrived since the last refresh, in min/max buckets of ``window / BUCKETS`` s."""
        store, width = self.backend.store, self.window / BUCKETS
        for name, (key, fields) in SOURCES.items():
            seen = self.seen.get(key)
            if seen is None:  # a new page: what the store holds of the window, then only what is new
                seen = max(0, store.count(key) - store.capacity)
            n, t, v = store.since(key, fields, seen)
            if n == seen or len(t) == 0:
                continue
            self.seen[key] = n
            t = t / 1e6
            restarted = _restart(self.t_end.get(key), t)
            if restarted is not None:  # the vehicle started again, its clock too: the old session goes
                t, v = t[restarted:], {f: x[restarted:] for f, x in v.items()}
                self._forget_session_before(t[0])
            before = self.t_end.get(key)
            self.t_end[key] = t[-1]
            keep = t >= t[-1] - self.window
            cols = _columns(name, {f: x[keep] for f, x in v.items()})
            self.sources[name].stream(_decimated(t[keep], cols, width, before), rollover=self.rollover)
        t_end = max(self.t_end.values(), default=None)
        if t_end is not None and t_end != self.x_range.end:
            self.x_range.update(
                start=max(0.0, t_end - self.window) if t_end > self.window else 0.0, end=max(t_end, self.window)
            )
        newest = store.arrived.get("ATTITUDE")
        if newest is not None:
            self.clock.data = {"wall": [newest]}
        self.tuning.refresh()
        self.tick += 1
        if self.tick % 10 == 0:  # text at 2 Hz, and only when it changed: each change re-lays out the page
            if newest is not None:
                _set_text(self.lag, f"display lag {1000 * (time.time() - newest):.0f} ms")
            h = self.backend.health()
            _set_text(self.health, _health_html(h, self.backend))
            state = vehicle_state(store.latest)
            last = max(store.arrived.values(), default=None)
            age = None if last is None else time.time() - last
            _set_text(self.vehicle, _vehicle_html(state, lost=h["link_lost"] and not self.backend.replay, age=age))
            if state.mode != self.vehicle_mode:  # the selector shows the vehicle's mode whenever it
                self.vehicle_mode = state.mode  # changes, unless the operator has picked one not yet sent
                if state.mode in {m.name for m in SELECTABLE} and self.mode.value == self.mode_followed:
                    self.mode.value = self.mode_followed = state.mode
            _set_text(
                self.log,
                "<br>".join(
                    f"{time.strftime('%H:%M:%S', time.localtime(t))} {html.escape(str(text))}"
                    for t, text in self.backend.events()[-40:][::-1]
                ),
            )


GAP_S = 0.5  #: vehicle time without a sample after which a plotted line is broken


def _restart(t_end, t):
    """The index in ``t`` (vehicle seconds) where the vehicle's clock started again, or None.

    A clock more than a second behind the sample before it (``t_end``: the last one streamed) is
    a new session: a restarted vehicle.
    """
    prev = np.concatenate(([t[0] if t_end is None else t_end], t[:-1]))
    back = np.nonzero(t < prev - 1.0)[0]
    return int(back[-1]) if back.size else None


def _decimated(t, cols, width, before):
    """``cols`` over ``t`` in min/max buckets of ``width`` s, with a NaN row before every sample
    that follows a gap longer than :data:`GAP_S` (``before``: the time of the last sample
    streamed), so that the lines break there."""
    gap = np.diff(np.concatenate(([t[0] if before is None else before], t))) > GAP_S
    bounds = [*sorted({0, *np.nonzero(gap)[0].tolist()}), len(t)]
    y = np.column_stack(list(cols.values()))
    parts_t, parts_y = [], []
    for a, b in itertools.pairwise(bounds):
        if gap[a]:
            parts_t.append(t[a : a + 1])
            parts_y.append(np.full((1, y.shape[1]), np.nan))
        td, yd = minmax_decimate(t[a:b], y[a:b], max(1, int(np.ceil((t[b - 1] - t[a]) / width))))
        parts_t.append(td)
        parts_y.append(yd.reshape(len(td), -1))
    td, yd = np.concatenate(parts_t), np.concatenate(parts_y)
    return {"t": td, **{c: yd[:, j] for j, c in enumerate(cols)}}


def _key(items):
    """A static legend above a plot. Bokeh's own legend re-renders its items (a canvas each) at every
    stream event of the lines it names; with seven plots streaming at 10 Hz that kept the browser's
    main thread busy for seconds at a time."""
    spans = " ".join(f"<span style='color:{color}'>&#9644; {html.escape(label)}</span>" for label, color in items)
    return Div(text=spans, height=18, width=520, styles={"font-size": "11px"})


def _set_text(div, text):
    if div.text != text:
        div.text = text


def _echoed_setpoint(link, rad):
    echo = commands.set_attitude(link, *rad, wait_echo=True)
    got = [float(a[0]) for a in quaternion_to_euler(*echo.q)]
    return "echoed " + "/".join(f"{math.degrees(x):.1f}" for x in got) + "°"


def _param_set(link, name, value):
    return f"{commands.set_param(link, name, value):g} in force"


def _mode_set(link, name):
    commands.set_mode(link, name)
    return "accepted"


def _calibration(link, *, gyro=False, level=False):
    offsets = commands.calibrate(link, gyro=gyro, level=level)
    return "done: " + ", ".join(f"{k} {v:+.4f}" for k, v in sorted(offsets.items()))


def _vehicle_html(v, *, lost=False, age=None):
    """QGroundControl's toolbar in a line or two: armed state, mode, system status, sensor health.

    With the link ``lost`` the panel is red, with the age (s) of the last message, and what the
    vehicle last said is shown as that, greyed.
    """
    if lost:
        since = "no message yet" if age is None else f"last message {age:.1f} s ago"
        known = (
            "" if v.armed is None else (f"<br><span style='color:#777'>last known: {html.escape(v.summary())}</span>")
        )
        return f"<div style='background:#d62728;color:#fff;padding:4px'><b>LINK LOST</b>: {since}</div>{known}"
    if v.armed is None:
        return "<b>vehicle</b>: no heartbeat yet"
    armed = "<b style='color:#d62728'>ARMED</b>" if v.armed else "<b style='color:#2ca02c'>disarmed</b>"
    status_color = {"ACTIVE": "#2ca02c", "STANDBY": "#555", "CALIBRATING": "#ff7f0e"}.get(v.status, "#d62728")
    sensors = " ".join(
        f"<span style='color:{'#2ca02c' if state == 'ok' else '#d62728'}'>{'&#10004;' if state == 'ok' else '&#10008;'}"
        f" {html.escape(name)}</span>"
        for name, state in v.sensors.items()
    )
    status = f"<b style='color:{status_color}'>{html.escape(v.status)}</b>"
    gains = "" if v.gains is None else f" &nbsp; gains <b>{v.gains:08x}</b>"
    return (
        f"{armed} &nbsp; mode <b>{html.escape(v.mode)}</b> &nbsp; {status}{gains}<br>{sensors or 'no SYS_STATUS yet'}"
    )


def _param_listing(link):
    params = commands.get_params(link)
    return ", ".join(f"{k}={v:g}" for k, v in sorted(params.items()))


def _health_html(h, backend):
    age = "none yet" if h["heartbeat_age"] is None else f"{h['heartbeat_age']:.1f} s"
    state = "<b style='color:#d62728'>LINK LOST</b>" if h["link_lost"] else "<b style='color:#2ca02c'>link ok</b>"
    if backend.replay:
        src = backend.source
        state = f"<b>replay</b> ×{src.speed:g}" + (" (finished)" if src.done else "")
    rates = "".join(f"<tr><td>{k}</td><td align=right>{v:.1f}</td></tr>" for k, v in sorted(h["rates"].items()))
    return (
        f"{state}<br>heartbeat age {age}<br>received {h['received']}, sent {h['sent']}, lost {h['lost']}"
        f"<table><tr><th>message</th><th>/s</th></tr>{rates}</table>"
    )


def _origins(host, port):
    """The page's own origins: the address it listens on, or every address of this machine when
    it listens on all of them (never ``*``: a page of another site must not drive the rig)."""
    names = {host, "127.0.0.1", "localhost"}
    if host in ("0.0.0.0", "::", ""):
        names.discard(host)
        names.add(socket.gethostname())
        try:
            names.update(a[4][0] for a in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET))
        except socket.gaierror:
            pass
    return sorted(f"{n}:{port}" for n in names)


def _denied(doc):
    doc.add_root(
        Div(text="<b>access denied</b>: open the address the ground station printed, with its token", name="denied")
    )
    doc.title = "lqigdg ground station"


def _checked_websockets(server, secret):
    """Bokeh's websocket handler of ``server`` replaced by one that checks the session token first:
    signed by this server (``secret``), well formed, not expired. A forged or malformed token is
    refused by closing the socket; Bokeh's own checks raised (a TypeError, a base64 error, a
    ProtocolError) into the server's log for each one."""
    from bokeh.server.views.ws import WSHandler
    from bokeh.util.token import check_token_signature, get_token_payload

    class CheckedWSHandler(WSHandler):
        def open(self):
            token = self._token
            try:
                ok = (
                    self.selected_subprotocol == "bokeh"
                    and token is not None
                    and check_token_signature(token, signed=True, secret_key=secret)
                    and time.time() < get_token_payload(token)["session_expiry"]
                )
            except Exception:  # any token Bokeh cannot read is a refused one
                ok = False
            if not ok:
                self.close(code=1008, reason="invalid session token")
                return None
            return super().open()

    for rule in server._tornado.wildcard_router.rules:
        if rule.target is WSHandler:
            rule.target = CheckedWSHandler


def serve(
    backend, host="127.0.0.1", port=5006, *, window=20.0, on_ready=None, token=None, tuner=None, tune_armed=False
):
    """Serve the dashboard until interrupted (blocks; Ctrl-C returns).

    Parameters
    ----------
    backend : Backend
        Already started.
    host, port : str, int
        Where to listen; 127.0.0.1 unless the operator asks for more.
    window : float
        Seconds of history on the plots.
    on_ready : callable, optional
        Called with the page's URL once the server listens.
    token : str, optional
        Required as ``?token=…`` in the page's address (as Jupyter does); a page opened without
        it shows no plots and no controls. Websockets are accepted from the page's own origins only.
    tuner : groundstation.tuning.Tuner, optional
        The rig spec's design loop behind the tuning panel (None: the panel says how to get one).
    tune_armed : bool
        Let the panel put gains in force while armed in ATTITUDE.
    """

    def page(doc):
        if token is not None:
            given = doc.session_context.request.arguments.get("token", [b""])[0]
            if not hmac.compare_digest(given, token.encode()):
                _denied(doc)
                return
        _Page(backend, doc, window, tuner, tune_armed)

    secret = secrets.token_urlsafe(32).encode()  # sessions signed by this process only
    server = Server(
        {"/": Application(FunctionHandler(page))},
        address=host,
        port=port,
        allow_websocket_origin=_origins(host, port),
        num_procs=1,
        sign_sessions=True,
        secret_key=secret,
    )
    _checked_websockets(server, secret)
    server.start()
    if on_ready is not None:
        shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
        on_ready(f"http://{shown}:{port}/" + ("" if token is None else f"?token={token}"))
    try:
        server.io_loop.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
