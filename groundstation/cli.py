"""``lqigdg gcs``: the ground station's command line (dashboard, headless, replay)."""

import json
import secrets
import socket
import sys

from codegen.errors import LqigdgError
from codegen.modes import SELECTABLE

from .signing import add_signing_arguments, key_from_arguments

__all__ = ["host_port", "ipv4_host", "register"]

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
CALIBRATIONS = {"gyro": ("gyro",), "level": ("level",), "both": ("gyro", "level")}


def host_port(text, what):
    """``(host, port)`` of a ``HOST:PORT`` option (``[::1]:PORT`` for IPv6); ``what`` names it in
    the error."""
    host, _, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LqigdgError(f"{what} wants HOST:PORT with a port from 1 to 65535, got {text!r}")
    return host, int(port)


def ipv4_host(host, what):
    """The IPv4 address of ``host`` (a name or a literal): the firmware's link speaks IPv4 only."""
    try:
        return socket.getaddrinfo(host, None, socket.AF_INET)[0][4][0]
    except (socket.gaierror, UnicodeError):
        raise LqigdgError(f"{what}: {host!r} has no IPv4 address (the firmware speaks IPv4)") from None


def _cmd_gcs(args):
    if args.replay is not None and args.no_web:
        raise LqigdgError("gcs: --replay plays into the dashboard; drop --no-web")
    if not args.no_web and (args.calibrate or args.mode):
        raise LqigdgError(
            "gcs: --calibrate and --mode are headless options (the dashboard has buttons for both); add --no-web"
        )
    if args.replay is not None and args.out:
        raise LqigdgError("gcs: --out forwards a live link; a replay has none")
    peers, streams = _peers(args), _streams(args)
    if args.replay is not None and streams:
        raise LqigdgError("gcs: --stream asks a live vehicle; a replay has none")
    if args.replay is not None and args.tune:
        raise LqigdgError("gcs: --tune uploads to a live vehicle; a replay has none")
    tuner, tunes = _tuning(args)
    if args.no_web:
        return _gcs_headless(args, peers, streams, tuner, tunes)
    from .backend import Backend, open_source

    host, port = host_port(args.web, "gcs: --web")
    token = secrets.token_urlsafe(18)  # on every address: a process on this machine is not the operator either
    if host not in LOCAL_HOSTS:
        print(
            f"lqigdg: the dashboard listens on {host}: only the address below, with its token, opens it",
            file=sys.stderr,
        )
    try:
        source = open_source(
            args.connect,
            baud=args.baud,
            log=args.log,
            replay=args.replay,
            speed=args.speed,
            max_log_bytes=args.max_log_bytes,
            signing_key=key_from_arguments(args),
        )
    except (OSError, ValueError) as e:
        raise LqigdgError(f"gcs: {e}") from None
    from .dashboard import serve  # Bokeh: imported once the source is open, so that a bad one is refused at once
    from .forward import Forwarder

    try:
        fwd = Forwarder(source, peers) if peers else None
    except OSError as e:
        source.close()
        raise LqigdgError(f"gcs: {e}") from None
    backend = Backend(source).start()
    for msg_id, interval in streams:
        backend.submit(f"stream {msg_id} every {interval:.0f} µs", _stream_request(msg_id, interval))
    if tunes:
        backend.submit("tune " + " ".join(args.tune), _tune_request(tuner, tunes, args.tune_armed))
    what = f"replay of {args.replay} at x{args.speed:g}" if args.replay else args.connect
    try:
        serve(
            backend,
            host,
            port,
            window=args.window,
            token=token,
            tuner=tuner,
            tune_armed=args.tune_armed,
            on_ready=lambda url: print(f"dashboard: {url} ({what})", file=sys.stderr, flush=True),
        )
    except OSError as e:
        raise LqigdgError(f"gcs: cannot serve the dashboard on {args.web}: {e.strerror}") from None
    finally:
        if fwd is not None:
            fwd.close()
        backend.stop()
    if backend.error is not None:
        raise LqigdgError(f"gcs: the link failed: {backend.error}")
    return 0


def _streams(args):
    """The ``--stream NAME=HZ`` options as ``[(message id, interval µs)]``."""
    from pymavlink import mavutil

    out = []
    for text in args.stream:
        name, _, hz = text.partition("=")
        msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name.strip().upper()}", None)
        try:
            rate = float(hz)
        except ValueError:
            rate = float("nan")
        if msg_id is None or not (0 < rate < 1e6):
            raise LqigdgError(
                f"gcs: --stream wants MESSAGE=HZ with a MAVLink message name and a rate above 0, got {text!r}"
            )
        out.append((msg_id, 1e6 / rate))
    return out


def _stream_request(msg_id, interval):
    """The backend job that asks for one stream (its outcome: ok, or the refusal)."""

    from . import commands

    def ask(link):
        commands.set_message_interval(link, msg_id, interval)

    return ask


def _tuning(args):
    """The ``--spec`` design loop and the ``--tune`` weights, each tune checked before connecting."""
    if not args.tune and args.spec is None:
        return None, {}
    if args.spec is None:
        raise LqigdgError("gcs: --tune needs --spec, the rig spec the firmware was built from")
    from codegen.tune import parse_tune

    from .tuning import Tuner

    tunes = {}
    for text in args.tune:
        axis, changes = parse_tune(text)
        tunes.setdefault(axis, {}).update(changes)
    tuner = Tuner(args.spec)
    if tunes:
        tuner.propose(tunes)  # infeasible, or beyond the build's formats: said now, before any connection
    return tuner, tunes


def _tune_request(tuner, tunes, even_armed):
    """The backend job that puts ``--tune``'s set in force (its outcome: the set, or the refusal)."""

    def tune(link):
        from .tuning import apply_tunes

        _, proposal = apply_tunes(link, tuner, tunes, even_armed=even_armed)
        return f"set {proposal.gains.set_id:08x} in force"

    return tune


def _peers(args):
    """The ``--out`` peers as IPv4 ``(host, port)``."""
    return [(ipv4_host(h, "gcs: --out"), p) for h, p in (host_port(o, "gcs: --out") for o in args.out)]


def _cmd_mavproxy_modes(args):
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # pymavlink prints its complaint about the file at import
        from .vehicle import install_mode_map, mavproxy_mode_map

    if args.install is None:
        print(json.dumps(mavproxy_mode_map(), indent=2))
        return 0
    path, ours, kept = install_mode_map(args.install)
    also = f", kept {kept} other entries" if kept else ""
    print(f"mavproxy-modes: wrote {ours} modes of MAV_TYPE 2 to {path}{also}")
    return 0


def _gcs_headless(args, peers, streams, tuner=None, tunes=None):
    from .headless import run_headless
    from .profiles import make_profile

    try:
        profile = (
            None
            if args.profile is None
            else make_profile(
                args.profile, axes=args.axes, amplitude_deg=args.amplitude, freq=args.freq, duration=args.duration
            )
        )
    except (ValueError, OSError) as e:
        raise LqigdgError(f"gcs: --profile: {e}") from None
    try:
        return run_headless(
            args.connect,
            baud=args.baud,
            log=args.log,
            profile=profile,
            duration=args.duration,
            arm=args.arm,
            signing_key=key_from_arguments(args),
            mode=args.mode,
            calibrate=() if args.calibrate is None else CALIBRATIONS[args.calibrate],
            forward=peers,
            streams=streams,
            tuner=tuner,
            tunes=tunes or {},
            tune_armed=args.tune_armed,
        )
    except OSError as e:
        raise LqigdgError(f"gcs: {e}") from None


# size: argparse declarations, one statement per option of gcs and mavproxy-modes
def register(sub):
    """Add ``gcs`` to the ``lqigdg`` subcommands."""
    from .profiles import AXES, PROFILES

    c = sub.add_parser("gcs", help="ground station: connect, record, play set-point profiles")
    c.add_argument(
        "--connect", default="udpin:127.0.0.1:14550", help="udpin:HOST:PORT, tcp:HOST:PORT or a serial device"
    )
    c.add_argument("--baud", type=int, default=921600)
    c.add_argument("--no-web", action="store_true", help="headless: terminal summary and progress bar")
    c.add_argument("--web", default="127.0.0.1:5006", help="HOST:PORT of the dashboard (default: localhost only)")
    c.add_argument("--window", type=float, default=20.0, help="seconds of history on the dashboard's plots")
    c.add_argument("--replay", default=None, help="play this .tlog into the dashboard instead of connecting")
    c.add_argument("--speed", type=float, default=1.0, help="replay speed (times real time)")
    c.add_argument(
        "--max-log-bytes",
        type=int,
        default=1 << 30,
        metavar="N",
        help="with --replay: refuse a tlog larger than this (default 1 GiB)",
    )
    c.add_argument("--log", default=None, help="record every packet to this .tlog")
    c.add_argument("--profile", default=None, help=f"{', '.join(PROFILES)} or csv:FILE")
    c.add_argument("--axes", default="roll+pitch", choices=tuple(AXES))
    c.add_argument("--amplitude", type=float, default=20.0, help="degrees")
    c.add_argument("--freq", type=float, default=0.02, help="Hz (square, sine; chirp start)")
    c.add_argument("--duration", type=float, default=10.0, help="seconds")
    c.add_argument("--arm", action="store_true", help="arm before the profile, disarm after")
    c.add_argument(
        "--calibrate",
        choices=tuple(CALIBRATIONS),
        default=None,
        help="headless: preflight calibration of the resting, disarmed rig first",
    )
    c.add_argument(
        "--mode",
        choices=[m.name for m in SELECTABLE],
        default=None,
        help="headless: select this flight mode before arming",
    )
    c.add_argument(
        "--spec",
        default=None,
        metavar="TOML",
        help="the rig spec the firmware was built from, which --tune and the dashboard's tuning design again",
    )
    c.add_argument(
        "--tune",
        action="append",
        default=[],
        metavar="AXIS:WEIGHTS",
        help="redesign and upload the gains before anything else, e.g. 'roll:Q=0.2,5,20;R=1;Rd=10' "
        "(repeatable; needs --spec)",
    )
    c.add_argument(
        "--tune-armed",
        action="store_true",
        help="let --tune and the dashboard put gains in force while armed in ATTITUDE",
    )
    c.add_argument(
        "--out",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also pass the link on to a ground station on UDP HOST:PORT (repeatable)",
    )
    c.add_argument(
        "--stream",
        action="append",
        default=[],
        metavar="MESSAGE=HZ",
        help="ask the vehicle to stream MESSAGE at HZ (MAV_CMD_SET_MESSAGE_INTERVAL; repeatable), "
        "e.g. HIGHRES_IMU=250 ACTUATOR_OUTPUT_STATUS=250 to record for identification",
    )
    add_signing_arguments(c)
    c.set_defaults(func=_cmd_gcs)
    m = sub.add_parser(
        "mavproxy-modes",
        help="the custom_mode_map.json that lets pymavlink and MAVProxy name the "
        "rig's modes: printed, or installed with --install",
    )
    m.add_argument(
        "--install",
        nargs="?",
        const="~/.pymavlink/custom_mode_map.json",
        default=None,
        metavar="FILE",
        help="write it to FILE (default ~/.pymavlink/custom_mode_map.json, its folder created), "
        "keeping the file's other entries",
    )
    m.set_defaults(func=_cmd_mavproxy_modes)
