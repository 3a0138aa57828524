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

    paths = generate(args.config, args.out, numeric=args.numeric, prefix=args.prefix)
    for p in paths:
        print(p)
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
    g.set_defaults(func=_cmd_generate)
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


if __name__ == "__main__":
    sys.exit(main())
