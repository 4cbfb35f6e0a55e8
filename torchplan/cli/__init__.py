"""The ``torchplan`` command: an explicit table of subcommands, one module each.

Exit codes (``docs/cli.md``): 0 success, 1 ``dataset --verify`` found a bad
shard, 2 bad input (one line on stderr, no traceback), 3 ``solve``: some
problem did not converge (its results are still printed), 130 interrupted.

Building the parser imports no torch (``--help``, ``--version`` and argument
errors answer at once); a command imports the library, and optional extras
such as casadi or ray, only when it runs, so a missing extra gives a one-line
error from its command instead of a missing subcommand.
"""
from __future__ import annotations

import argparse
import gc
import importlib
import sys

from .common import CLIError, Parser, configure_logging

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
    from .._version import __version__

    parser = Parser(prog="torchplan", description="Batched task-priority motion planning (endogenous configuration "
                                                  "space method).  Every command: see docs/cli.md.")
    parser.add_argument("--version", action="version", version=f"torchplan {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for module in COMMANDS.values():
        importlib.import_module(f"{__name__}.{module}").add_parser(sub)
    return parser


def _prog(args) -> str:
    sub = getattr(args, "warmstart_command", None)
    return f"torchplan {args.command}" + (f" {sub}" if sub else "")


def main(argv=None) -> int:
    """Run one command; returns its exit status (see the module docstring).

    argv: the arguments (``None``: ``sys.argv[1:]``, the process's own command line, as the console
    script and ``python -m torchplan`` call it).  With ``argv=None`` the process exits right after,
    so the objects alive at the end are moved to the collector's permanent generation
    (:func:`gc.freeze`): the interpreter's exit then does not traverse the ~10^5 objects of torch
    once more (about 0.5 s of CPU, as long as a short solve).  A call with an explicit ``argv``
    (tests, scripts) leaves the collector alone.
    """
    code = _run(argv)
    if argv is None:
        gc.freeze()
    return code


def _run(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = _prog(args)
    with configure_logging(args, prog):
        try:
            return int(args.func(args) or 0)
        except CLIError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr)
            return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
