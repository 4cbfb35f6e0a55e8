"""The ``torchplan`` command: an explicit table of subcommands, one module each.

Exit codes: 0 success, 2 bad input (one-line message, no traceback), 130
interrupted.  Command modules are imported when the parser is built; they
import the library (and optional extras such as casadi or ray) only when the
command runs, so a missing extra gives a one-line error from its command
instead of a missing subcommand.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .common import CLIError, Parser

__all__ = ["main", "build_parser", "CLIError", "COMMANDS"]

#: subcommand -> module of :mod:`torchplan.cli` with ``add_parser(sub)``
COMMANDS = {
    "solve": "solve",
    "paper": "paper",
    "bench": "bench",
    "montecarlo": "montecarlo",
    "dataset": "dataset",
    "warmstart": "warmstart",
    "plot": "plot",
}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="torchplan", description="Batched task-priority motion planning (endogenous configuration space method).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for module in COMMANDS.values():
        importlib.import_module(f"{__name__}.{module}").add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CLIError as exc:
        print(f"torchplan {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"torchplan {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
