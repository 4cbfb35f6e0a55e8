"""What every command shares: the error type, the parser class and the flag groups.

The solver flags are built from :class:`~torchplan.ship.batch.SolveConfig`
(one name, default and check for every command); a command picks its own
defaults where they differ (``solve`` and ``paper`` compile by default).
"""
from __future__ import annotations

import argparse
import math

__all__ = ["CLIError", "Parser", "check_device", "add_solver_arguments", "solve_config_from_args",
           "add_problem_arguments", "configs_from_args", "add_executor_arguments"]


class CLIError(Exception):
    """Bad input detected by a command: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


def check_device(device: str) -> None:
    """``CLIError`` unless torch can allocate on ``device``."""
    import torch

    try:
        torch.empty(0, device=device)
    except (RuntimeError, ValueError, AssertionError) as exc:
        raise CLIError(f"--device: {device!r} is not available ({str(exc).splitlines()[0]}); use --device cpu") from None


def add_solver_arguments(p, *, modes=("single", "priority"), mode_default="priority", max_iter: int = 1000,
                         compile: bool = True, gains: bool = False, omega: bool = False) -> None:
    """The solver flag group (names and defaults of :class:`~torchplan.ship.batch.SolveConfig`)."""
    from ..ship.problem import PAPER

    g = p.add_argument_group("solver")
    g.add_argument("--variant", choices=["paper", "son-nomoto"], default="paper",
                   help="ship model: the paper's printed sign (s = +1) or Fossen's (s = -1)")
    if modes:
        g.add_argument("--mode", choices=list(modes), default=mode_default,
                       help="single: end-point task alone; priority: end point > rudder energy"
                            + ("; both: each problem in both modes" if "both" in modes else ""))
    if gains:
        g.add_argument("--gains", type=float, nargs=2, metavar=("g1", "g2"), default=list(PAPER["gains"]),
                       help="task gains (gamma_1, gamma_2); single mode uses (gamma_1, 0)")
    if omega:
        g.add_argument("--omega", type=float, default=None, help="basis frequency [rad/s] (default 2*pi/T)")
    g.add_argument("--max-iter", type=int, default=max_iter, help=f"iteration budget (default {max_iter})")
    g.add_argument("--step", choices=["fixed", "adaptive"], default="fixed",
                   help="fixed: the paper's fixed-gain update; adaptive: restricted-step Gauss-Newton step on the end "
                        "point, secondary part shrunk first (default fixed)")
    g.add_argument("--tol", type=float, default=1e-6, help="primary tolerance on ||e1|| (default 1e-6)")
    g.add_argument("--dt", type=float, default=2.0, help="RK4 step [s] (default 2)")
    g.add_argument("--jacobian", choices=["variational", "autograd"], default="variational",
                   help="end-point Jacobian: variational equations or reverse-mode autograd")
    g.add_argument("--device", default="cpu", help="torch device (default cpu)")
    g.add_argument("--compile", action=argparse.BooleanOptionalAction, default=compile,
                   help="torch.compile the fused RK4 step (the first call compiles for ~10-30 s, then ~10x faster "
                        "than eager; falls back to eager with a warning where compiling fails); "
                        f"--no-compile: torchdiffeq's rk4, eager (default: {'compile' if compile else 'no-compile'})")


def solve_config_from_args(args, *, modes=None):
    """The :class:`~torchplan.ship.batch.SolveConfig` of parsed solver flags (``CLIError`` on bad input)."""
    from ..ship.batch import SolveConfig

    if args.device != "cpu":
        check_device(args.device)
    if modes is None:
        mode = getattr(args, "mode", "priority")
        modes = ("single", "priority") if mode == "both" else (mode,)
    try:
        return SolveConfig(variant=args.variant, modes=tuple(modes), gains=getattr(args, "gains", None),
                           omega=getattr(args, "omega", None), max_iter=args.max_iter, dt=args.dt, tol=args.tol,
                           jacobian=args.jacobian, compile=args.compile, device=args.device,
                           extra_iterations=getattr(args, "extra_iterations", 0), step=getattr(args, "step", "fixed"))
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None


def add_problem_arguments(p) -> None:
    """Sampler and solver options shared by ``montecarlo``, ``dataset`` and ``warmstart eval``."""
    from ..studies.sampling import SamplerConfig

    s = SamplerConfig()
    g = p.add_argument_group("problem distribution")
    g.add_argument("--r-min", type=float, default=s.r_min, help="annulus inner radius [m] (default %(default)s)")
    g.add_argument("--r-max", type=float, default=s.r_max, help="annulus outer radius [m] (default %(default)s)")
    g.add_argument("--box-n", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="target n offset range [m] (default [-r_max, r_max])")
    g.add_argument("--box-e", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="target e offset range [m] (default [-r_max, r_max])")
    g.add_argument("--heading", type=float, nargs=2, default=list(s.heading), metavar=("LO", "HI"),
                   help="target heading range [rad] (default [-pi, pi))")
    g.add_argument("--T", type=float, nargs="+", default=None, metavar="T",
                   help="horizon [s]: one value, or LO HI STEP for a grid (default 1500)")
    g.add_argument("--lam0-spread", type=float, nargs=5, default=list(s.lam0_spread), metavar="W",
                   help="half-widths of the uniform lam0 perturbation around the paper's lam0 (default 0)")
    add_solver_arguments(p, modes=("single", "priority", "both"), mode_default="both", max_iter=300, compile=False)


def configs_from_args(args):
    """``(SamplerConfig, SolveConfig)`` of the problem and solver flags (``CLIError`` on bad input)."""
    from ..studies.sampling import SamplerConfig

    if args.T is None:
        T_range, T_step = (1500.0, 1500.0), 0.0
    elif len(args.T) == 1:
        T_range, T_step = (args.T[0], args.T[0]), 0.0
    elif len(args.T) == 3:
        T_range, T_step = (args.T[0], args.T[1]), args.T[2]
    else:
        raise CLIError(f"--T: give one horizon or LO HI STEP, got {len(args.T)} numbers")
    box = [-args.r_max, args.r_max] if math.isfinite(args.r_max) else None
    box_n = args.box_n or box
    box_e = args.box_e or box
    if box_n is None or box_e is None:
        raise CLIError("--box-n/--box-e: required when --r-max is infinite")
    solver = solve_config_from_args(args)
    try:
        sampler = SamplerConfig(box_n=tuple(box_n), box_e=tuple(box_e), r_min=args.r_min, r_max=args.r_max,
                                heading=tuple(args.heading), T_range=T_range, T_step=T_step,
                                lam0_spread=tuple(args.lam0_spread))
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    return sampler, solver


def add_executor_arguments(p) -> None:
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: shards in this process; ray: one Ray task per shard (needs the 'dist' extra)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (e.g. ray://head:10001 or auto); default: start a local Ray (num_cpus=2)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per shard (default 1)")
