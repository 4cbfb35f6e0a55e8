"""``torchplan solve``: ship problems from the command line or a JSONL file, solved as one batch."""
from __future__ import annotations

import json
import math
import sys
import time

from . import defaults
from .common import (CLIError, add_constraint_arguments, add_output_arguments, add_solver_arguments, compile_notice,
                     flag_message, logger, progress_enabled, solve_config_from_args)

__all__ = ["add_parser", "cmd_solve", "read_problems"]

#: per-problem JSON keys of the output taken from the results table, in order (``omega`` follows them)
ROW_KEYS = ("variant", "x0", "target", "T", "lam0", "lam", "saturation", "basis", "status", "iterations", "error_norm",
            "energy", "max_abs_rudder", "thrust", "fraction_outside_bound", "y_T", "backend", "evaluations", "method",
            "step_size", "discretisation_error")
#: keys of ROW_KEYS held as JSON text in the results table, decoded in the --json rows
_JSON_KEYS = ("saturation", "basis")

#: exit status when some problem did not converge (the results are still printed)
EXIT_NOT_CONVERGED = 3


def add_parser(sub) -> None:
    PAPER = defaults.PAPER
    p = sub.add_parser("solve", help="solve ship planning problems (defaults: the paper case)",
                       description="Solve container-ship problems by the task-priority method as one batch; "
                                   "defaults reproduce the paper's experiment.  Exit status: 0 when every "
                                   "problem converged, 3 when some did not (the table or JSON is still printed), "
                                   "2 on bad input.")
    g = p.add_argument_group("problem")
    g.add_argument("--x0", type=float, nargs=6, metavar=("n", "e", "phi", "u", "v", "r"), default=list(PAPER["x0"]),
                   help="start state [m, m, rad, m/s, m/s, rad/s]")
    g.add_argument("--target", type=float, nargs=3, metavar=("n", "e", "phi"), default=list(PAPER["target"]),
                   help="end point [m, m, rad]")
    g.add_argument("--T", type=float, default=PAPER["T"], help="horizon [s]")
    g.add_argument("--lam0", type=float, nargs=5, metavar="L", default=list(PAPER["lam0"]),
                   help="initial guess (thrust [N], rudder coefficients [rad])")
    g.add_argument("--problems", metavar="FILE.jsonl",
                   help="one JSON object per line with any of x0, target, T, lam0 (the flags fill in the rest)")
    add_solver_arguments(p, gains=True, omega=True)
    add_constraint_arguments(p)
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (results with x0, target and the omega used; config) instead of a table")
    p.add_argument("--plot", metavar="DIR", help="also write result.json and the route/state/rudder/convergence figures to DIR")
    add_output_arguments(p)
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


#: per-sample entries of ``PlanResult.info`` that a JSON row carries (where the solve produced them): the
#: half-step estimate of the continuous end point's error, and the priority rule's / refinement's
#: stationarity measure and held coefficients' movement
INFO_KEYS = ("discretisation_error", "stationarity", "freed", "held_drift", "fallbacks")


def _per_sample_info(solution) -> dict:
    """``{(problem_id, mode): {key: value}}`` of :data:`INFO_KEYS` (NaN as ``None``)."""
    import math

    out = {}
    for g in solution.groups:
        keys = [k for k in INFO_KEYS if k in g.result.info]
        for m, mode in enumerate(g.modes):
            for j, pid in enumerate(g.problem_ids):
                k = m * len(g.problem_ids) + j
                row = {}
                for key in keys:
                    v = g.result.info[key][k].tolist()
                    row[key] = None if isinstance(v, float) and math.isnan(v) else v
                out[(int(pid), mode)] = row
    return out


def cmd_solve(args) -> int:
    flags = dict(x0=args.x0, target=args.target, T=args.T, lam0=args.lam0)
    problems = read_problems(args.problems, flags) if args.problems else [flags]
    config = solve_config_from_args(args)
    from ..ship.batch import ProblemSet, solve_batch

    try:
        problem_set = ProblemSet.from_rows(problems)
        t0 = time.perf_counter()
        solution = solve_batch(problem_set, config, progress=progress_enabled(args), callback=compile_notice(config),
                               history=bool(args.plot))
        wall = time.perf_counter() - t0
    except ValueError as exc:
        raise CLIError(flag_message(exc)) from None
    table = solution.columns  # plain lists: no pyarrow (nor pandas) to import
    logger.debug(f"{config}; {len(solution.groups)} planner batch(es), {wall:.2f} s")
    omega_of_T = {g.T: g.problem.basis.omega for g in solution.groups}  # the frequency each batch used
    rows = [dict({k: (json.loads(table[k][i]) if k in _JSON_KEYS and table[k][i] is not None else table[k][i])
                  for k in ROW_KEYS}, omega=omega_of_T[table["T"][i]], wall_time=table["batch_wall_time"][i])
            for i in range(len(problems))]
    per_sample = _per_sample_info(solution)
    for i, r in enumerate(rows):
        r.update(per_sample.get((table["problem_id"][i], table["mode"][i]), {}))
    omegas = list(dict.fromkeys(r["omega"] for r in rows))
    step, thrust_range = config.step, config.thrust_range
    config = dict(variant=args.variant, mode=args.mode, gains=args.gains,
                  omega=omegas[0] if len(omegas) == 1 else omegas, tol=args.tol,
                  max_iter=args.max_iter, dt=args.dt, integrator=args.integrator, jacobian=args.jacobian, device=args.device, compile=args.compile,
                  problems=args.problems, n_problems=len(rows), wall_time=wall,
                  backend="+".join(dict.fromkeys(table["backend"])), harmonics=args.harmonics,
                  step=step, refine=args.refine, rudder_bound=args.rudder_bound,
                  thrust_range=None if thrust_range is None else list(thrust_range), bound_method=args.bound_method,
                  obstacles=args.obstacle or [], clearance=args.clearance)
    if args.plot:
        from .plot import write_solution

        write_solution(solution, args.plot)
    failed = [i for i, r in enumerate(rows) if r["status"] != "converged"]
    code = EXIT_NOT_CONVERGED if failed else 0
    if failed:
        logger.warning(f"{len(failed)} of {len(rows)} problem(s) did not converge (#{', #'.join(map(str, failed[:10]))}"
                       f"{', ...' if len(failed) > 10 else ''}); exit status {code}")
    if args.json:
        json.dump({"results": rows, "config": config}, sys.stdout)
        sys.stdout.write("\n")
        return code
    limits = "".join([f", |delta| <= {args.rudder_bound:g} rad" if args.rudder_bound is not None else "",
                      f", thrust in [{thrust_range[0]:g}, {thrust_range[1]:g}] N" if thrust_range is not None else "",
                      f", {len(args.obstacle)} obstacle(s)" if args.obstacle else ""])
    print(f"torchplan solve: {len(rows)} problem(s), variant {args.variant}, mode {args.mode}, step {step}{limits}, "
          f"{_integration(table)} ({config['backend']}), {wall:.1f} s")
    hdr = f"{'#':>3} {'status':<10} {'iter':>5} {'||e1||':>10} {'thrust [N]':>12} {'max|delta|':>11} {'energy':>9}  lam"
    print(hdr)
    print("-" * len(hdr))
    for i, r in enumerate(rows):
        lam = " ".join(f"{v:.6g}" for v in r["lam"])
        print(f"{i:>3} {r['status']:<10} {r['iterations']:>5} {r['error_norm']:>10.3e} {r['thrust']:>12.6g} "
              f"{r['max_abs_rudder']:>11.4f} {r['energy']:>9.4f}  [{lam}]")
    return code


def _integration(table) -> str:
    """``"dop853, dt = 15 s"`` (the steps the plans were solved at: one, or their range)."""
    methods = "+".join(dict.fromkeys(table["method"]))
    steps = sorted({round(v, 9) for v in table["step_size"] if v is not None})
    if not steps:
        return methods
    dt = f"{steps[0]:g} s" if len(steps) == 1 else f"{steps[0]:g} .. {steps[-1]:g} s"
    return f"{methods}, dt = {dt}"
