"""``torchplan paper``: the paper's experiment, figures and results table."""
from __future__ import annotations

import math
import os

from . import defaults
from .common import (CLIError, add_output_arguments, add_solver_arguments, check_output_dir, flag_message,
                     backend_of, log_compiling, progress_enabled)

__all__ = ["add_parser", "cmd_paper"]


def add_parser(sub) -> None:
    """Register ``torchplan paper``."""
    p = sub.add_parser("paper", help="regenerate the paper's ship experiment (figures + results table)",
                       description="Run the single-task and the task-priority algorithm on the paper's "
                                   "container-ship case (one batch) and write Figs 1-6, a convergence figure, "
                                   "results.json and results.md.")
    p.add_argument("--out", default=os.path.join("results", "paper"), help="output folder (created if missing)")
    p.add_argument("--extra-iterations", type=int, default=0,
                   help="keep iterating up to N more times after primary convergence (0: the paper's rule)")
    add_solver_arguments(p, modes=None, omega=True, step=False)
    add_output_arguments(p)
    p.set_defaults(func=cmd_paper)


def cmd_paper(args) -> int:
    PAPER = defaults.PAPER
    if args.omega is not None and not (math.isfinite(args.omega) and args.omega > 0):
        raise CLIError(f"--omega: must be a positive frequency in rad/s, got {args.omega}; e.g. {2 * math.pi / PAPER['T']:.6g}")
    if args.max_iter < 0 or args.extra_iterations < 0:
        raise CLIError("--max-iter/--extra-iterations: must be non-negative integers")
    if not (math.isfinite(args.dt) and 0 < args.dt <= PAPER["T"]):
        raise CLIError(f"--dt: must be a step in (0, {PAPER['T']:g}] s, got {args.dt}")
    if not (math.isfinite(args.tol) and args.tol > 0):
        raise CLIError(f"--tol: must be positive and finite, got {args.tol}")
    if args.device != "cpu":
        from .common import check_device

        check_device(args.device)
    check_output_dir("--out", args.out)  # before the solve, not after it

    import matplotlib

    matplotlib.use("Agg")
    import torch

    from ..ship.paper import SHORT, run_paper, write_outputs

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", torch.get_num_threads())))
    log_compiling(args)
    try:
        run = run_paper(args.variant, omega=args.omega, max_iter=args.max_iter,
                        extra_iterations=args.extra_iterations, tol=args.tol, jacobian=args.jacobian, dt=args.dt,
                        compile=args.compile, backend=backend_of(args), device=args.device,
                        progress=progress_enabled(args))
    except ValueError as exc:
        raise CLIError(flag_message(exc)) from None
    try:
        paths = write_outputs(run, args.out)
    except OSError as exc:
        raise CLIError(f"--out: writing into {args.out!r} failed ({exc.strerror or exc}); the solve took "
                       f"{run.wall_time:.0f} s, rerun with a writable --out") from None
    print(f"torchplan paper: variant {args.variant}, omega {run.config['omega']:.6g} rad/s, "
          f"RK4 dt = {args.dt:g} s, {run.wall_time:.1f} s")
    hdr = f"{'algorithm':<14} {'status':<10} {'iter':>5} {'||e1||':>10} {'thrust [N]':>12} {'max|delta|':>11} {'energy':>9} {'outside':>8}"
    print(hdr)
    print("-" * len(hdr))
    for r in run.rows("final"):
        print(f"{SHORT[r['algorithm']]:<14} {r['status']:<10} {r['iterations']:>5} {r['error_norm']:>10.3e} "
              f"{r['thrust']:>12.6g} {r['max_abs_rudder']:>11.4f} {r['energy']:>9.4f} "
              f"{100 * r['fraction_outside_bound']:>7.1f}%")
    print(f"wrote {len(paths)} files to {args.out}")
    return 0
