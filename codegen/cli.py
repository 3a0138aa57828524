"""The ``lqigdg`` command line: ``design`` (this module), more subcommands as they land.

Exit status: 0 success, 2 a bad spec or an infeasible design (message on stderr).
"""

import argparse
import json
import sys

from .errors import InfeasibleDesignError, LqigdgError

__all__ = ["main"]


def _cmd_design(args):
    from .design import design
    from .report import design_json, design_text
    from .spec import load_spec

    d = design(load_spec(args.config))
    if args.json:
        print(json.dumps(design_json(d, continuous=args.continuous), indent=2, sort_keys=True))
    else:
        print(design_text(d, continuous=args.continuous))
    d.require_feasible()
    return 0


def _cmd_generate(args):
    from .generate import generate

    paths = generate(args.config, args.out, numeric=args.numeric, prefix=args.prefix, controller=args.controller)
    for p in paths:
        print(p)
    return 0


def _progress(names):
    """The scenario runs' progress bar and per-scenario verdict lines, on stderr."""

    def bar(name, ctl, frac):
        n = round(30 * frac)
        print(f"\r  {name:<12} {ctl:<5} [{'#' * n}{'.' * (30 - n)}] {100 * frac:5.1f}%", end="", file=sys.stderr,
              flush=True)  # fmt: skip

    def progress(name, res):
        verdict = "PASS" if not res["failures"] else "FAIL"
        print(f"\r[{names.index(name) + 1}/{len(names)}] {name:<12} {verdict}" + " " * 40, file=sys.stderr, flush=True)
        for f in res["failures"]:
            print(f"      {f}", file=sys.stderr)

    return bar, progress


def _verdict(results, html, as_json):
    """Print the report's place (or the metrics) and the tally; the exit status."""
    failed = [n for n, r in results.items() if r["failures"]]
    if as_json:
        print((html.parent / "metrics.json").read_text())
    else:
        print(f"report: {html}")
        print(f"{len(results) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


def _cmd_sitl(args):
    from hil.scenarios import SCENARIOS
    from hil.sitl import run_scenarios, write_report

    from .spec import load_spec

    spec = load_spec(args.config)
    if args.live is not None:
        return _sitl_live(spec, args)
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)

    bar, progress = _progress(names)

    results = run_scenarios(spec, names, args.numeric, progress=progress, transport=args.transport, on_step=bar,
                            signing_key=_key(args))  # fmt: skip
    html = write_report(spec, results, args.out)
    return _verdict(results, html, args.json)


def _key(args):
    from .signing import load_key

    return load_key(getattr(args, "key_file", None), getattr(args, "passphrase", None))


def _signing_args(parser):
    g = parser.add_argument_group("MAVLink 2 signing")
    g.add_argument("--key-file", default=None, help="32-byte key (raw, or 64 hex digits)")
    g.add_argument("--passphrase", default=None, help="hashed with SHA-256, as QGroundControl and MAVProxy do")


def _cmd_hil(args):
    import html as _html

    from hil.budget import BudgetError, check_budget, firmware_streams, format_budget, serial_budget
    from hil.scenarios import SCENARIOS
    from hil.sitl import run_scenarios, write_report

    from .spec import load_spec

    spec = load_spec(args.config)
    links = 1 if args.port else 2
    budget = serial_budget(firmware_streams(spec), baud=args.baud, links=links)
    table = format_budget(budget, args.baud)
    print(table, file=sys.stderr)
    try:
        check_budget(budget)
    except BudgetError as e:
        raise LqigdgError(f"hil: {e}; lower the stream rates (SR_* parameters) or the control rate, "
                          "or raise --baud") from None  # fmt: skip
    if args.budget:
        return 0
    if args.build:
        if args.target is None:
            raise LqigdgError("hil: --build needs --target")
        return _hil_build(spec, args)
    if args.port:
        return _hil_serial(spec, args)
    if args.target is None or args.target == "nucleo-f401re":
        raise LqigdgError(
            "hil: fly on --target qemu-mps2-an385|qemu-mps2-an386, or on a flashed board with --port DEVICE"
        )
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)

    bar, progress = _progress(names)

    try:
        results = run_scenarios(spec, names, args.numeric, progress=progress, on_step=bar, target=args.target,
                                signing_key=_key(args))  # fmt: skip
    except FileNotFoundError as e:
        raise LqigdgError(f"hil: {e}") from None
    extra = f"<p>target {args.target}, {args.numeric} build</p><pre>{_html.escape(table)}</pre>"
    html = write_report(spec, results, args.out, title=f"HIL report ({args.target})", extra_html=extra)
    return _verdict(results, html, args.json)


def _host_port(text, what):
    """``(host, port)`` of a ``HOST:PORT`` option; ``what`` names it in the error."""
    host, _, port = text.rpartition(":")
    if not port.isdigit() or not host:
        raise LqigdgError(f"{what} wants HOST:PORT, got {text!r}")
    return host, int(port)


def _print_final_attitude(rows):
    """The plant's true attitude at the end of a real-time flight (rows of ``[t, φ, θ, ψ]``)."""
    import math

    print("final attitude (true): " + ", ".join(f"{a} {math.degrees(v):.2f}°" for a, v in
                                                zip(("roll", "pitch", "yaw"), rows[-1, 1:], strict=True)))  # fmt: skip


def _hil_serial(spec, args):
    from hil.mavsim import LockstepError
    from hil.plant import PlantOptions
    from hil.serial_hil import SerialHil

    host, port = _host_port(args.gcs, "hil: --gcs")
    try:
        with SerialHil(args.port, args.baud, gcs=(host, port)) as hil:
            where = f"udp {host}:{port} (lqigdg gcs --connect udpin:{host}:{port})"
            print(f"HIL in real time on {args.port} at {args.baud} baud for {args.duration:g} s; telemetry to {where}",
                  file=sys.stderr, flush=True)  # fmt: skip
            rows, worst = hil.run_realtime(spec, args.duration, PlantOptions(seed=1))
    except LockstepError as e:
        raise LqigdgError(f"hil: {e}") from None
    _print_final_attitude(rows)
    print(f"worst lag behind real time: {1000 * worst:.1f} ms")
    return 0


def _hil_build(spec, args):
    from hil.firmware import build_firmware

    try:
        elf = build_firmware(spec, args.build, numeric=args.numeric, target=args.target, signing_key=_key(args))
    except (RuntimeError, ValueError) as e:
        raise LqigdgError(f"hil: {e}") from None
    print(f"built {elf} and {elf.with_suffix('.bin')}")
    if args.target == "nucleo-f401re":
        print(
            f"flash: st-flash write {elf.with_suffix('.bin')} 0x08000000   "
            f"(or: openocd -f board/st_nucleo_f4.cfg -c 'program {elf} verify reset exit')"
        )
    return 0


def _sitl_live(spec, args):
    import signal
    import tempfile
    import threading

    from hil.firmware import build_firmware
    from hil.mavsim import LockstepError, MavlinkSitl
    from hil.plant import PlantOptions

    host, port = _host_port(args.gcs, "sitl: --gcs")
    if not args.live > 0:
        raise LqigdgError(f"sitl: --live wants a positive duration, got {args.live:g}")
    exe = build_firmware(spec, tempfile.mkdtemp(prefix="lqigdg_live_"), numeric=args.numeric, signing_key=_key(args))
    stop = threading.Event()  # SIGTERM ends the flight as its duration would
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with MavlinkSitl(exe, gcs_host=host, gcs_port=port, own_gcs=False) as sim:
            print(f"SITL in real time for {args.live:g} s (or until SIGTERM); firmware telemetry to udp {host}:{port} "
                  f"(watch with: lqigdg gcs --connect udpin:{host}:{port})", file=sys.stderr, flush=True)  # fmt: skip
            rows = sim.run_realtime(spec, args.live, PlantOptions(seed=args.seed), stop=stop)
    except LockstepError as e:
        raise LqigdgError(f"sitl: {e}") from None
    _print_final_attitude(rows)
    return 0


def _cmd_gcs(args):
    if args.replay is not None and args.no_web:
        raise LqigdgError("gcs: --replay plays into the dashboard; drop --no-web")
    if args.no_web:
        return _gcs_headless(args)
    from groundstation.backend import Backend, open_source
    from groundstation.dashboard import serve

    host, port = _host_port(args.web, "gcs: --web")
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"lqigdg: warning: the dashboard listens on {host}: anyone who reaches it can command the rig",
              file=sys.stderr)  # fmt: skip
    try:
        source = open_source(args.connect, baud=args.baud, log=args.log, replay=args.replay, speed=args.speed,
                             signing_key=_key(args))  # fmt: skip
    except (OSError, ValueError) as e:
        raise LqigdgError(f"gcs: {e}") from None
    backend = Backend(source).start()
    what = f"replay of {args.replay} at x{args.speed:g}" if args.replay else args.connect
    try:
        serve(backend, host, port, window=args.window,
              on_ready=lambda url: print(f"dashboard: {url} ({what})", file=sys.stderr, flush=True))  # fmt: skip
    except OSError as e:
        raise LqigdgError(f"gcs: cannot serve the dashboard on {args.web}: {e.strerror}") from None
    finally:
        backend.stop()
    if backend.error is not None:
        raise LqigdgError(f"gcs: the link failed: {backend.error}")
    return 0


def _gcs_headless(args):
    from groundstation.headless import run_headless
    from groundstation.profiles import make_profile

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
        return run_headless(args.connect, baud=args.baud, log=args.log, profile=profile, duration=args.duration,
                            arm=args.arm, signing_key=_key(args))  # fmt: skip
    except OSError as e:
        raise LqigdgError(f"gcs: {e}") from None


def _cmd_identify(args):
    from .identify import identify, load_csv, load_tlog, plot_fits, write_identified_spec
    from .spec import load_spec

    spec = load_spec(args.config)
    logs = []
    for path in args.logs:
        logs.append(load_tlog(path) if str(path).endswith(".tlog") else load_csv(path))
    start = load_spec(args.start).rho if args.start else None
    res = identify(spec, logs, start=start)
    out = write_identified_spec(args.config, res, logs, args.output)
    if args.plots:
        for p in plot_fits(spec, res, logs, args.plots):
            print(f"plot {p}")
    for n, v in res["rho"].items():
        se = res["stderr"].get(n)
        print(f"{n:<7} {v: .6g}" + (f"  ± {se:.3g}" if se is not None else "  (not identified)"))
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {out}")
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="lqigdg", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("design", help="design and verify the game gains of a rig spec")
    d.add_argument("config", help="rig spec (TOML)")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    d.add_argument("--continuous", action="store_true", help="report the continuous-time game")
    d.set_defaults(func=_cmd_design)
    g = sub.add_parser("generate", help="generate the flight controller's C core")
    g.add_argument("config", help="rig spec (TOML) with a [codegen] table")
    g.add_argument("-o", "--out", required=True, help="output directory (core/ is written below it)")
    g.add_argument("--numeric", choices=("fixed", "float"), default="fixed", help="arithmetic of the core")
    g.add_argument("--prefix", default=None, help="C symbol prefix (default: [codegen].prefix)")
    g.add_argument("--controller", choices=("game", "lqr"), default="game",
                   help="the game gains (default) or the LQR baseline with the same Q and R")  # fmt: skip
    g.set_defaults(func=_cmd_generate)
    s = sub.add_parser("sitl", help="fly the paper's scenarios: generated firmware against the nonlinear rig")
    s.add_argument("config", help="rig spec (TOML) with a [codegen] table")
    s.add_argument("--scenario", default="all",
                   choices=("all", "level", "square", "disturbance", "added_mass", "lqr_compare"))  # fmt: skip
    s.add_argument("--numeric", choices=("fixed", "float"), default="fixed")
    s.add_argument("--transport", choices=("mavlink", "inprocess"), default="mavlink",
                   help="firmware process in MAVLink lockstep (default), or the core called in-process")  # fmt: skip
    s.add_argument("--out", default="out/sitl", help="report directory (PNG, metrics.json, index.html)")
    s.add_argument("--json", action="store_true", help="print the metrics as JSON")
    s.add_argument("--live", type=float, default=None, metavar="SECONDS",
                   help="no scenario: fly in real time for a ground station (lqigdg gcs) to command")  # fmt: skip
    s.add_argument("--gcs", default="127.0.0.1:14550", help="with --live: where the firmware sends its telemetry")
    s.add_argument("--seed", type=int, default=1, help="with --live: the plant's noise seed")
    _signing_args(s)
    s.set_defaults(func=_cmd_sitl)
    h = sub.add_parser("hil", help="HIL: the cross-compiled firmware on QEMU's Cortex-M, or a board on a serial port")
    h.add_argument("config", help="rig spec (TOML) with a [codegen] table")
    h.add_argument("--target", choices=("qemu-mps2-an385", "qemu-mps2-an386", "nucleo-f401re"), default=None,
                   help="QEMU board to fly on, or (with --build) any board to build for")  # fmt: skip
    h.add_argument("--build", default=None, metavar="DIR", help="only build --target's firmware (.elf, .bin) into DIR")
    h.add_argument("--scenario", default="all",
                   choices=("all", "level", "square", "disturbance", "added_mass", "lqr_compare"))  # fmt: skip
    h.add_argument("--numeric", choices=("fixed", "float"), default="fixed")
    h.add_argument("--out", default="out/hil", help="report directory")
    h.add_argument("--json", action="store_true", help="print the metrics as JSON")
    h.add_argument("--port", default=None, help="a real board's serial device (real time, one link for both)")
    h.add_argument("--baud", type=int, default=921600, help="serial baud rate the budget is checked against")
    h.add_argument("--duration", type=float, default=60.0, help="with --port: seconds to fly")
    h.add_argument("--gcs", default="127.0.0.1:14550", help="with --port: where the board's telemetry is forwarded")
    h.add_argument("--budget", action="store_true", help="print the serial budget and exit")
    _signing_args(h)
    h.set_defaults(func=_cmd_hil)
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
    c.add_argument("--log", default=None, help="record every packet to this .tlog")
    c.add_argument("--profile", default=None, help="step, square, sine, chirp or csv:FILE")
    c.add_argument("--axes", default="roll+pitch", choices=("roll", "pitch", "yaw", "roll+pitch"))
    c.add_argument("--amplitude", type=float, default=20.0, help="degrees")
    c.add_argument("--freq", type=float, default=0.02, help="Hz (square, sine; chirp start)")
    c.add_argument("--duration", type=float, default=10.0, help="seconds")
    c.add_argument("--arm", action="store_true", help="arm before the profile, disarm after")
    _signing_args(c)
    c.set_defaults(func=_cmd_gcs)
    i = sub.add_parser("identify", help="identify rho from logged runs (staged trust-region reflective LSQ)")
    i.add_argument(
        "logs", nargs="+", help="tlogs (HIGHRES_IMU + ACTUATOR_OUTPUT_STATUS) or CSV logs (t, cmd1..4, p, q, r)"
    )
    i.add_argument("--config", required=True, help="rig spec the logs were flown with")
    i.add_argument("--start", default=None, help="spec whose [rho] starts the fit (default: --config's)")
    i.add_argument("-o", "--output", required=True, help="identified rig spec to write")
    i.add_argument("--plots", default=None, help="directory for measured-against-simulated plots per log")
    i.set_defaults(func=_cmd_identify)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InfeasibleDesignError as e:
        print(f"lqigdg: infeasible design: {e}", file=sys.stderr)
        return 2
    except LqigdgError as e:
        print(f"lqigdg: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lqigdg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
