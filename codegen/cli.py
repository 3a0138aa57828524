"""The ``lqigdg`` command line.

Each package registers its own subcommands through the ``lqigdg.commands`` entry-point group
(``codegen``: design, generate; ``groundstation``: gcs; ``hil``: sitl, hil, identify), so no
module of codegen imports a package above it.
"""

import argparse
import json
import os
import sys
import time
from importlib.metadata import entry_points

from .errors import FirmwareLostError, InfeasibleDesignError, LqigdgError, PredictedFailureError

# Every matrix of the design is a few states wide: OpenBLAS's threads cost more than they give
# there (a 3-state discrete Riccati solve takes 0.6 ms on one thread, 1 to 2.5 ms on two).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = [
    "EXIT_FAILED",
    "EXIT_FIRMWARE",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_USAGE",
    "ProgressBar",
    "build_parser",
    "main",
]

EXIT_OK = 0
EXIT_FAILED = 1  #: a flight scenario failed its pass criteria, or the link was lost (sitl, hil, gcs --no-web)
EXIT_USAGE = 2  #: a usage or input error, an infeasible design: one line on stderr names it
EXIT_FIRMWARE = 3  #: the firmware under test died or stopped answering during a flight
EXIT_INTERRUPTED = 130  #: Ctrl-C
COMMAND_GROUP = "lqigdg.commands"

EPILOG = f"""exit status:
  {EXIT_OK}    success
  {EXIT_FAILED}    a flight scenario failed its pass criteria, or the link to the vehicle was lost, or
       (gcs --no-web) the vehicle failed safe, disarmed itself or refused the profile's set-points
  {EXIT_USAGE}    a usage or input error, or an infeasible design (one line on stderr names it)
  {EXIT_FIRMWARE}    the firmware under test died or stopped answering during a flight
  {EXIT_INTERRUPTED}  interrupted (Ctrl-C)"""


class ProgressBar:
    """Progress on ``stream``: a bar redrawn in place on a terminal; elsewhere (CI logs, pipes)
    only the line that :meth:`done` prints."""

    def __init__(self, stream, label, width=30, every=0.5):
        self.stream, self.label, self.width, self.every = stream, label, width, every
        self.tty = stream.isatty()
        self.next = 0.0

    def update(self, frac):
        now = time.monotonic()
        if not self.tty or now < self.next:
            return
        self.next = now + self.every
        n = round(self.width * frac)
        print(
            f"\r  {self.label} [{'#' * n}{'.' * (self.width - n)}] {100 * frac:5.1f}%",
            end="",
            file=self.stream,
            flush=True,
        )

    def done(self, text):
        """End the bar with one line: ``label text``."""
        line = f"  {self.label} {text}"
        print(("\r" + line.ljust(self.width + 20)) if self.tty else line, file=self.stream, flush=True)


def _cmd_design(args):
    from .design import design
    from .design.predict import report_shortfalls, shortfalls
    from .design.report import design_json, design_text
    from .spec import load_spec

    d = design(load_spec(args.config))
    found = shortfalls(d) if d.feasible else []
    if args.json:
        obj = design_json(d, continuous=args.continuous)
        obj["shortfalls"] = [vars(s) for s in found]
        print(json.dumps(obj, indent=2, sort_keys=True))
    else:
        print(design_text(d, continuous=args.continuous))
    d.require_feasible()
    report_shortfalls(found, _warn, args.strict)
    return EXIT_OK


def _warn(text):
    print(f"lqigdg: {text}", file=sys.stderr)


def _cmd_generate(args):
    from .generate import generate

    paths = generate(
        args.config,
        args.out,
        numeric=args.numeric,
        prefix=args.prefix,
        controller=args.controller,
        warn=_warn,
        strict=args.strict,
    )
    for p in paths:
        print(p)
    return EXIT_OK


def register(sub):
    """Add ``design`` and ``generate`` to the ``lqigdg`` subcommands."""
    d = sub.add_parser("design", help="design and verify the game gains of a rig spec")
    d.add_argument("config", help="rig spec (TOML)")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    d.add_argument("--continuous", action="store_true", help="report the continuous-time game")
    d.add_argument(
        "--strict",
        action="store_true",
        help="exit 2 when the loop that flies is predicted to miss a scenario's criterion",
    )
    d.set_defaults(func=_cmd_design)
    g = sub.add_parser("generate", help="generate the flight controller's C core")
    g.add_argument("config", help="rig spec (TOML) with a [codegen] table")
    g.add_argument("-o", "--out", required=True, help="output directory (core/ is written below it)")
    g.add_argument("--numeric", choices=("fixed", "float"), default="fixed", help="arithmetic of the core")
    g.add_argument("--prefix", default=None, help="C symbol prefix (default: [codegen].prefix)")
    g.add_argument(
        "--controller",
        choices=("game", "lqr"),
        default="game",
        help="the game gains (default) or the LQR baseline with the same Q and R",
    )
    g.add_argument(
        "--strict",
        action="store_true",
        help="write nothing, exit 2, when the loop that flies may miss a scenario's criterion",
    )
    g.set_defaults(func=_cmd_generate)


def build_parser():
    """The parser with every installed package's subcommands (entry-point group ``lqigdg.commands``)."""
    p = argparse.ArgumentParser(
        prog="lqigdg",
        description="LQ integral differential-game attitude control of a "
        "3-DoF quadrotor rig: design, fixed-point C, SITL/HIL, ground station.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    register(sub)
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        if ep.name != "codegen":
            ep.load()(sub)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except FirmwareLostError as e:
        print(f"lqigdg: firmware lost: {e}", file=sys.stderr)
        return EXIT_FIRMWARE
    except InfeasibleDesignError as e:
        print(f"lqigdg: infeasible design: {e}", file=sys.stderr)
        return EXIT_USAGE
    except PredictedFailureError as e:
        print(f"lqigdg: predicted to fail: {e}", file=sys.stderr)
        return EXIT_USAGE
    except LqigdgError as e:
        print(f"lqigdg: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("lqigdg: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `lqigdg … | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the interpreter's final flush goes nowhere
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
