"""``lqigdg sitl``, ``lqigdg hil`` and ``lqigdg identify``: flying the generated firmware, and
identifying a rig from its logs."""

import math
import sys
from pathlib import Path

from codegen.cli import EXIT_FAILED, EXIT_OK, ProgressBar
from codegen.criteria import SCENARIOS
from codegen.errors import FirmwareLostError, LqigdgError
from groundstation.cli import host_port, ipv4_host
from groundstation.signing import add_signing_arguments, key_from_arguments

from .campaign.cli import refuse_replay_options
from .campaign.cli import register as register_campaign
from .targets import TARGETS

__all__ = ["register"]


class _ScenarioProgress:
    """A bar per scenario and controller on a terminal; one verdict line per scenario everywhere."""

    def __init__(self, names):
        self.names, self.bar = list(names), None

    def step(self, name, ctl, frac):
        if self.bar is None or self.bar.label != f"{name:<12} {ctl:<5}":
            self.bar = ProgressBar(sys.stderr, f"{name:<12} {ctl:<5}")
        self.bar.update(frac)

    def scenario(self, name, res):
        verdict = "PASS" if not res["failures"] else "FAIL"
        if self.bar is not None and self.bar.tty:
            print("\r" + " " * 60 + "\r", end="", file=sys.stderr)
        self.bar = None
        print(f"[{self.names.index(name) + 1}/{len(self.names)}] {name:<12} {verdict}", file=sys.stderr, flush=True)
        for f in res["failures"]:
            print(f"      {f}", file=sys.stderr)


def _fly(
    spec,
    args,
    *,
    target="posix",
    transport="mavlink",
    title="SITL report",
    extra_html="",
    plant_spec=None,
    scenarios=None,
    names=None,
):
    """The scenarios of ``args``, the report and the tally; the exit status."""
    from .sim.lockstep import LockstepError
    from .sim.runs import run_scenarios, write_report

    _check_writable(args.out, args.command)
    names = names or (SCENARIOS if args.scenario == "all" else (args.scenario,))
    progress = _ScenarioProgress(names)
    try:
        results = run_scenarios(
            spec,
            names,
            args.numeric,
            progress=progress.scenario,
            transport=transport,
            on_step=progress.step,
            target=target,
            signing_key=key_from_arguments(args),
            plant_spec=plant_spec,
            scenarios=scenarios,
        )
    except FileNotFoundError as e:
        raise LqigdgError(f"{args.command}: {e}") from None
    except LockstepError as e:
        raise FirmwareLostError(f"{args.command}: {e}") from None
    html = write_report(spec, results, args.out, title=title, extra_html=extra_html)
    failed = [n for n, r in results.items() if r["failures"]]
    if args.json:
        print((html.parent / "metrics.json").read_text())
    else:
        print(f"report: {html}")
        print(f"{len(results) - len(failed)} passed, {len(failed)} failed")
    return EXIT_FAILED if failed else EXIT_OK


def _check_writable(out, command):
    """Refuse a report directory that cannot be written before anything flies."""
    probe = Path(out) / ".lqigdg-write-test"
    try:
        Path(out).mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise LqigdgError(f"{command}: cannot write the report to {out}: {e.strerror}") from None


def _cmd_sitl(args):
    from codegen.spec import load_spec

    refuse_replay_options(args)
    if args.campaign is not None:
        return _sitl_replay(args)
    spec = load_spec(args.config)
    if args.scenario == "identify":
        return _sitl_identify(spec, args)
    if args.build is not None:
        if args.live is not None:
            raise LqigdgError("sitl: --build only builds; drop --live")
        return _sitl_build(spec, args)
    if args.live is not None:
        return _sitl_live(spec, args)
    return _fly(spec, args, transport=args.transport)


def _sitl_replay(args):
    """One sample of a campaign flown again as a single run, its report with both controllers."""
    from .campaign.cli import replay_sample

    design, plant, sc, values = replay_sample(args.config, args.campaign, args.sample)
    note = "<p>Sample {} of the campaign in {}: {}.</p>".format(
        args.sample, args.campaign, ", ".join(f"{k} = {v:.6g}" for k, v in values.items()) or "nominal"
    )
    return _fly(
        design,
        args,
        transport=args.transport,
        title=f"campaign sample {args.sample}",
        extra_html=note,
        plant_spec=plant,
        scenarios={sc.name: sc},
        names=(sc.name,),
    )


def _print_final_attitude(rows):
    """The plant's true attitude at the end of a real-time flight (rows of ``[t, φ, θ, ψ]``)."""
    print(
        "final attitude (true): "
        + ", ".join(f"{a} {math.degrees(v):.2f}°" for a, v in zip(("roll", "pitch", "yaw"), rows[-1, 1:], strict=True))
    )


def _sitl_live(spec, args):
    import signal
    import threading

    from .build.cache import firmware
    from .sim.lockstep import LockstepError, MavlinkSitl
    from .sim.plant import PlantOptions

    host, port = host_port(args.gcs, "sitl: --gcs")
    host = ipv4_host(host, "sitl: --gcs")
    if not (math.isfinite(args.live) and args.live > 0):
        raise LqigdgError(f"sitl: --live wants a positive, finite duration in seconds, got {args.live:g}")
    stop = threading.Event()  # SIGTERM ends the flight as its duration would
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with (
            firmware(spec, numeric=args.numeric, signing_key=key_from_arguments(args)) as exe,
            MavlinkSitl(exe, gcs_host=host, gcs_port=port, own_gcs=False, clock="wall", store=args.store) as sim,
        ):
            print(
                f"SITL in real time for {args.live:g} s (or until SIGTERM); firmware telemetry to udp {host}:{port} "
                f"(watch with: lqigdg gcs --connect udpin:{host}:{port})",
                file=sys.stderr,
                flush=True,
            )
            rows = sim.run_realtime(spec, args.live, PlantOptions(seed=args.seed), stop=stop, history=1.0)
    except LockstepError as e:
        raise FirmwareLostError(f"sitl: {e}") from None
    _print_final_attitude(rows)
    return EXIT_OK


def _cmd_hil(args):
    import html as _html

    from codegen.spec import load_spec

    from .targets.budget import BudgetError, check_budget, firmware_streams, format_budget, serial_budget

    if args.list_targets:
        print(f"{'target':20s} {'runs on':24s} {'part, core':36s} links; cores")
        for t in TARGETS.values():
            if t.bare_metal:  # the host's build is sitl's
                print(t.describe())
        return EXIT_OK
    if args.config is None:
        raise LqigdgError("hil: a rig spec (CONFIG) is needed, or --list-targets")
    spec = load_spec(args.config)
    if args.target and args.numeric not in TARGETS[args.target].numerics:
        raise LqigdgError(
            f"hil: --target {args.target} builds the {' or '.join(TARGETS[args.target].numerics)} "
            f"core only, not --numeric {args.numeric}"
        )
    board = TARGETS[args.target].board if args.target else None
    links = 1 if args.port else board.links if board else 2
    baud = args.baud if args.baud is not None else board.baud if board else 921600
    budget = serial_budget(firmware_streams(spec), baud=baud, links=links)
    table = format_budget(budget, baud)
    print(table, file=sys.stderr)
    try:
        check_budget(budget)
    except BudgetError as e:
        raise LqigdgError(
            f"hil: {e}; lower the stream rates (SR_* parameters) or the control rate, or raise --baud"
        ) from None
    if args.budget:
        return EXIT_OK
    if args.build:
        if args.target is None:
            raise LqigdgError("hil: --build needs --target")
        return _hil_build(spec, args)
    if args.port:
        return _hil_serial(spec, args, baud)
    flyable = [n for n, t in TARGETS.items() if t.qemu_machine]
    if args.target not in flyable:
        raise LqigdgError(f"hil: fly on --target {'|'.join(flyable)}, or on a flashed board with --port DEVICE")
    extra = f"<p>target {args.target}, {args.numeric} build</p><pre>{_html.escape(table)}</pre>"
    return _fly(spec, args, target=args.target, title=f"HIL report ({args.target})", extra_html=extra)


def _hil_serial(spec, args, baud):
    import signal
    import threading

    from .sim.lockstep import LockstepError
    from .sim.plant import PlantOptions
    from .sim.serial_hil import SerialHil

    host, port = host_port(args.gcs, "hil: --gcs")
    host = ipv4_host(host, "hil: --gcs")
    stop = threading.Event()  # SIGTERM ends the flight as its duration would
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with SerialHil(args.port, baud, gcs=(host, port)) as hil:
            where = f"udp {host}:{port} (lqigdg gcs --connect udpin:{host}:{port})"
            print(
                f"HIL in real time on {args.port} at {baud} baud for {args.duration:g} s (or until SIGTERM); "
                f"telemetry to {where}",
                file=sys.stderr,
                flush=True,
            )
            rows, worst = hil.run_realtime(spec, args.duration, PlantOptions(seed=1), history=1.0, stop=stop)
    except LockstepError as e:
        raise LqigdgError(f"hil: {e}") from None
    _print_final_attitude(rows)
    print(f"worst lag behind real time: {1000 * worst:.1f} ms")
    return EXIT_OK


def _sitl_identify(spec, args):
    """The identification plan flown on the SITL firmware; its tlogs into ``--out``."""
    from .build.cache import firmware
    from .identify.record import IDENTIFICATION_STREAMS, record_plan
    from .sim.lockstep import LockstepError

    _check_writable(args.out, "sitl")
    rate = 1 / spec.control.Ts
    try:
        with firmware(spec, numeric=args.numeric, signing_key=key_from_arguments(args)) as exe:
            paths = record_plan(
                spec,
                exe,
                args.out,
                seed=args.seed,
                on_experiment=lambda e: print(
                    f"experiment {e.number}: {e.gcs_arguments()}", file=sys.stderr, flush=True
                ),
            )
    except LockstepError as e:
        raise FirmwareLostError(f"sitl: {e}") from None
    for p in paths:
        print(f"wrote {p}")
    streams = " ".join(f"--stream {n}={rate:g}" for n in IDENTIFICATION_STREAMS)
    print(f"on the rig: lqigdg gcs --no-web --arm {streams} --log expN.tlog plus each experiment's options above")
    fitted, check = paths[:-1], paths[-1]
    print(
        f"then: lqigdg identify {' '.join(str(p) for p in fitted)} --validate {check} --config {args.config} "
        "-o RIG_ID.toml"
    )
    return EXIT_OK


def _sitl_build(spec, args):
    from .build import build_firmware

    try:
        exe = build_firmware(spec, args.build, numeric=args.numeric, signing_key=key_from_arguments(args))
    except (RuntimeError, ValueError, OSError) as e:
        raise LqigdgError(f"sitl: {e}") from None
    print(f"built {exe}")
    print(f"run: {exe} --sim HOST:PORT --gcs HOST:PORT [--clock sim|wall] [--store PATH|none]")
    print("  --sim: a simulator that speaks the PX4 simulator protocol (HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out)")
    print("         and listens on TCP (PX4's default 127.0.0.1:4560); the firmware connects to it")
    print("  --gcs: where the ground station listens for UDP telemetry (default 127.0.0.1:14550)")
    print("  --clock sim: the simulator runs in lockstep (the default); wall: it runs in real time")
    print(f"  --store: parameters and the signing clock kept in PATH.0 and PATH.1 (default {exe}.store);")
    print("           none: not kept")
    return EXIT_OK


def _hil_build(spec, args):
    from .build import build_firmware

    try:
        elf = build_firmware(
            spec, args.build, numeric=args.numeric, target=args.target, signing_key=key_from_arguments(args)
        )
    except (RuntimeError, ValueError) as e:
        raise LqigdgError(f"hil: {e}") from None
    print(f"built {elf} and {elf.with_suffix('.bin')}")
    flash = TARGETS[args.target].flash_hint
    if flash:
        print("flash: " + flash.format(bin=elf.with_suffix(".bin"), elf=elf))
    return EXIT_OK


def _cmd_identify(args):
    from codegen.spec import load_spec

    from .identify import MAX_RELATIVE_SE, format_table, identify, load_log, plot_fits, write_identified_spec
    from .identify.fit import EXPERIMENT_FOR
    from .identify.plan import PLAN

    spec = load_spec(args.config)
    logs = [load_log(path, args.max_log_bytes) for path in args.logs]
    _check_writable(Path(args.output).resolve().parent, "identify")
    start = load_spec(args.start).rho if args.start else None
    checks = [load_log(path, args.max_log_bytes) for path in args.validate]
    fit = identify(spec, logs, start=start, estimate_tau=not args.fixed_tau, validation=checks)
    print(format_table(fit))
    for w in fit.warnings:
        print(f"warning: {w}", file=sys.stderr)
    missing = fit.not_identified
    if missing and not args.partial:
        plan = {e.number: e for e in PLAN}
        fly = sorted({EXPERIMENT_FOR[n] for n in missing})
        how = "; ".join(f"experiment {k} (lqigdg gcs --no-web --arm {plan[k].gcs_arguments()})" for k in fly)
        raise LqigdgError(
            f"identify: not identified: {', '.join(missing)} (relative standard error above "
            f"{MAX_RELATIVE_SE:.0%}); nothing written. Fly {how}, or pass --partial to keep their "
            "start values"
        )
    out = write_identified_spec(args.config, fit, logs, args.output)
    if args.plots:
        for p in plot_fits(spec, fit, logs, args.plots):
            print(f"plot {p}")
    print(f"wrote {out}")
    return EXIT_OK


def _cmd_prove(args):
    from codegen.spec import load_spec

    from .build import prove as pv

    spec = load_spec(args.config)
    try:
        proof = pv.prove(spec, args.numeric, args.controller, steps=args.steps)
    except (FileNotFoundError, RuntimeError) as exc:
        raise LqigdgError(f"prove: {exc}") from None
    left = proof.left()
    print(
        f"Frama-C EVA, then WP, on the {args.numeric} core of {spec.name} ({args.controller}), "
        f"from init and from any state, {args.steps} steps: {len(proof.alarms)} alarms in {proof.seconds:.0f} s"
    )
    for kind, n in sorted(proof.by_kind().items()):
        print(f"  {n:5d} {kind}")
    print(
        f"{len(proof.alarms) - len(left)} in the record's {len(proof.families())} families (docs/prove.md), "
        f"{len(left)} outside the record"
    )
    for a in left if not args.list else proof.alarms:
        print(f"  {a}")
    return EXIT_OK if not left else EXIT_FAILED


# size: argparse declarations, one statement per option of sitl, hil, identify and prove
def register(sub):
    """Add ``sitl``, ``hil``, ``campaign``, ``identify`` and ``prove`` to the ``lqigdg`` subcommands."""
    scenarios = ("all", *SCENARIOS)
    s = sub.add_parser("sitl", help="fly the paper's scenarios: generated firmware against the nonlinear rig")
    s.add_argument("config", help="rig spec (TOML) with a [codegen] table")
    s.add_argument(
        "--scenario",
        default="all",
        choices=(*scenarios, "identify"),
        help="a paper scenario, all of them, or identify: fly the identification plan and write its tlogs into --out",
    )
    s.add_argument("--numeric", choices=("fixed", "float"), default="fixed")
    s.add_argument(
        "--transport",
        choices=("mavlink", "inprocess"),
        default="mavlink",
        help="firmware process in MAVLink lockstep (default), or the core called in-process",
    )
    s.add_argument("--out", default="out/sitl", help="report directory (PNG, metrics.json, index.html)")
    s.add_argument("--json", action="store_true", help="print the metrics as JSON")
    s.add_argument(
        "--live",
        type=float,
        default=None,
        metavar="SECONDS",
        help="no scenario: fly in real time for a ground station (lqigdg gcs) to command; "
        "SIGTERM ends the flight early",
    )
    s.add_argument("--gcs", default="127.0.0.1:14550", help="with --live: where the firmware sends its telemetry")
    s.add_argument("--seed", type=int, default=1, help="with --live or --scenario identify: the plant's noise seed")
    s.add_argument(
        "--store",
        default=None,
        metavar="FILE",
        help="with --live: the vehicle's persistent storage (parameters, calibration, the signing "
        "clock) in FILE.0 and FILE.1, kept across runs; default: none, a fresh vehicle",
    )
    s.add_argument(
        "--build", default=None, metavar="DIR", help="only build the POSIX SITL firmware into DIR; print how to run it"
    )
    s.add_argument(
        "--campaign",
        default=None,
        metavar="DIR",
        help="fly one sample of the campaign in DIR again (its rig, scenario and controllers)",
    )
    s.add_argument("--sample", type=int, default=None, metavar="I", help="with --campaign: the sample to fly")
    add_signing_arguments(s)
    s.set_defaults(func=_cmd_sitl)
    h = sub.add_parser("hil", help="HIL: the cross-compiled firmware on QEMU's Cortex-M, or a board on a serial port")
    h.add_argument("config", nargs="?", default=None, help="rig spec (TOML) with a [codegen] table")
    h.add_argument("--list-targets", action="store_true", help="list the targets (part, core, links) and exit")
    h.add_argument(
        "--target",
        choices=[n for n, t in TARGETS.items() if t.bare_metal],
        default=None,
        help="QEMU board to fly on, or (with --build) any board to build for",
    )
    h.add_argument("--build", default=None, metavar="DIR", help="only build --target's firmware (.elf, .bin) into DIR")
    h.add_argument("--scenario", default="all", choices=scenarios)
    h.add_argument("--numeric", choices=("fixed", "float"), default="fixed")
    h.add_argument("--out", default="out/hil", help="report directory")
    h.add_argument("--json", action="store_true", help="print the metrics as JSON")
    h.add_argument("--port", default=None, help="a real board's serial device (real time, one link for both)")
    h.add_argument(
        "--baud",
        type=int,
        default=None,
        help="baud rate the serial budget is checked at (default: the target's, else 921600)",
    )
    h.add_argument(
        "--duration", type=float, default=60.0, help="with --port: seconds to fly (SIGTERM ends the flight early)"
    )
    h.add_argument("--gcs", default="127.0.0.1:14550", help="with --port: where the board's telemetry is forwarded")
    h.add_argument("--budget", action="store_true", help="print the serial budget and exit")
    add_signing_arguments(h)
    h.set_defaults(func=_cmd_hil)
    i = sub.add_parser(
        "identify",
        help="identify rho and the rotor time constant from logged runs "
        "(linear output-error least squares, cluster-robust error bars)",
    )
    i.add_argument(
        "logs", nargs="+", help="tlogs (HIGHRES_IMU + ACTUATOR_OUTPUT_STATUS) or CSV logs (t, cmd1..4, p, q, r)"
    )
    i.add_argument("--config", required=True, help="rig spec the logs were flown with")
    i.add_argument(
        "--start", default=None, help="spec whose [rho] is kept where the logs identify nothing (default: --config's)"
    )
    i.add_argument(
        "--partial",
        action="store_true",
        help="write the spec even if some parameters are not identified (kept at --start)",
    )
    i.add_argument("--fixed-tau", action="store_true", help="take the rotor time constant from --config, do not fit it")
    i.add_argument(
        "--validate",
        nargs="+",
        default=[],
        metavar="LOG",
        help="logs never fitted, only predicted by the result (the plan's validation flight)",
    )
    i.add_argument("-o", "--output", required=True, help="identified rig spec to write")
    i.add_argument("--plots", default=None, help="directory for measured-against-simulated plots per log")
    i.add_argument(
        "--max-log-bytes", type=int, default=None, metavar="N", help="refuse a tlog larger than this (default 1 GiB)"
    )
    i.set_defaults(func=_cmd_identify)
    pr = sub.add_parser("prove", help="prove the generated core free of run-time errors (Frama-C's EVA)")
    pr.add_argument("config", help="rig spec (TOML) with a [codegen] table")
    pr.add_argument("--numeric", choices=("fixed", "float"), default="fixed", help="arithmetic of the core")
    pr.add_argument("--controller", choices=("game", "lqr"), default="game", help="the gains the core is built with")
    pr.add_argument("--steps", type=int, default=2, help="steps from each start (default 2, which covers every run)")
    pr.add_argument("--list", action="store_true", help="print every alarm, the record's included")
    pr.set_defaults(func=_cmd_prove)
    register_campaign(sub)
