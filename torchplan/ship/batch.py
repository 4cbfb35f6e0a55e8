"""The one batch solve of container-ship problems and its table.

:func:`solve_batch` takes a :class:`ProblemSet` (columns of problems) and a
:class:`SolveConfig`, groups the problems by horizon ``T`` and solves every
requested mode of every problem of a group in ONE planner batch, with
per-sample gains from :data:`~torchplan.ship.problem.MODE_GAINS` (single
task: the energy task gets zero gain, which is exactly the single-task
algorithm).  It returns a :class:`BatchSolution` whose ``table`` is a
``pyarrow.Table`` with :data:`COLUMNS` (the Parquet schema of Monte Carlo
results and datasets), rows ordered by ``(problem_id, mode order)``; its
``columns`` are the same values as plain Python lists, and pyarrow (which
pulls in pandas) is imported only when ``table`` is first read.

``torchplan solve``, ``paper``, ``montecarlo``, ``dataset`` and
``warmstart eval`` all solve through it.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..integrate import Integrator
from ..jacobian import JACOBIAN_METHODS
from ..defaults import PLANNER, step_choices
from ..planner import PlannerSettings, make_rule, plan
from ..result import PlanResult
from ..systems.bounded import saturation_boxes
from ..systems.ship import VARIANTS
from .problem import MODES, PAPER, ShipProblem, mode_gains

__all__ = ["ProblemSet", "SolveConfig", "BatchSolution", "GroupSolution", "solve_batch", "table_schema",
           "legacy_table_schema", "upgrade_table", "ADDED_COLUMNS", "COLUMNS", "SENSITIVITY_COLUMN",
           "paper_problem_set"]

DTYPES = {"float64": torch.float64, "float32": torch.float32}


@dataclass
class ProblemSet:
    """``N`` problems as NumPy arrays: problem_id ``(N,)``, x0 ``(N, 6)``,
    target ``(N, 3)``, T ``(N,)``, lam0 ``(N, 5)``."""

    problem_id: np.ndarray
    x0: np.ndarray
    target: np.ndarray
    T: np.ndarray
    lam0: np.ndarray

    def __post_init__(self):
        self.problem_id = np.asarray(self.problem_id, dtype=np.int64).reshape(-1)
        N = len(self.problem_id)
        for name, width in (("x0", 6), ("target", 3), ("lam0", 5)):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != (N, width):
                raise ValueError(f"{name}: expected shape ({N}, {width}), got {a.shape}")
            setattr(self, name, a)
        self.T = np.asarray(self.T, dtype=np.float64).reshape(-1)
        if self.T.shape != (N,):
            raise ValueError(f"T: expected {N} horizons, got {self.T.shape}")

    def __len__(self) -> int:
        return len(self.problem_id)

    def subset(self, mask) -> "ProblemSet":
        return ProblemSet(*(getattr(self, f.name)[mask] for f in dataclasses.fields(self)))

    @classmethod
    def from_rows(cls, rows: list[dict]) -> "ProblemSet":
        """From dicts with keys ``x0``, ``target``, ``T``, ``lam0``; ids ``0 .. N-1``."""
        return cls(problem_id=np.arange(len(rows)), x0=[r["x0"] for r in rows], target=[r["target"] for r in rows],
                   T=[r["T"] for r in rows], lam0=[r["lam0"] for r in rows])


def paper_problem_set() -> ProblemSet:
    """The paper's experiment as a one-problem :class:`ProblemSet`."""
    return ProblemSet.from_rows([dict(x0=PAPER["x0"], target=PAPER["target"], T=PAPER["T"], lam0=PAPER["lam0"])])


@dataclass(frozen=True)
class SolveConfig:
    """How ship problems are solved (every problem in every mode of ``modes``).

    variant: ``"paper"`` or ``"son-nomoto"``.  modes: subset of ``("single",
    "priority")``.  gains: ``(gamma_1, gamma_2)`` (default: the paper's;
    single mode uses ``(gamma_1, 0)``).  omega: basis frequency [rad/s]
    (``None``: ``2 pi / T`` per problem).  max_iter, tol, jacobian,
    extra_iterations, step, refine, discretisation_tol: :class:`~torchplan.planner.PlannerSettings`,
    with its defaults (:data:`torchplan.defaults.PLANNER`; step: a name of
    :data:`torchplan.defaults.STEP_RULES` or ``"auto"`` (the default: the priority rule in priority
    mode, the adaptive rule otherwise), ``"fixed"`` the paper's rule; refine: manifold refinement steps, adaptive
    only).  method, dt: the integrator: ``"auto"`` with ``dt=None`` (the default) lets
    the planner choose the method and step and refine it per plan
    (:mod:`torchplan.planner.discretisation`); ``"rk4"``/``"dop853"``: that method at the fixed
    step ``dt`` [s]; ``"auto"`` with a ``dt``: RK4 at ``dt`` (the meaning ``dt`` had before).
    backend, compile: :class:`~torchplan.integrate.Integrator`.
    device: torch device; dtype: ``"float64"`` or ``"float32"``.
    harmonics, rudder_bound, thrust_range, bound_method, obstacles,
    clearance: the basis and the constraints of
    :class:`~torchplan.ship.problem.ShipProblem` (``docs/constraints.md``).
    sensitivity: also compute every converged plan's sensitivity to its target, ``dlam*/d y_d``
    (:meth:`~torchplan.result.PlanResult.sensitivity` with ``wrt=("target",)``, ``hessian=False``: in priority
    mode one more evaluation per plan on the ship, none in single mode) and write it as the column
    :data:`SENSITIVITY_COLUMN` (``d x 3`` row-major; null where the plan did not converge or has no
    sensitivity); ``docs/sensitivity.md``.
    """

    variant: str = "paper"
    modes: tuple = ("single", "priority")
    gains: tuple | None = None
    omega: float | None = None
    max_iter: int = PLANNER["max_iter"]
    dt: float | None = None
    method: str = "auto"
    tol: float = PLANNER["tol"]
    jacobian: str = PLANNER["jacobian"]
    extra_iterations: int = PLANNER["extra_iterations"]
    backend: str = "auto"
    compile: bool = False
    device: str = "cpu"
    dtype: str = "float64"
    step: str = PLANNER["step"]
    # the basis and the constraints: ShipProblem's defaults
    harmonics: int | None = ShipProblem.harmonics
    rudder_bound: float | None = ShipProblem.rudder_bound
    thrust_range: tuple | None = ShipProblem.thrust_range
    bound_method: str = ShipProblem.bound_method
    obstacles: tuple = ShipProblem.obstacles
    clearance: float = ShipProblem.clearance
    refine: int = PLANNER["refine"]
    discretisation_tol: float | None = PLANNER["discretisation_tol"]
    sensitivity: bool = False

    def __post_init__(self):
        object.__setattr__(self, "modes", tuple(self.modes))
        object.__setattr__(self, "obstacles", tuple(tuple(float(v) for v in o) for o in self.obstacles))
        if self.thrust_range is not None:
            object.__setattr__(self, "thrust_range", tuple(float(v) for v in self.thrust_range))
        self.problem(T=PAPER["T"])  # validates the basis and constraint fields
        bad = [m for m in self.modes if m not in MODES]
        if not self.modes or bad or len(set(self.modes)) != len(self.modes):
            raise ValueError(f"modes: expected a non-empty subset of {MODES}, got {self.modes!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {tuple(VARIANTS)}, got {self.variant!r}")
        if self.gains is not None:
            g = tuple(float(v) for v in self.gains)
            if len(g) != 2 or not all(math.isfinite(v) and v >= 0 for v in g):
                raise ValueError(f"gains: must be non-negative, got {list(self.gains)}; give two gains (gamma_1, gamma_2) "
                                 "such as the paper's (0.08, 0.04)")
            object.__setattr__(self, "gains", g)
        if self.omega is not None and not (math.isfinite(self.omega) and self.omega > 0):
            raise ValueError(f"omega: must be a positive frequency [rad/s], got {self.omega}")
        for name in ("max_iter", "extra_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name}: expected a non-negative integer, got {v!r}")
        if self.dt is not None and not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt: must be a positive step [s], got {self.dt}")
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {self.method!r}")
        if self.method != "auto" and self.dt is None:
            raise ValueError(f"dt: method={self.method!r} integrates at a fixed step: give dt [s] (e.g. 2 for rk4, "
                             "15 for dop853), or method='auto'")
        if not (math.isfinite(self.tol) and self.tol > 0):
            raise ValueError(f"tol: must be positive and finite, got {self.tol}")
        if self.jacobian not in JACOBIAN_METHODS:
            raise ValueError(f"jacobian: expected one of {JACOBIAN_METHODS}, got {self.jacobian!r}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype: expected one of {tuple(DTYPES)}, got {self.dtype!r}")
        if self.step not in step_choices():
            raise ValueError(f"step: expected one of {step_choices()}, got {self.step!r}")
        if isinstance(self.refine, bool) or not isinstance(self.refine, int) or self.refine < 0 or (
                self.refine and self.step != "auto" and not make_rule(self.step).refinable):
            raise ValueError(f"refine: expected a non-negative integer used with step='adaptive', got {self.refine!r} "
                             f"with step={self.step!r}")
        if not isinstance(self.sensitivity, bool):
            raise ValueError(f"sensitivity: expected True or False, got {self.sensitivity!r}")
        self.integrator()  # validates backend
        self.settings()  # the planner's own checks (discretisation_tol, ...)

    def problem(self, **fields) -> ShipProblem:
        """A :class:`ShipProblem` with this configuration's variant, basis and constraints (``fields``: the rest)."""
        return ShipProblem(variant=self.variant, omega=self.omega, harmonics=self.harmonics,
                           rudder_bound=self.rudder_bound, thrust_range=self.thrust_range,
                           bound_method=self.bound_method, obstacles=self.obstacles, clearance=self.clearance,
                           **fields)

    def mode_gains(self, mode: str) -> tuple[float, float]:
        return mode_gains(mode, PAPER["gains"] if self.gains is None else self.gains)

    def integrator(self) -> Integrator:
        if self.dt is None:
            return Integrator(method="auto", backend=self.backend, compile=self.compile)
        method = "rk4" if self.method == "auto" else self.method
        return Integrator(method=method, step_size=float(self.dt), backend=self.backend, compile=self.compile)

    def settings(self) -> PlannerSettings:
        return PlannerSettings(tol=self.tol, max_iter=self.max_iter, jacobian=self.jacobian,
                               integrator=self.integrator(), extra_iterations=self.extra_iterations, step=self.step,
                               refine=self.refine, discretisation_tol=self.discretisation_tol)

    @property
    def torch_dtype(self) -> torch.dtype:
        return DTYPES[self.dtype]

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["modes"] = list(self.modes)
        d["gains"] = None if self.gains is None else list(self.gains)
        d["thrust_range"] = None if self.thrust_range is None else list(self.thrust_range)
        d["obstacles"] = [list(o) for o in self.obstacles]
        # fields at their defaults are left out, so that configurations (and dataset hashes) written
        # before these fields existed read back unchanged
        for f in dataclasses.fields(self):
            if f.name in _OMITTED_AT_DEFAULT and d[f.name] == (list(f.default) if f.name == "obstacles" else f.default):
                del d[f.name]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SolveConfig":
        return cls(**{k: (tuple(tuple(o) for o in v) if k == "obstacles" else tuple(v) if isinstance(v, list) else v)
                      for k, v in d.items()})


#: the fields added after the first format: :meth:`SolveConfig.to_dict` leaves them out at their defaults
_OMITTED_AT_DEFAULT = ("harmonics", "rudder_bound", "thrust_range", "bound_method", "obstacles", "clearance", "refine",
                       "discretisation_tol", "method", "sensitivity")

#: what :attr:`SolveConfig.method` accepts
METHODS = ("auto", "rk4", "dop853")

#: columns of the results table, in order.  ``lam``: the coefficients of the *virtual* control
#: ``v(t) = Psi(t) lam`` in the basis of ``basis`` (JSON of the basis' ``spec()``); the ship receives
#: ``u = sat(v)`` with the boxes of ``saturation`` (JSON ``{"Gamma": [lo, hi], "delta": [-b, b]}``, the
#: control names of :class:`~torchplan.systems.ship.ContainerShip`; null: no saturation, ``u = v``).
#: ``thrust``, ``max_abs_rudder`` and ``energy`` are of the applied ``u``.  Rolling ``lam`` out without the
#: saturation misses the target by kilometres.
COLUMNS = ("problem_id", "seed", "variant", "mode", "x0", "target", "T", "lam0", "lam", "saturation", "basis", "status",
           "iterations", "evaluations", "error_norm", "energy", "max_abs_rudder", "thrust", "fraction_outside_bound", "y_T",
           "backend", "batch_wall_time", "method", "step_size", "discretisation_error")
#: columns added after the first tables were written (older Parquet files lack them; :func:`upgrade_table`).
#: ``method``, ``step_size`` [s]: the integrator each plan was solved and checked with (the step the planner
#: chose and refined, :mod:`torchplan.planner.discretisation`); ``discretisation_error`` [m]: the half-step
#: estimate of the converged plan's end-point error on the continuous system (null: not checked)
ADDED_COLUMNS = ("saturation", "basis", "method", "step_size", "discretisation_error")
#: the opt-in last column of tables solved with ``SolveConfig(sensitivity=True)``: per row ``dlam*/d y_d``,
#: ``d x 3`` row-major (``np.reshape(row, (d, 3))``); null where the plan did not converge or has none
SENSITIVITY_COLUMN = "sensitivity"


def table_schema(*, sensitivity: bool = False):
    """The ``pyarrow`` schema of :data:`COLUMNS` (``sensitivity``: and :data:`SENSITIVITY_COLUMN` last)."""
    import pyarrow as pa

    vec = pa.list_(pa.float64())
    types = dict(problem_id=pa.int64(), seed=pa.int64(), variant=pa.string(), mode=pa.string(), x0=vec, target=vec,
                 T=pa.float64(), lam0=vec, lam=vec, status=pa.string(), iterations=pa.int64(),
                 evaluations=pa.int64(), error_norm=pa.float64(), energy=pa.float64(), max_abs_rudder=pa.float64(), thrust=pa.float64(),
                 fraction_outside_bound=pa.float64(), y_T=vec, backend=pa.string(), batch_wall_time=pa.float64(),
                 saturation=pa.string(), basis=pa.string(), method=pa.string(), step_size=pa.float64(),
                 discretisation_error=pa.float64())
    return pa.schema([(c, types[c]) for c in COLUMNS] + ([(SENSITIVITY_COLUMN, vec)] if sensitivity else []))


def legacy_table_schema():
    """The schema of tables written before :data:`ADDED_COLUMNS` existed (still readable)."""
    import pyarrow as pa

    return pa.schema([f for f in table_schema() if f.name not in ADDED_COLUMNS])


def upgrade_table(table):
    """``table`` with the :data:`ADDED_COLUMNS` it lacks, as nulls (unknown), at their places; else unchanged.

    A null ``saturation`` in an upgraded table means "not recorded", not "no saturation": read the run's
    configuration (``rudder_bound``, ``thrust_range``, ``bound_method``) for those rows."""
    import pyarrow as pa

    schema = table_schema()
    for name in ADDED_COLUMNS:
        if name not in table.column_names:
            at = min(COLUMNS.index(name), table.num_columns)
            kind = schema.field(name).type
            table = table.add_column(at, pa.field(name, kind), pa.nulls(table.num_rows, kind))
    return table


@dataclass
class GroupSolution:
    """One planner batch: the problems of one horizon ``T`` in every mode (mode-major sample order)."""

    T: float
    problem_ids: np.ndarray
    modes: tuple
    problem: ShipProblem
    result: PlanResult
    wall_time: float


#: columns of :data:`COLUMNS` by type: float64, int64, list of float64 (the rest: strings or null)
_FLOAT_COLUMNS = ("T", "error_norm", "energy", "max_abs_rudder", "thrust", "fraction_outside_bound", "batch_wall_time",
                  "step_size", "discretisation_error")
_INT_COLUMNS = ("problem_id", "seed", "iterations", "evaluations")
_VECTOR_COLUMNS = ("x0", "target", "lam0", "lam", "y_T", SENSITIVITY_COLUMN)


def _typed(name: str, values: list) -> list:
    """``values`` of column ``name`` as the Python objects that :func:`table_schema`'s type reads back as
    (``pyarrow.Table.to_pydict()``): floats, ints, lists of floats, strings or ``None``."""
    if name in _FLOAT_COLUMNS:
        return [None if v is None else float(v) for v in values]
    if name in _INT_COLUMNS:
        return [None if v is None else int(v) for v in values]
    if name in _VECTOR_COLUMNS:
        return [None if v is None else [None if x is None else float(x) for x in v] for v in values]
    return list(values)


@dataclass
class BatchSolution:
    """The results of :func:`solve_batch`.

    columns: :data:`COLUMNS` (and :data:`SENSITIVITY_COLUMN` when solved with it) -> one list per column of
    plain Python values (floats, ints, lists of floats, strings, ``None``), rows ordered by
    ``(problem_id, mode order)``; exactly what
    ``table.to_pydict()`` gives.  groups: the planner batches behind them.  ``table``: the same rows as
    a ``pyarrow.Table`` with :func:`table_schema`, built on first access (reading only ``columns``
    imports no pyarrow, which pulls in pandas: ``torchplan solve`` starts faster).
    """

    columns: dict
    groups: list[GroupSolution] = field(default_factory=list)

    @property
    def table(self):
        """The results as a ``pyarrow.Table`` (:data:`COLUMNS`, :func:`table_schema`), built once."""
        cached = self.__dict__.get("_table")
        if cached is None:
            import pyarrow as pa

            schema = table_schema(sensitivity=SENSITIVITY_COLUMN in self.columns)
            cached = pa.table({c: self.columns[c] for c in schema.names}, schema=schema)
            self.__dict__["_table"] = cached
        return cached


def integration_columns(res: PlanResult) -> dict:
    """Per sample of ``res``: ``method``, ``step_size`` [s] and ``discretisation_error`` [m] (NaN -> ``None``)."""
    integ = res.info["settings"].integrator
    B = len(res)
    steps = res.info.get("step_size")
    steps = steps.tolist() if isinstance(steps, torch.Tensor) else [integ.step_size] * B
    est = res.info.get("discretisation_error")
    est = est.tolist() if isinstance(est, torch.Tensor) else [None] * B
    method = res.info.get("method", integ.method)
    return dict(method=[method] * B, step_size=steps,
                discretisation_error=[None if v is None or v != v else v for v in est])


def solve_batch(problems: ProblemSet, config: SolveConfig, *, seed: int = -1, progress: bool = False,
                on_batch=None, history: bool = False, history_lam: bool = False, callback=None,
                settings: PlannerSettings | None = None) -> BatchSolution:
    """Solve ``problems`` in every mode of ``config`` (see the module docstring).

    seed: written to the ``seed`` column (``-1``: not sampled).
    on_batch(n_problems, n_converged_samples): called after each planner batch.
    progress: the planner's per-iteration bar.  history, history_lam: keep
    the planner's per-iteration record in ``groups[k].result.history``.
    callback: passed to :func:`~torchplan.planner.plan` (every planner batch).
    settings: planner settings to use instead of ``config.settings()`` (e.g. a
    step rule with its own tuning, ``step=AdaptiveStep(kappa_primary=0.3)``).
    """
    modes, M = config.modes, len(config.modes)
    dtype, device = config.torch_dtype, config.device
    settings = dataclasses.replace(settings or config.settings(), history=history, history_lam=history_lam)
    names = COLUMNS + ((SENSITIVITY_COLUMN,) if config.sensitivity else ())
    cols: dict[str, list] = {c: [] for c in names}
    order, groups = [], []
    for T in sorted(set(problems.T.tolist())):
        g = problems.subset(problems.T == T)
        n = len(g)

        def rep(a):  # (n, k) -> (M n, k): mode-major blocks
            return torch.tensor(np.concatenate([a] * M), dtype=dtype, device=device)

        gains = torch.tensor([config.mode_gains(m) for m in modes for _ in range(n)], dtype=dtype, device=device)
        prob = config.problem(T=float(T), x0=rep(g.x0), target=rep(g.target), lam0=rep(g.lam0), settings=settings)
        t0 = time.perf_counter()
        res = plan(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.initial_lam(), prob.T,
                   settings=settings, gains=gains, progress=progress, callback=callback, constraints=prob.constraints())
        wall = time.perf_counter() - t0
        groups.append(GroupSolution(T=float(T), problem_ids=g.problem_id, modes=modes, problem=prob, result=res,
                                    wall_time=wall))
        met = prob.metrics(res.lam)
        boxes, basis_spec = saturation_boxes(prob.system), prob.basis.spec()
        described = dict(saturation=None if boxes is None else json.dumps(boxes),
                         basis=None if basis_spec is None else json.dumps(basis_spec))
        per_sample = dict(lam=res.lam.tolist(), status=res.status_labels(), iterations=res.iterations.tolist(),
                          evaluations=res.evaluations.tolist(), error_norm=res.error_norm.tolist(), energy=met.energy.tolist(),
                          max_abs_rudder=met.max_abs_rudder.tolist(), thrust=met.thrust.tolist(),
                          fraction_outside_bound=met.fraction_outside.tolist(), y_T=res.y_T.tolist(),
                          **integration_columns(res))
        if config.sensitivity:
            per_sample[SENSITIVITY_COLUMN] = _sensitivity_rows(res)
        for mi, mode in enumerate(modes):
            for k in range(n):
                j = mi * n + k
                order.append((int(g.problem_id[k]), mi))
                row = dict(problem_id=int(g.problem_id[k]), seed=int(seed), variant=config.variant, mode=mode,
                           x0=g.x0[k].tolist(), target=g.target[k].tolist(), T=float(T), lam0=g.lam0[k].tolist(),
                           backend=res.backend, batch_wall_time=wall, **described,
                           **{c: v[j] for c, v in per_sample.items()})
                for c in names:
                    cols[c].append(row[c])
        if on_batch is not None:
            on_batch(n, int(res.converged.sum()))
    perm = sorted(range(len(order)), key=order.__getitem__)
    return BatchSolution(columns={c: _typed(c, [cols[c][i] for i in perm]) for c in names}, groups=groups)


def _sensitivity_rows(res: PlanResult) -> list:
    """Per sample of ``res``: ``dlam*/d y_d`` flattened row-major (``d * 3`` floats), or ``None`` where the plan
    did not converge or its sensitivity is undefined (``Sensitivity.reason``)."""
    sens = res.sensitivity(wrt=("target",), hessian=False)
    ok = (sens.valid & res.converged).tolist()
    S = sens.target.reshape(len(res), -1).tolist()
    return [row if good else None for row, good in zip(S, ok)]
