"""Command-line interface: ``torchplan solve`` (more commands register here).

Exit codes: 0 success, 2 bad input (one-line message, no traceback).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

__all__ = ["main", "build_parser", "CLIError"]


class CLIError(Exception):
    """Bad input detected by a command: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


# ----------------------------------------------------------------------------- solve
def add_solve_parser(sub) -> None:
    from .problems import PAPER

    p = sub.add_parser("solve", help="solve ship planning problems (defaults: the paper case)",
                       description="Solve container-ship problems by the task-priority method; "
                                   "defaults reproduce the paper's experiment.")
    p.add_argument("--variant", choices=["paper", "son-nomoto"], default="paper")
    p.add_argument("--mode", choices=["single", "priority"], default="priority",
                   help="single: end-point task alone; priority: end point > rudder energy")
    p.add_argument("--x0", type=float, nargs=6, metavar=("n", "e", "phi", "u", "v", "r"), default=list(PAPER["x0"]))
    p.add_argument("--target", type=float, nargs=3, metavar=("n", "e", "phi"), default=list(PAPER["target"]))
    p.add_argument("--T", type=float, default=PAPER["T"], help="horizon [s] (default 1500)")
    p.add_argument("--lam0", type=float, nargs=5, metavar="L", default=list(PAPER["lam0"]))
    p.add_argument("--gains", type=float, nargs=2, metavar=("g1", "g2"), default=list(PAPER["gains"]))
    p.add_argument("--omega", type=float, default=None, help="basis frequency [rad/s] (default 2*pi/T)")
    p.add_argument("--tol", type=float, default=1e-6)
    p.add_argument("--max-iter", type=int, default=1000)
    p.add_argument("--dt", type=float, default=2.0, help="RK4 step [s]")
    p.add_argument("--jacobian", choices=["autograd", "variational"], default="variational")
    p.add_argument("--device", default="cpu")
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True,
                   help="torch.compile the fused RK4 step (default; the first call compiles for ~10-30 s, then "
                        "~10x faster than eager; falls back to eager with a warning where compiling fails); "
                        "--no-compile: torchdiffeq's rk4, eager")
    p.add_argument("--problems", metavar="FILE.jsonl", help="one JSON object per line with any of x0, target, T, lam0")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.set_defaults(func=cmd_solve)


_KEYS = {"x0": 6, "target": 3, "lam0": 5, "T": None}


def read_problems(path: str, defaults: dict) -> list[dict]:
    """Parse a JSONL problem file; every bad line is reported before anything is solved."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError as exc:
        raise CLIError(f"--problems: cannot read {path!r}: {exc.strerror}") from None
    problems, errors = [], []
    for no, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
            if not isinstance(obj, dict):
                raise ValueError("expected a JSON object")
            unknown = set(obj) - set(_KEYS)
            if unknown:
                raise ValueError(f"unknown keys {sorted(unknown)} (allowed: {sorted(_KEYS)})")
            prob = dict(defaults)
            for key, width in _KEYS.items():
                if key not in obj:
                    continue
                val = obj[key]
                if width is None:
                    if isinstance(val, bool) or not isinstance(val, (int, float)) or not (math.isfinite(val) and val > 0):
                        raise ValueError(f"{key} must be a positive number")
                    prob[key] = float(val)
                else:
                    if (not isinstance(val, list) or len(val) != width
                            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in val)):
                        raise ValueError(f"{key} must be a list of {width} finite numbers")
                    prob[key] = [float(v) for v in val]
            problems.append(prob)
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            errors.append(f"line {no}: {exc}")
    if errors:
        more = f" (+{len(errors) - 3} more)" if len(errors) > 3 else ""
        raise CLIError(f"--problems {path}: " + "; ".join(errors[:3]) + more)
    if not problems:
        raise CLIError(f"--problems {path}: no problems in the file")
    return problems


def solve_problems(problems: list[dict], *, variant: str, mode: str, gains, omega, settings, device: str,
                   progress: bool = False) -> list[dict]:
    """Solve problem dicts (keys x0, target, T, lam0) grouped by ``T``; rows in input order."""
    import torch

    from .problems import ShipProblem

    rows: list[dict | None] = [None] * len(problems)
    groups: dict[float, list[int]] = {}
    for i, pr in enumerate(problems):
        groups.setdefault(pr["T"], []).append(i)
    for T, idx in groups.items():
        def stack(key):
            return torch.tensor([problems[i][key] for i in idx], dtype=torch.float64, device=device)

        prob = ShipProblem(variant=variant, T=T, x0=stack("x0"), target=stack("target"), lam0=stack("lam0"),
                           gains=tuple(gains), omega=omega, settings=settings)
        res = prob.solve(mode, progress=progress)
        met = prob.metrics(res.lam)
        labels = res.status_labels()
        for k, i in enumerate(idx):
            rows[i] = {
                "lam": res.lam[k].tolist(),
                "status": labels[k],
                "iterations": int(res.iterations[k]),
                "error_norm": float(res.error_norm[k]),
                "energy": float(met.energy[k]),
                "max_abs_rudder": float(met.max_abs_rudder[k]),
                "thrust": float(met.thrust[k]),
                "fraction_outside_bound": float(met.fraction_outside[k]),
                "y_T": res.y_T[k].tolist(),
                "T": T,
                "wall_time": res.wall_time,
            }
    return rows


def cmd_solve(args) -> int:
    import torch

    from .planner import PlannerSettings
    from .rollout import Integrator

    try:
        torch.empty(0, device=args.device)
    except (RuntimeError, ValueError) as exc:
        raise CLIError(f"--device: {args.device!r} is not available ({str(exc).splitlines()[0]})") from None
    defaults = dict(x0=args.x0, target=args.target, T=args.T, lam0=args.lam0)
    problems = read_problems(args.problems, defaults) if args.problems else [defaults]
    try:
        settings = PlannerSettings(tol=args.tol, max_iter=args.max_iter, jacobian=args.jacobian,
                                   integrator=Integrator(step_size=args.dt, compile=args.compile))
        t0 = time.perf_counter()
        rows = solve_problems(problems, variant=args.variant, mode=args.mode, gains=args.gains, omega=args.omega,
                              settings=settings, device=args.device, progress=args.progress)
        wall = time.perf_counter() - t0
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None
    config = dict(variant=args.variant, mode=args.mode, gains=args.gains, omega=args.omega, tol=args.tol,
                  max_iter=args.max_iter, dt=args.dt, jacobian=args.jacobian, device=args.device, compile=args.compile,
                  problems=args.problems, n_problems=len(rows), wall_time=wall)
    if args.json:
        json.dump({"results": rows, "config": config}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"torchplan solve: {len(rows)} problem(s), variant {args.variant}, mode {args.mode}, "
          f"RK4 dt = {args.dt:g} s, {wall:.1f} s")
    hdr = f"{'#':>3} {'status':<10} {'iter':>5} {'||e1||':>10} {'thrust [N]':>12} {'max|delta|':>11} {'energy':>9}  lam"
    print(hdr)
    print("-" * len(hdr))
    for i, r in enumerate(rows):
        lam = " ".join(f"{v:.6g}" for v in r["lam"])
        print(f"{i:>3} {r['status']:<10} {r['iterations']:>5} {r['error_norm']:>10.3e} {r['thrust']:>12.6g} "
              f"{r['max_abs_rudder']:>11.4f} {r['energy']:>9.4f}  [{lam}]")
    return 0


# ----------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="torchplan", description="Batched task-priority motion planning (endogenous configuration space method).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    add_solve_parser(sub)
    # Further commands register here (paper, bench, montecarlo, dataset, warmstart).
    for mod_name in ("torchplan.paper", "torchplan.bench", "torchplan.montecarlo", "torchplan.dataset", "torchplan.warmstart"):
        try:
            mod = __import__(mod_name, fromlist=["add_parser"])
        except ImportError:
            continue
        if hasattr(mod, "add_parser"):
            mod.add_parser(sub)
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
