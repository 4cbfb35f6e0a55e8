"""What every command shares: the error type, the parser class, output conventions and the flag groups.

The solver flags carry the names and checks of
:class:`~torchplan.ship.batch.SolveConfig` (one name, default and check for
every command); a command picks its own defaults where they differ
(``solve`` and ``paper`` compile by default).  Nothing here imports torch at
module level: ``--help`` and argument errors answer without it.

Output conventions (``docs/cli.md``): results on stdout; messages on stderr
through :mod:`logging` (logger ``torchplan``; ``-q`` warnings only, ``-v``
debug); a progress bar on stderr when it is a terminal
(``--progress/--no-progress`` force it on or off).
"""
from __future__ import annotations

import argparse
import contextlib
import difflib
import logging
import math
import re
import sys

from .. import defaults as planner_defaults
from . import defaults
from .checks import CLIError, check_output_dir, check_output_file, flag_message  # noqa: F401 (re-exported)

__all__ = ["CLIError", "Parser", "HelpFormatter", "check_device", "add_output_arguments", "progress_enabled",
           "configure_logging", "logger", "check_output_dir", "check_output_file", "flag_message",
           "add_solver_arguments", "add_constraint_arguments", "solve_config_from_args", "add_problem_arguments",
           "configs_from_args",
           "add_executor_arguments"]

#: messages of every command (handler and level set by :func:`configure_logging`)
logger = logging.getLogger("torchplan.cli")


def _format_default(value) -> str:
    if isinstance(value, (list, tuple)):
        return " ".join(_format_default(v) for v in value)
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


class HelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: ...)`` to every option whose default means something.

    Left out: options without a default (``None``), switches (``store_true``)
    and help texts that already state their default.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if (not action.option_strings or d is None or d is argparse.SUPPRESS or "default" in text
                or isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))):
            return text
        if isinstance(action, argparse.BooleanOptionalAction):
            shown = action.option_strings[0] if d else action.option_strings[1]
        else:
            shown = _format_default(d)
        return f"{text} (default: {shown.replace('%', '%%')})".lstrip()


class Parser(argparse.ArgumentParser):
    """Errors: one line ``PROG: error: ...`` (the subcommand's prog), exit 2, with a "did you mean"."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def parse_known_args(self, args=None, namespace=None):
        self._argv = list(sys.argv[1:] if args is None else args)  # for suggestions in error()
        return super().parse_known_args(args, namespace)

    def parse_args(self, args=None, namespace=None):
        ns, extras = self.parse_known_args(args, namespace)
        if extras:  # report from the innermost subcommand, which knows the options
            self._selected(ns).error(f"unrecognized arguments: {' '.join(extras)}")
        return ns

    def _selected(self, ns) -> "Parser":
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                chosen = action.choices.get(getattr(ns, action.dest, None))
                if isinstance(chosen, Parser):
                    return chosen._selected(ns)
        return self

    def suggestion(self, message: str) -> str:
        """``"; did you mean X?"`` for a mistyped option or choice in ``message`` ("" if none is close)."""
        options = [o for o in self._option_string_actions if o.startswith("--")]
        m = re.match(r"unrecognized arguments: (\S+)", message)
        if m and m.group(1).startswith("--"):
            word = m.group(1).split("=", 1)[0]
        elif m := re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message):
            word, options = m.group(1), re.findall(r"'([^']*)'", m.group(2))
        else:  # e.g. a required option missing because it was mistyped: look for an unknown one
            unknown = [w for w in (a.split("=", 1)[0] for a in getattr(self, "_argv", []) if a.startswith("--"))
                       if not any(o.startswith(w) for o in options)]
            m = re.match(r"the following arguments are required: (.*)$", message)
            missing = [o for o in m.group(1).split(", ") if o.startswith("--")] if m else []
            for word in unknown:
                close = (difflib.get_close_matches(word, missing, n=1, cutoff=0.6)
                         or difflib.get_close_matches(word, options, n=1, cutoff=0.6))
                if close:
                    return f"; unrecognized {word}: did you mean {close[0]}?"
            return ""
        close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
        return f"; did you mean {close[0]}?" if close else ""

    def error(self, message):  # one line, exit 2 (argparse prints the usage too)
        self.exit(2, f"{self.prog}: error: {message}{self.suggestion(message)}\n")


# ----------------------------------------------------------------------------- output conventions
def add_output_arguments(p, *, bar: bool = True) -> None:
    """``--progress/--no-progress``, ``-q/--quiet`` and ``-v/--verbose`` (every command; ``bar=False``:
    the command has no bar and takes ``--progress`` for uniformity only)."""
    g = p.add_argument_group("output")
    g.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: on when stderr is a terminal and not --quiet)" if bar else
                   "accepted by every command; this one shows no bar (it prints a line per step instead)")
    g.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors on stderr, no progress bar")
    g.add_argument("-v", "--verbose", action="store_true", help="debug messages on stderr")


def progress_enabled(args, stream=None) -> bool:
    """The progress switch of ``args``: ``--progress``/``--no-progress``, else on for a terminal unless ``-q``."""
    if getattr(args, "progress", None) is not None:
        return bool(args.progress)
    stream = sys.stderr if stream is None else stream
    return not getattr(args, "quiet", False) and bool(getattr(stream, "isatty", lambda: False)())


@contextlib.contextmanager
def configure_logging(args, prog: str):
    """Send the ``torchplan`` loggers to stderr as ``PROG: message`` while a command runs."""
    root = logging.getLogger("torchplan")
    level = logging.DEBUG if getattr(args, "verbose", False) else (
        logging.WARNING if getattr(args, "quiet", False) else logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{prog}: %(message)s"))
    saved = root.level, root.propagate
    root.addHandler(handler)
    root.setLevel(level)
    root.propagate = False
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(saved[0])
        root.propagate = saved[1]


# ----------------------------------------------------------------------------- solver and problem flags
def check_device(device: str) -> None:
    """``CLIError`` unless torch can allocate on ``device``."""
    import torch

    try:
        torch.empty(0, device=device)
    except (RuntimeError, ValueError, AssertionError) as exc:
        raise CLIError(f"--device: {device!r} is not available ({str(exc).splitlines()[0]}); use --device cpu") from None


def add_solver_arguments(p, *, modes=("single", "priority"), mode_default="priority", compile: bool = True,
                         gains: bool = False, omega: bool = False, step: bool = True) -> None:
    """The solver flag group (names and checks of :class:`~torchplan.ship.batch.SolveConfig`; defaults from
    the one table :data:`torchplan.defaults.PLANNER`).  ``step=False``: no ``--step``/``--refine`` (the
    paper's experiment runs the paper's fixed rule)."""
    D = planner_defaults.PLANNER
    g = p.add_argument_group("solver")
    g.add_argument("--variant", choices=["paper", "son-nomoto"], default="paper",
                   help="ship model: the paper's printed sign (s = +1) or Fossen's (s = -1)")
    if modes:
        g.add_argument("--mode", choices=list(modes), default=mode_default,
                       help="single: end-point task alone; priority: end point > rudder energy"
                            + ("; both: each problem in both modes" if "both" in modes else ""))
    if gains:
        g.add_argument("--gains", type=float, nargs=2, metavar=("g1", "g2"), default=list(defaults.PAPER["gains"]),
                       help="task gains (gamma_1, gamma_2); single mode uses (gamma_1, 0)")
    if omega:
        g.add_argument("--omega", type=float, default=None, help="basis frequency [rad/s] (default: 2*pi/T)")
    g.add_argument("--max-iter", type=int, default=D["max_iter"], help="iteration budget")
    if step:
        g.add_argument("--step", choices=list(planner_defaults.step_choices()), default=D["step"],
                       help="auto: the priority rule in priority mode (end point to tol and the energy to first-order "
                            "stationarity on the solution set, thrust held unless the end point needs it), the adaptive "
                            "rule in single mode or with --refine; fixed: the paper's fixed-gain update; adaptive: "
                            "restricted-step Gauss-Newton step on the end point, secondary part shrunk first; priority: "
                            "the prioritised SQP step (docs/step_rules.md).  Python (PlannerSettings) has the same "
                            "choice; `torchplan paper` always runs the paper's fixed rule")
        g.add_argument("--refine", type=int, default=D["refine"], metavar="N",
                       help="with --step adaptive: up to N steps lowering the energy on the solution manifold after "
                            "the end point is met (priority mode; docs/step_rules.md)")
    g.add_argument("--tol", type=float, default=D["tol"], help="primary tolerance on ||e1|| [m]")
    g.add_argument("--discretisation-tol", type=float, default=None, metavar="TOL",
                   help="every converged plan is re-integrated at half its step; a plan whose end point moves by "
                        "more than this [m] goes on at a finer step (--integrator auto) or ends 'discretisation' (a fixed "
                        "--dt: the continuous ship would miss the target).  Default: --tol; inf: no check")
    if step:  # the paper's experiment keeps the paper's RK4 at 2 s
        g.add_argument("--integrator", choices=["auto", "rk4", "dop853"], default="auto",
                       help="auto: the planner picks the 8th-order dop853 at a step that meets "
                            "--discretisation-tol and refines it for every plan that fails the half-step check "
                            "(docs/reliability.md); rk4 / dop853: that method at the fixed --dt (default: auto)")
        g.add_argument("--dt", type=float, default=None,
                       help="fixed step [s] of --integrator (default: chosen by the planner; with --integrator auto, a "
                            "given --dt means RK4 at that step, as before)")
    else:
        g.add_argument("--dt", type=float, default=defaults.PAPER["dt"], help="RK4 step [s] (the ship's time scale)")
    g.add_argument("--jacobian", choices=["variational", "autograd"], default=D["jacobian"],
                   help="end-point Jacobian: variational equations or reverse-mode autograd")
    g.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1, ...)")
    g.add_argument("--compile", action=argparse.BooleanOptionalAction, default=compile,
                   help="run compiled code: the C++ kernel generated from the model (built in seconds on first "
                        "use, cached on disk), else the torch.compile'd fused RK4, with a warning and the reason "
                        "recorded where neither can run; --no-compile: torchdiffeq's rk4, eager (the reference)")
    g.add_argument("--backend", choices=list(defaults.BACKENDS), default="auto",
                   help="integration backend (docs/backends.md); auto: the first that can serve the rollout")


KERNEL_NOTE = "building the generated C++ kernel on first use (a few seconds; cached on disk)..."
_KERNEL_HOOK: list = []  # the remover of the current command's build.on_compile hook


def _first_call_note(config) -> str | None:
    backend = getattr(config, "backend", "auto")
    if backend == "kernel" or (backend == "auto" and config.compile):
        return KERNEL_NOTE
    if backend == "compiled" or (backend == "fused" and config.compile):
        return "compiling the fused RK4 step with torch.compile on first use (~10-30 s)..."
    return None


def _note_kernel_builds() -> None:
    """Log :data:`KERNEL_NOTE` right before the C++ compiler is invoked (``kernel.build.on_compile``), at most
    once for this command: a library found in the disk cache logs nothing.  It replaces the hook of an
    earlier command of this process."""
    from ..integrate.kernel import build

    while _KERNEL_HOOK:
        _KERNEL_HOOK.pop()()
    said = []

    def note(source):
        if not said:
            said.append(True)
            logger.info(KERNEL_NOTE)

    _KERNEL_HOOK.append(build.on_compile(note))


def log_compiling(config) -> None:
    """The "compiling..." line of a first compile (the bar would sit at 0 % meanwhile): torch.compile's now,
    the kernel's when the kernel is really built (``_note_kernel_builds``)."""
    note = _first_call_note(config)
    if note == KERNEL_NOTE:
        _note_kernel_builds()
    elif note:
        logger.info(note)


def compile_notice(config):
    """A planner ``callback`` that logs torch.compile's "compiling..." line once, just before the first rollout
    (after the planner has checked its inputs); ``None`` when ``config`` does not compile with torch.compile.
    The kernel's note comes from the build itself, only when the compiler runs (:func:`log_compiling`)."""
    note = _first_call_note(config)
    if note == KERNEL_NOTE:
        _note_kernel_builds()
    if note is None or note == KERNEL_NOTE:
        return None
    said = []

    def notice(state):
        if not said:
            said.append(True)
            logger.info(note)

    return notice


def backend_of(args) -> str:
    """``--backend``; ``--no-compile`` with ``--backend auto`` is the eager reference, torchdiffeq."""
    backend = getattr(args, "backend", "auto")
    return "torchdiffeq" if backend == "auto" and not args.compile else backend


def solve_config_from_args(args, *, modes=None):
    """The :class:`~torchplan.ship.batch.SolveConfig` of parsed solver flags (``CLIError`` on bad input)."""
    from ..ship.batch import SolveConfig

    if args.device != "cpu":
        check_device(args.device)
    if modes is None:
        mode = getattr(args, "mode", "priority")
        modes = ("single", "priority") if mode == "both" else (mode,)
    bound, thrust = getattr(args, "rudder_bound", None), getattr(args, "thrust_range", None)
    obstacles = tuple(getattr(args, "obstacle", None) or ())
    if bound is not None and thrust is None:
        thrust = defaults.THRUST_RANGE
        logger.info(f"--rudder-bound: the thrust may move in {thrust[0]:g} .. {thrust[1]:g} N "
                    "(--thrust-range LO HI to change it)")
    step = getattr(args, "step", None) or planner_defaults.PLANNER["step"]
    try:
        return SolveConfig(variant=args.variant, modes=tuple(modes), gains=getattr(args, "gains", None),
                           omega=getattr(args, "omega", None), max_iter=args.max_iter, dt=args.dt, tol=args.tol,
                           method=getattr(args, "integrator", "auto"),
                           jacobian=args.jacobian, compile=args.compile, device=args.device,
                           backend=backend_of(args), step=step,
                           extra_iterations=getattr(args, "extra_iterations", 0),
                           harmonics=getattr(args, "harmonics", None), rudder_bound=bound, thrust_range=thrust,
                           bound_method=getattr(args, "bound_method", "saturation"), obstacles=obstacles,
                           clearance=getattr(args, "clearance", 5.0), refine=getattr(args, "refine", 0),
                           discretisation_tol=getattr(args, "discretisation_tol", None))
    except ValueError as exc:
        raise CLIError(flag_message(exc)) from None


def add_constraint_arguments(p) -> None:
    """The basis and hard-constraint flags (``docs/constraints.md``)."""
    g = p.add_argument_group("basis and constraints (docs/constraints.md)")
    g.add_argument("--harmonics", type=int, default=None, metavar="K",
                   help="rudder series with K harmonics, a0 + sum_k (a_k sin kwt + b_k cos kwt) (default: the paper's "
                        "5-coefficient basis); --lam0 is embedded into it")
    g.add_argument("--rudder-bound", type=float, default=None, metavar="B",
                   help="hard rudder bound |delta(t)| <= B [rad] at every time")
    g.add_argument("--thrust-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="hard thrust bounds LO <= Gamma <= HI [N] (e.g. 1e5 1.5e6); lets the thrust move")
    g.add_argument("--bound-method", choices=["saturation", "constraint"], default="saturation",
                   help="saturation: the controls pass through a smooth saturation, every iterate respects the bounds; "
                        "constraint: set-based constraint rows stacked with the end point")
    g.add_argument("--obstacle", type=float, nargs=3, action="append", default=None, metavar=("N", "E", "R"),
                   help="avoid the disc of centre (N, E) and radius R [m] (repeat for several); checked on a 1 s grid")
    g.add_argument("--clearance", type=float, default=5.0,
                   help="planning margin around obstacles [m] (the check uses the discs themselves)")


def add_problem_arguments(p) -> None:
    """Sampler and solver options shared by ``montecarlo``, ``dataset`` and ``warmstart eval``."""
    s = defaults.SAMPLER
    g = p.add_argument_group("problem distribution")
    g.add_argument("--r-min", type=float, default=s["r_min"], help="annulus inner radius [m]")
    g.add_argument("--r-max", type=float, default=s["r_max"], help="annulus outer radius [m]")
    g.add_argument("--box-n", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="target n offset range [m] (default: -r_max r_max)")
    g.add_argument("--box-e", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="target e offset range [m] (default: -r_max r_max)")
    g.add_argument("--heading", type=float, nargs=2, default=list(s["heading"]), metavar=("LO", "HI"),
                   help="target heading range [rad], LO <= phi < HI")
    g.add_argument("--T", type=float, nargs="+", default=None, metavar="T",
                   help=f"horizon [s]: one value, or LO HI STEP for a grid (default: {s['T_range'][0]:g})")
    g.add_argument("--lam0-spread", type=float, nargs=5, default=list(s["lam0_spread"]), metavar="W",
                   help="half-widths of the uniform lam0 perturbation around the paper's lam0")
    add_solver_arguments(p, modes=("single", "priority", "both"), mode_default="both")


def _horizons(T):
    """``(T_range, T_step)`` of the ``--T`` numbers."""
    if T is None:
        return tuple(defaults.SAMPLER["T_range"]), 0.0
    if len(T) not in (1, 3):
        raise CLIError(f"--T: give one horizon or LO HI STEP, got {len(T)} numbers")
    if not all(math.isfinite(v) and v > 0 for v in T[:2]) or (len(T) == 3 and not (math.isfinite(T[2]) and T[2] >= 0)):
        raise CLIError(f"--T: horizons must be positive and the step non-negative, got {' '.join(f'{v:g}' for v in T)}")
    if len(T) == 1:
        return (T[0], T[0]), 0.0
    if T[1] < T[0]:
        raise CLIError(f"--T: expected LO HI STEP with LO <= HI, got {' '.join(f'{v:g}' for v in T)}; "
                       f"e.g. --T {T[1]:g} {T[0]:g} {T[2]:g}")
    return (T[0], T[1]), T[2]


def configs_from_args(args):
    """``(SamplerConfig, SolveConfig)`` of the problem and solver flags (``CLIError`` on bad input)."""
    T_range, T_step = _horizons(args.T)
    box = [-args.r_max, args.r_max] if math.isfinite(args.r_max) else None
    box_n = args.box_n or box
    box_e = args.box_e or box
    if box_n is None or box_e is None:
        raise CLIError("--box-n/--box-e: required when --r-max is infinite")
    solver = solve_config_from_args(args)
    from ..studies.sampling import SamplerConfig

    try:
        sampler = SamplerConfig(box_n=tuple(box_n), box_e=tuple(box_e), r_min=args.r_min, r_max=args.r_max,
                                heading=tuple(args.heading), T_range=T_range, T_step=T_step,
                                lam0_spread=tuple(args.lam0_spread))
    except ValueError as exc:
        raise CLIError(flag_message(exc)) from None
    return sampler, solver


def add_executor_arguments(p) -> None:
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: shards in this process; ray: one Ray task per shard (needs the 'dist' extra)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (e.g. ray://head:10001 or auto; default: start a local Ray, num_cpus=2)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per shard")
