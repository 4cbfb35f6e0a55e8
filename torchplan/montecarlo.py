"""Monte Carlo convergence studies of the container-ship planner.

Problem distribution (:class:`SamplerConfig`)
---------------------------------------------
Every problem starts at ``x0`` (default: the paper's ``(0, 0, 0, 2, 0, 0)``)
and asks for the output ``y_d = (n, e, phi)``:

- position ``(n, e) = x0[:2] + (dn, de)``, ``(dn, de)`` uniform over the
  region ``box ∩ annulus``: ``dn in [box_n]``, ``de in [box_e]`` and
  ``r_min <= sqrt(dn^2 + de^2) <= r_max`` (rejection sampling from the box;
  set ``r_min = 0, r_max = inf`` for a plain box, or leave the box at
  ``[-r_max, r_max]^2`` for a plain annulus);
- heading ``phi`` uniform in ``[heading[0], heading[1])`` (not wrapped: the
  end-point task compares ``phi`` itself);
- horizon ``T`` uniform over the grid ``T_range[0], T_range[0] + T_step, ...,
  T_range[1]`` (one value by default, the paper's 1500 s; a grid keeps
  problems of one ``T`` in one batch because :class:`ShipProblem` takes one ``T``);
- initial guess ``lam0 = lam0_nominal + lam0_spread * w``, ``w`` uniform in
  ``[-1, 1]^5`` (``lam0_spread = 0``: the paper's guess for every problem).

Determinism
-----------
Problem ``i`` is drawn from its own stream
``numpy.random.Generator(PCG64(SeedSequence(seed, spawn_key=(i,))))``, so a
problem depends on ``(config, seed, i)`` only -- not on the batch size, the
shard size, the executor or the machine -- and a shard (a contiguous range of
ids) is a pure function of ``(config, seed, shard index)``; different
problems (hence different shards) use independent streams.  Only uniform
draws, ``+ - * /`` and ``sqrt`` (all correctly rounded in IEEE 754) are used,
so the problems are bit-identical on any machine with the same NumPy stream
(NumPy keeps ``PCG64`` and ``Generator.random`` stable).

Solving
-------
:func:`solve_problems` groups problems by ``T`` and solves every requested
mode of every problem in ONE batch per group, with per-sample gains
``(0.08, 0)`` (single task: the energy task gets zero gain, which is exactly
the single-task algorithm) and ``(0.08, 0.04)`` (task priority).

CLI: ``torchplan montecarlo --n N --seed S --batch-size B --out DIR`` writes
``DIR/results.parquet`` (one row per problem and mode), ``summary.json``,
``summary.md`` and figures; see ``docs/montecarlo.md``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_write, atomic_write_text

__all__ = [
    "SamplerConfig", "SolveConfig", "ProblemSet", "sample_problems", "problem_ids_of_shard",
    "solve_problems", "solve_shard", "TABLE_SCHEMA", "COLUMNS", "summarize", "wilson_interval",
    "summary_markdown", "plot_study", "add_parser",
]

PAPER_X0 = (0.0, 0.0, 0.0, 2.0, 0.0, 0.0)
PAPER_LAM0 = (300000.0, 0.0, 0.1, 0.0, 0.0)
MODE_GAINS = {"single": (0.08, 0.0), "priority": (0.08, 0.04)}
RUDDER_BOUND = 0.175
STATUSES = ("converged", "max_iter", "diverged", "singular")


# ----------------------------------------------------------------------------- sampler
@dataclass(frozen=True)
class SamplerConfig:
    """The distribution of problems (see the module docstring).

    x0 ``(6,)``: start state (all problems).  box_n, box_e: offset ranges [m]
    of the target position from ``x0[:2]``.  r_min, r_max: annulus radii [m]
    (distance of the target from ``x0[:2]``).  heading: target heading range
    [rad].  T_range, T_step: horizon grid [s] (``T_step = 0``: only
    ``T_range[0]``).  lam0_nominal ``(5,)``, lam0_spread ``(5,)``: initial guess
    and half-widths of its uniform perturbation.
    """

    x0: tuple = PAPER_X0
    box_n: tuple = (-4500.0, 4500.0)
    box_e: tuple = (-4500.0, 4500.0)
    r_min: float = 2000.0
    r_max: float = 4500.0
    heading: tuple = (-math.pi, math.pi)
    T_range: tuple = (1500.0, 1500.0)
    T_step: float = 0.0
    lam0_nominal: tuple = PAPER_LAM0
    lam0_spread: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        def floats(name, width):
            v = tuple(float(a) for a in getattr(self, name))
            if len(v) != width or not all(math.isfinite(a) for a in v):
                raise ValueError(f"{name}: expected {width} finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
            return v

        floats("x0", 6)
        for name in ("box_n", "box_e", "heading", "T_range"):
            lo, hi = floats(name, 2)
            if hi < lo:
                raise ValueError(f"{name}: expected (low, high) with low <= high, got {(lo, hi)}")
        floats("lam0_nominal", 5)
        spread = floats("lam0_spread", 5)
        if any(s < 0 for s in spread):
            raise ValueError(f"lam0_spread: half-widths must be >= 0, got {spread}")
        if not (0.0 <= self.r_min <= self.r_max):
            raise ValueError(f"r_min, r_max: need 0 <= r_min <= r_max, got {self.r_min}, {self.r_max}")
        if self.T_range[0] <= 0:
            raise ValueError(f"T_range: horizons must be positive, got {self.T_range}")
        if not (self.T_step >= 0 and math.isfinite(self.T_step)):
            raise ValueError(f"T_step: must be >= 0, got {self.T_step}")
        if self.T_step == 0 and self.T_range[1] != self.T_range[0]:
            raise ValueError(f"T_step: a T range {self.T_range} needs T_step > 0 (problems are grouped per T)")
        # The region box ∩ annulus must not be (nearly) empty.
        corners = [(a, b) for a in self.box_n for b in self.box_e]
        far = max(math.hypot(a, b) for a, b in corners)
        if far < self.r_min or (self.box_n[0] == self.box_n[1] and self.box_e[0] == self.box_e[1] and not
                                (self.r_min <= far <= self.r_max)):
            raise ValueError(f"r_min: the box {self.box_n} x {self.box_e} lies inside the circle r_min = {self.r_min}; "
                             "widen the box or lower r_min")

    @property
    def T_values(self) -> np.ndarray:
        """The horizon grid ``(k,)``."""
        lo, hi = self.T_range
        if self.T_step == 0:
            return np.array([lo])
        k = int(math.floor((hi - lo) / self.T_step + 1e-9))
        return lo + self.T_step * np.arange(k + 1)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "SamplerConfig":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


@dataclass
class ProblemSet:
    """``N`` problems as NumPy arrays: problem_id ``(N,)``, x0 ``(N, 6)``,
    target ``(N, 3)``, T ``(N,)``, lam0 ``(N, 5)``."""

    problem_id: np.ndarray
    x0: np.ndarray
    target: np.ndarray
    T: np.ndarray
    lam0: np.ndarray

    def __len__(self) -> int:
        return len(self.problem_id)

    def subset(self, mask) -> "ProblemSet":
        return ProblemSet(*(getattr(self, f.name)[mask] for f in dataclasses.fields(self)))


_MAX_REJECTIONS = 100_000


def _draw_one(config: SamplerConfig, seed: int, pid: int):
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(pid,))))
    (n_lo, n_hi), (e_lo, e_hi) = config.box_n, config.box_e
    r2_min, r2_max = config.r_min ** 2, config.r_max ** 2
    for _ in range(_MAX_REJECTIONS):
        u = rng.random(2)
        dn = n_lo + (n_hi - n_lo) * u[0]
        de = e_lo + (e_hi - e_lo) * u[1]
        r2 = dn * dn + de * de
        if r2_min <= r2 <= r2_max:
            break
    else:
        raise ValueError(f"r_min, r_max: the region box ∩ annulus is (nearly) empty for problem {pid}; widen it")
    h_lo, h_hi = config.heading
    phi = h_lo + (h_hi - h_lo) * rng.random()
    Ts = config.T_values
    T = float(Ts[rng.integers(len(Ts))]) if len(Ts) > 1 else float(Ts[0])
    w = 2.0 * rng.random(5) - 1.0
    lam0 = np.asarray(config.lam0_nominal) + np.asarray(config.lam0_spread) * w
    target = (config.x0[0] + dn, config.x0[1] + de, phi)
    return target, T, lam0


def sample_problems(config: SamplerConfig, seed: int, ids) -> ProblemSet:
    """Draw the problems with ids ``ids`` (each from its own stream, see the module docstring)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    if (ids < 0).any():
        raise ValueError(f"ids: problem ids must be >= 0, got {ids[ids < 0][:5].tolist()}")
    N = len(ids)
    target, T, lam0 = np.empty((N, 3)), np.empty(N), np.empty((N, 5))
    for k, pid in enumerate(ids.tolist()):
        target[k], T[k], lam0[k] = _draw_one(config, int(seed), pid)
    x0 = np.tile(np.asarray(config.x0, dtype=np.float64), (N, 1))
    return ProblemSet(problem_id=ids, x0=x0, target=target, T=T, lam0=lam0)


def problem_ids_of_shard(shard_index: int, shard_size: int, n: int) -> np.ndarray:
    """Ids ``[shard_index * shard_size, min(n, (shard_index + 1) * shard_size))``."""
    lo = shard_index * shard_size
    if shard_size <= 0 or shard_index < 0 or lo >= n:
        raise ValueError(f"shard_index: {shard_index} is outside 0..{max(0, math.ceil(n / max(shard_size, 1)) - 1)} "
                         f"for n = {n}, shard_size = {shard_size}")
    return np.arange(lo, min(n, lo + shard_size), dtype=np.int64)


# ----------------------------------------------------------------------------- solving
@dataclass(frozen=True)
class SolveConfig:
    """How problems are solved: variant, modes (each problem is solved in
    every mode, in one batch), planner budget and integrator step, device."""

    variant: str = "paper"
    modes: tuple = ("single", "priority")
    max_iter: int = 300
    dt: float = 2.0
    tol: float = 1e-6
    jacobian: str = "variational"
    device: str = "cpu"

    def __post_init__(self):
        object.__setattr__(self, "modes", tuple(self.modes))
        bad = [m for m in self.modes if m not in MODE_GAINS]
        if not self.modes or bad:
            raise ValueError(f"modes: expected a non-empty subset of {tuple(MODE_GAINS)}, got {self.modes!r}")
        if self.variant not in ("paper", "son-nomoto"):
            raise ValueError(f"variant: expected 'paper' or 'son-nomoto', got {self.variant!r}")
        if not isinstance(self.max_iter, int) or self.max_iter < 0:
            raise ValueError(f"max_iter: expected a non-negative integer, got {self.max_iter!r}")
        if not (self.dt > 0):
            raise ValueError(f"dt: must be positive, got {self.dt}")
        if not (self.tol > 0 and math.isfinite(self.tol)):
            raise ValueError(f"tol: must be positive and finite, got {self.tol}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["modes"] = list(self.modes)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SolveConfig":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


def _schema():
    import pyarrow as pa

    vec = pa.list_(pa.float64())
    return pa.schema([
        ("problem_id", pa.int64()), ("seed", pa.int64()), ("variant", pa.string()), ("mode", pa.string()),
        ("x0", vec), ("target", vec), ("T", pa.float64()), ("lam0", vec), ("lam", vec),
        ("status", pa.string()), ("iterations", pa.int64()), ("error_norm", pa.float64()),
        ("energy", pa.float64()), ("max_abs_rudder", pa.float64()), ("thrust", pa.float64()),
        ("fraction_outside_bound", pa.float64()), ("batch_wall_time", pa.float64()),
    ])


COLUMNS = ("problem_id", "seed", "variant", "mode", "x0", "target", "T", "lam0", "lam", "status", "iterations",
           "error_norm", "energy", "max_abs_rudder", "thrust", "fraction_outside_bound", "batch_wall_time")


def __getattr__(name):  # TABLE_SCHEMA without importing pyarrow at import time
    if name == "TABLE_SCHEMA":
        return _schema()
    raise AttributeError(name)


def solve_problems(problems: ProblemSet, config: SolveConfig, *, seed: int, on_batch=None, progress: bool = False):
    """Solve ``problems`` in every mode of ``config``; returns a ``pyarrow.Table``.

    Problems are grouped by ``T``; a group is one batch of
    ``len(group) * len(modes)`` samples with per-sample gains.  Rows are
    ordered by ``(problem_id, mode order)``.  ``on_batch(n_problems,
    n_converged_samples)`` is called after every batch (progress bars);
    ``progress`` shows the planner's per-iteration bar.
    ``batch_wall_time`` is the planner wall time of the row's batch [s].
    """
    import pyarrow as pa
    import torch

    from .planner import PlannerSettings, plan
    from .problems import ShipProblem
    from .rollout import Integrator

    settings = PlannerSettings(tol=config.tol, max_iter=config.max_iter, jacobian=config.jacobian,
                               integrator=Integrator(step_size=config.dt))
    modes = config.modes
    M = len(modes)
    cols = {c: [] for c in COLUMNS}
    order = []  # (problem_id, mode index) of every row, for sorting
    for T in sorted(set(problems.T.tolist())):
        g = problems.subset(problems.T == T)
        n = len(g)

        def rep(a):  # (n, k) -> (M n, k): mode-major blocks
            return torch.tensor(np.concatenate([a] * M), dtype=torch.float64, device=config.device)

        gains = torch.tensor([MODE_GAINS[m] for m in modes for _ in range(n)], dtype=torch.float64,
                             device=config.device)
        prob = ShipProblem(variant=config.variant, T=float(T), x0=rep(g.x0), target=rep(g.target), lam0=rep(g.lam0),
                           settings=settings)
        tasks = prob.tasks("priority")  # [end point, energy]; single mode = zero energy gain
        t0 = time.perf_counter()
        res = plan(prob.system, prob.basis, tasks, prob.x0, prob.lam0, prob.T, settings=settings, gains=gains,
                   progress=progress)
        wall = time.perf_counter() - t0
        met = prob.metrics(res.lam)
        labels = res.status_labels()
        lam = res.lam.cpu().numpy()
        its, err = res.iterations.cpu().numpy(), res.error_norm.cpu().numpy()
        energy, rud = met.energy.cpu().numpy(), met.max_abs_rudder.cpu().numpy()
        thrust, frac = met.thrust.cpu().numpy(), met.fraction_outside.cpu().numpy()
        for mi, mode in enumerate(modes):
            for k in range(n):
                j = mi * n + k
                order.append((int(g.problem_id[k]), mi))
                cols["problem_id"].append(int(g.problem_id[k]))
                cols["seed"].append(int(seed))
                cols["variant"].append(config.variant)
                cols["mode"].append(mode)
                cols["x0"].append(g.x0[k].tolist())
                cols["target"].append(g.target[k].tolist())
                cols["T"].append(float(T))
                cols["lam0"].append(g.lam0[k].tolist())
                cols["lam"].append(lam[j].tolist())
                cols["status"].append(labels[j])
                cols["iterations"].append(int(its[j]))
                cols["error_norm"].append(float(err[j]))
                cols["energy"].append(float(energy[j]))
                cols["max_abs_rudder"].append(float(rud[j]))
                cols["thrust"].append(float(thrust[j]))
                cols["fraction_outside_bound"].append(float(frac[j]))
                cols["batch_wall_time"].append(wall)
        if on_batch is not None:
            on_batch(n, sum(1 for s in labels if s == "converged"))
    perm = sorted(range(len(order)), key=order.__getitem__)
    return pa.table({c: [cols[c][i] for i in perm] for c in COLUMNS}, schema=_schema())


def solve_shard(sampler: SamplerConfig, solver: SolveConfig, *, seed: int, n: int, shard_size: int,
                shard_index: int, threads: int | None = 1, on_batch=None, progress: bool = False):
    """The table of shard ``shard_index``: a pure function of its arguments
    (``batch_wall_time`` aside).  ``threads``: torch intra-op threads (None: leave)."""
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    ids = problem_ids_of_shard(shard_index, shard_size, n)
    return solve_problems(sample_problems(sampler, seed, ids), solver, seed=seed, on_batch=on_batch, progress=progress)


# ----------------------------------------------------------------------------- statistics
def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion ``k / n`` (``(nan, nan)`` if ``n = 0``)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def _stats(x) -> dict:
    x = np.asarray(x, dtype=np.float64)
    bad = int((~np.isfinite(x)).sum())
    x = x[np.isfinite(x)]
    if x.size == 0:
        return dict(count=0, nonfinite=bad)
    return dict(count=int(x.size), nonfinite=bad, mean=float(x.mean()), median=float(np.median(x)),
                p90=float(np.percentile(x, 90)), min=float(x.min()), max=float(x.max()))


def summarize(table, *, bound: float = RUDDER_BOUND) -> dict:
    """Per-mode statistics of a results table (a ``pyarrow.Table``).

    success = status ``converged``; iteration and rudder statistics over the
    converged rows; error statistics over all rows (finite values; ``nonfinite``
    counts the others).
    """
    d = table.to_pydict()
    out = {}
    for mode in dict.fromkeys(d["mode"]):
        idx = [i for i, m in enumerate(d["mode"]) if m == mode]
        status = [d["status"][i] for i in idx]
        conv = [i for i in idx if d["status"][i] == "converged"]
        n, k = len(idx), len(conv)
        lo, hi = wilson_interval(k, n)
        out[mode] = dict(
            n=n, converged=k, success_rate=k / n if n else float("nan"), success_rate_wilson95=[lo, hi],
            status_counts={s: status.count(s) for s in STATUSES},
            iterations_converged=_stats([d["iterations"][i] for i in conv]),
            error_norm_all=_stats([d["error_norm"][i] for i in idx]),
            error_norm_converged=_stats([d["error_norm"][i] for i in conv]),
            fraction_error_below={f"{t:g}": sum(d["error_norm"][i] <= t for i in idx) / n if n else float("nan")
                                  for t in (1e-6, 1e-3, 1.0)},
            max_abs_rudder_converged=_stats([d["max_abs_rudder"][i] for i in conv]),
            energy_converged=_stats([d["energy"][i] for i in conv]),
            within_rudder_bound_converged=(sum(d["max_abs_rudder"][i] <= bound for i in conv) / k) if k else float("nan"),
        )
    return out


def summary_markdown(summary: dict, *, title: str = "Monte Carlo study", config: dict | None = None) -> str:
    """A Markdown report of :func:`summarize`'s output."""
    lines = [f"# {title}", ""]
    if config:
        lines += ["```", json.dumps(config, indent=1, default=str), "```", ""]
    lines += ["| mode | n | success | 95 % Wilson | converged | max_iter | diverged | singular | "
              "iter median | iter p90 | iter max | max ||e1|| (conv) | median max|delta| | within 0.175 |",
              "|" + "---|" * 14]
    for mode, s in summary.items():
        c, it, ru = s["status_counts"], s["iterations_converged"], s["max_abs_rudder_converged"]
        lo, hi = s["success_rate_wilson95"]
        g = lambda d, k, f="{:.0f}": f.format(d[k]) if k in d else "-"  # noqa: E731
        lines.append(f"| {mode} | {s['n']} | {s['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | {c['converged']} | "
                     f"{c['max_iter']} | {c['diverged']} | {c['singular']} | {g(it, 'median')} | {g(it, 'p90')} | "
                     f"{g(it, 'max')} | {g(s['error_norm_converged'], 'max', '{:.2e}')} | {g(ru, 'median', '{:.3f}')} | "
                     f"{s['within_rudder_bound_converged']:.3f} |")
    lines += ["", "Fraction of all rows with final ||e1|| below 1e-6 / 1e-3 / 1 m: "
              + "; ".join(f"{m} " + " / ".join(f"{v:.3f}" for v in s["fraction_error_below"].values())
                          for m, s in summary.items()), ""]
    return "\n".join(lines)


def plot_study(table, out_dir, *, bound: float = RUDDER_BOUND) -> list[str]:
    """Write the study's figures (PNG) into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = table.to_pydict()
    modes = list(dict.fromkeys(d["mode"]))
    status = np.array(d["status"])
    mode = np.array(d["mode"])
    its = np.array(d["iterations"])
    rud = np.array(d["max_abs_rudder"])
    tgt = np.array(d["target"])
    x0 = np.array(d["x0"])
    dist = np.hypot(tgt[:, 0] - x0[:, 0], tgt[:, 1] - x0[:, 1])
    heading = tgt[:, 2]
    conv = status == "converged"
    out_dir = Path(out_dir)
    paths = []

    def save(fig, name):
        p = out_dir / name
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(str(p))

    fig, ax = plt.subplots(figsize=(6, 4))
    hi = max(1, int(its.max()) if its.size else 1)
    bins = np.linspace(0, hi, 40)
    for m in modes:
        ax.hist(its[(mode == m) & conv], bins=bins, alpha=0.6, label=f"{m} (converged)")
    ax.set_xlabel("iterations"), ax.set_ylabel("problems"), ax.legend(), ax.set_title("Iterations to convergence")
    save(fig, "iterations_hist.png")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, x, label in ((axes[0], dist, "target distance [m]"), (axes[1], heading, "target heading [rad]")):
        edges = np.linspace(x.min(), x.max() + 1e-9, 11) if x.size else np.linspace(0, 1, 11)
        centres = 0.5 * (edges[1:] + edges[:-1])
        for m in modes:
            sel = mode == m
            rate = [conv[sel & (x >= a) & (x < b)].mean() if (sel & (x >= a) & (x < b)).any() else np.nan
                    for a, b in zip(edges[:-1], edges[1:])]
            ax.plot(centres, rate, "o-", label=m)
        ax.set_xlabel(label), ax.set_ylabel("success rate"), ax.set_ylim(-0.05, 1.05), ax.legend()
    fig.suptitle("Success rate")
    save(fig, "success_vs_distance_heading.png")

    fig, axes = plt.subplots(1, len(modes), figsize=(5.5 * len(modes), 5), squeeze=False)
    colours = dict(converged="tab:green", max_iter="tab:orange", diverged="tab:red", singular="tab:purple")
    for ax, m in zip(axes[0], modes):
        for s, c in colours.items():
            sel = (mode == m) & (status == s)
            if sel.any():
                ax.scatter(tgt[sel, 1], tgt[sel, 0], s=8, c=c, label=f"{s} ({int(sel.sum())})")
        ax.plot([x0[0, 1]] if len(x0) else [0], [x0[0, 0]] if len(x0) else [0], "k^", ms=9, label="x0")
        ax.set_xlabel("e [m]"), ax.set_ylabel("n [m]"), ax.set_aspect("equal"), ax.set_title(m), ax.legend(fontsize=7)
    save(fig, "targets_outcome.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    top = max(bound * 1.5, float(rud[conv].max()) if conv.any() else bound)
    bins = np.linspace(0, top, 40)
    for m in modes:
        ax.hist(rud[(mode == m) & conv], bins=bins, alpha=0.6, label=m)
    ax.axvline(bound, color="k", ls="--", label=f"bound {bound} rad")
    ax.set_xlabel("max |delta| [rad] (converged)"), ax.set_ylabel("problems"), ax.legend()
    save(fig, "max_rudder_hist.png")
    return paths


# ----------------------------------------------------------------------------- CLI
def add_problem_arguments(p) -> None:
    """Sampler and solver options shared by ``montecarlo``, ``dataset`` and ``warmstart eval``."""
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
    g = p.add_argument_group("solver")
    g.add_argument("--variant", choices=["paper", "son-nomoto"], default="paper")
    g.add_argument("--mode", choices=["single", "priority", "both"], default="both")
    g.add_argument("--max-iter", type=int, default=300)
    g.add_argument("--dt", type=float, default=2.0, help="RK4 step [s] (default 2)")
    g.add_argument("--tol", type=float, default=1e-6)
    g.add_argument("--device", default="cpu")


def configs_from_args(args) -> tuple[SamplerConfig, SolveConfig]:
    """Build and validate the configs (``CLIError`` on bad input)."""
    from .cli import CLIError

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
    if getattr(args, "device", "cpu") != "cpu":
        import torch

        try:
            torch.empty(0, device=args.device)
        except (RuntimeError, ValueError) as exc:
            raise CLIError(f"--device: {args.device!r} is not available ({str(exc).splitlines()[0]})") from None
    try:
        sampler = SamplerConfig(box_n=tuple(box_n), box_e=tuple(box_e), r_min=args.r_min, r_max=args.r_max,
                                heading=tuple(args.heading), T_range=T_range, T_step=T_step,
                                lam0_spread=tuple(args.lam0_spread))
        modes = ("single", "priority") if args.mode == "both" else (args.mode,)
        solver = SolveConfig(variant=args.variant, modes=modes, max_iter=args.max_iter, dt=args.dt, tol=args.tol,
                             device=args.device)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    return sampler, solver


def add_executor_arguments(p) -> None:
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: shards in this process; ray: one Ray task per shard")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (e.g. ray://head:10001 or auto); default: start a local Ray (num_cpus=2)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per shard (default 1)")


def add_parser(sub) -> None:
    p = sub.add_parser("montecarlo", help="Monte Carlo convergence study over random ship problems",
                       description="Sample N problems (see docs/montecarlo.md), solve them in batches and write "
                                   "results.parquet, summary.json, summary.md and figures into --out.")
    p.add_argument("--n", type=int, required=True, help="number of problems")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=256,
                   help="problems per batch/shard; every mode of a problem is in its batch (B = batch-size x modes)")
    p.add_argument("--out", required=True, help="output directory (resumes: finished batches are kept)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    add_problem_arguments(p)
    add_executor_arguments(p)
    p.set_defaults(func=cmd_montecarlo)


def cmd_montecarlo(args) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from . import dataset as ds
    from .cli import CLIError

    if args.n <= 0:
        raise CLIError(f"--n: must be a positive integer, got {args.n}")
    if args.batch_size <= 0:
        raise CLIError(f"--batch-size: must be a positive integer, got {args.batch_size}")
    sampler, solver = configs_from_args(args)
    out = Path(args.out)
    spec = ds.DatasetSpec(sampler=sampler, solver=solver, seed=args.seed, n=args.n, shard_size=args.batch_size)
    t0 = time.perf_counter()
    try:
        ds.build(spec, out / "shards", executor=args.executor, address=args.address, threads=args.threads)
    except (ds.LockedError, ValueError) as exc:
        raise CLIError(str(exc)) from None
    wall = time.perf_counter() - t0
    table = pa.concat_tables([pq.read_table(f) for f in ds.shard_paths(out / "shards", spec.n_shards)])
    atomic_write(out / "results.parquet", lambda tmp: pq.write_table(table, tmp))
    summary = summarize(table)
    meta = json.loads((out / "shards" / "meta.json").read_text())
    solve_time = sum(s["wall_time"] for s in meta["shards"].values())
    config = dict(spec.to_dict(), executor=args.executor, wall_time_this_run=wall, solve_time_all_shards=solve_time)
    atomic_write_text(out / "summary.json", json.dumps(dict(config=config, modes=summary), indent=1))
    atomic_write_text(out / "summary.md", summary_markdown(summary, config=config))
    figs = [] if args.no_plots else plot_study(table, out)
    print(summary_markdown(summary))
    print(f"wrote {out / 'results.parquet'} ({table.num_rows} rows), summary.json, summary.md"
          + (f", {len(figs)} figures" if figs else ""))
    return 0
