"""``torchplan plot``: the route, state and rudder figures of a saved plan (``PlanResult.save``)."""
from __future__ import annotations

import os
import sys

from .common import CLIError, add_output_arguments

__all__ = ["add_parser", "cmd_plot", "write_solution"]


def add_parser(sub) -> None:
    """Register ``torchplan plot``."""
    p = sub.add_parser("plot", help="draw the figures of a saved plan (RESULT.json)",
                       description="Draw route.png, states.png, rudder.png (and convergence.png when the plan kept "
                                   "its history) of a container-ship plan saved by PlanResult.save or by "
                                   "`torchplan solve --plot DIR`.")
    p.add_argument("result", metavar="RESULT.json", help="a file written by PlanResult.save")
    p.add_argument("--out", default=".", help="output folder (default: the current folder)")
    p.add_argument("--samples", type=int, nargs="+", metavar="B", default=None,
                   help="sample indices to overlay (default: the first 8)")
    p.add_argument("--prefix", default="", help="prefix of the file names (default: none)")
    add_output_arguments(p, bar=False)
    p.set_defaults(func=cmd_plot)


def _use_agg():
    import matplotlib

    matplotlib.use("Agg")


def cmd_plot(args) -> int:
    _use_agg()
    from ..result import PlanResult
    from ..ship.plotting import write_result_figures

    try:
        result = PlanResult.load(args.result)
    except OSError as exc:
        raise CLIError(f"RESULT: cannot read {args.result!r}: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise CLIError(f"RESULT: {args.result!r} is not a saved plan ({str(exc).splitlines()[0]})") from None
    try:
        paths = write_result_figures(result, args.out, samples=args.samples, prefix=args.prefix)
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None
    except OSError as exc:
        raise CLIError(f"--out: cannot write to {args.out!r}: {exc.strerror or exc}") from None
    print(f"torchplan plot: {len(result)} sample(s), wrote {len(paths)} files to {args.out}")
    return 0


def write_solution(solution, out: str) -> list[str]:
    """``solve --plot DIR``: per planner batch (one per horizon ``T``) ``result.json`` and its figures.

    One batch: ``DIR/result.json``, ``DIR/route.png``, ...; several: the
    same names prefixed ``T<T>_``.  Samples are labelled ``#<problem> <mode>``.
    """
    _use_agg()
    from ..ship.plotting import write_result_figures

    paths = []
    for g in solution.groups:
        prefix = "" if len(solution.groups) == 1 else f"T{g.T:g}_"
        n = len(g.problem_ids)
        labels = [f"#{int(pid)} {mode}" for mode in g.modes for pid in g.problem_ids]
        path = os.path.join(out, prefix + "result.json")
        g.result.save(path)
        paths.append(path)
        samples = list(range(min(len(labels), 8)))
        paths += write_result_figures(g.result, out, samples=samples, labels=labels[: len(samples)], prefix=prefix,
                                      title=f"T = {g.T:g} s, {n} problem(s) x {len(g.modes)} mode(s)")
    print(f"torchplan solve: wrote {len(paths)} files to {out} (redraw with `torchplan plot`)", file=sys.stderr)
    return paths
