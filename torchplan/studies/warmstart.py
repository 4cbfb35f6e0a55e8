"""A learned warm start: a small MLP ``(x0, target, T) -> lam0``.

The planner's update ``lam <- lam - gamma J# e`` contracts the end-point
error by roughly ``(1 - gamma)`` per iteration near the solution, so the
iteration count grows like ``log(||e(lam0)|| / tol) / gamma``: a guess closer
to the solution saves iterations in proportion to the log of the error it
removes.  :class:`WarmStartMLP` regresses the solutions ``lam*`` of a dataset
(:mod:`torchplan.dataset`, converged rows of one mode) on the problem data.

Features ``(10,)``: ``x0 (6)``, ``target (3)`` (heading unwrapped, as the
task compares it), ``T``; inputs and outputs are standardised with the
training set's mean and standard deviation (saved with the weights; constant
features get standard deviation 1).  The checkpoint is a plain dict of tensors
and numbers: ``torch.load(path, weights_only=True)`` loads it.

CLI::

    torchplan warmstart train --data DIR --out model.pt [--mode priority] [--epochs 2000]
    torchplan warmstart eval --model model.pt --n 64 --seed 99 [problem options]
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..atomic import atomic_write

__all__ = ["WarmStartMLP", "features", "TrainResult", "train", "save_model", "load_model", "predict_lam0",
           "evaluate", "iteration_savings"]

N_FEATURES = 10


def features(x0, target, T) -> torch.Tensor:
    """``(N, 10)`` float64 features from x0 ``(N, 6)``, target ``(N, 3)``, T ``(N,)``."""
    x0 = torch.as_tensor(np.asarray(x0), dtype=torch.float64)
    target = torch.as_tensor(np.asarray(target), dtype=torch.float64)
    T = torch.as_tensor(np.asarray(T), dtype=torch.float64).reshape(-1, 1)
    if x0.shape[1:] != (6,) or target.shape[1:] != (3,) or not (len(x0) == len(target) == len(T)):
        raise ValueError(f"features: expected x0 (N, 6), target (N, 3), T (N,), got {tuple(x0.shape)}, "
                         f"{tuple(target.shape)}, {tuple(T.shape)}")
    return torch.cat([x0, target, T], dim=1)


class WarmStartMLP(nn.Module):
    """``lam0 = out_mean + out_std * net((z - in_mean) / in_std)`` with ``net`` an MLP
    (``layers`` hidden layers of width ``hidden``, tanh).  Float64."""

    def __init__(self, *, hidden: int = 64, layers: int = 2, n_in: int = N_FEATURES, n_out: int = 5):
        super().__init__()
        if hidden <= 0 or layers <= 0:
            raise ValueError(f"hidden, layers: must be positive, got {hidden}, {layers}")
        self.hidden, self.layers = hidden, layers
        mods, w = [], n_in
        for _ in range(layers):
            mods += [nn.Linear(w, hidden, dtype=torch.float64), nn.Tanh()]
            w = hidden
        mods.append(nn.Linear(w, n_out, dtype=torch.float64))
        self.net = nn.Sequential(*mods)
        for name, size in (("in_mean", n_in), ("in_std", n_in), ("out_mean", n_out), ("out_std", n_out)):
            self.register_buffer(name, torch.zeros(size, dtype=torch.float64) if "mean" in name
                                 else torch.ones(size, dtype=torch.float64))

    def set_normalisation(self, z: torch.Tensor, lam: torch.Tensor) -> None:
        """Standardise with the statistics of ``z (N, 10)`` and ``lam (N, 5)``."""
        def std(x):
            s = x.std(dim=0, unbiased=False) if len(x) > 1 else torch.zeros(x.shape[1], dtype=x.dtype)
            return torch.where(s > 1e-12 * (1 + x.abs().mean(dim=0)), s, torch.ones_like(s))

        self.in_mean.copy_(z.mean(dim=0)), self.in_std.copy_(std(z))
        self.out_mean.copy_(lam.mean(dim=0)), self.out_std.copy_(std(lam))

    def normalised(self, z: torch.Tensor) -> torch.Tensor:
        """Network output in standardised units ``(N, 5)``."""
        return self.net((z - self.in_mean) / self.in_std)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.out_mean + self.out_std * self.normalised(z)


@dataclass
class TrainResult:
    """Training record: ``loss`` per epoch (training MSE in standardised units),
    ``val_loss`` per epoch (NaN without a validation split), sizes."""

    model: WarmStartMLP
    loss: list
    val_loss: list
    n_train: int
    n_val: int
    wall_time: float


def train(z: torch.Tensor, lam: torch.Tensor, *, hidden: int = 64, layers: int = 2, epochs: int = 2000,
          lr: float = 3e-3, weight_decay: float = 0.0, val_fraction: float = 0.1, seed: int = 0) -> TrainResult:
    """Fit :class:`WarmStartMLP` to ``lam (N, 5)`` from features ``z (N, 10)`` (full-batch Adam).

    ``val_fraction`` of the rows (a seeded random split) is held out for
    ``val_loss``.
    """
    if len(z) != len(lam) or len(z) < 2:
        raise ValueError(f"data: need at least 2 matching rows, got {len(z)} features and {len(lam)} targets")
    if not (0.0 <= val_fraction < 1.0):
        raise ValueError(f"val_fraction: must be in [0, 1), got {val_fraction}")
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(len(z), generator=g)
    n_val = int(round(val_fraction * len(z))) if len(z) >= 10 else 0
    val, tr = perm[:n_val], perm[n_val:]
    torch.manual_seed(seed)
    model = WarmStartMLP(hidden=hidden, layers=layers)
    model.set_normalisation(z[tr], lam[tr])
    target = (lam - model.out_mean) / model.out_std
    opt = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    losses, val_losses = [], []
    t0 = time.perf_counter()
    for _ in range(epochs):
        opt.zero_grad()
        loss = ((model.normalised(z[tr]) - target[tr]) ** 2).mean()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if n_val:
            with torch.no_grad():
                val_losses.append(float(((model.normalised(z[val]) - target[val]) ** 2).mean()))
        else:
            val_losses.append(float("nan"))
    return TrainResult(model=model, loss=losses, val_loss=val_losses, n_train=len(tr), n_val=n_val,
                       wall_time=time.perf_counter() - t0)


def save_model(model: WarmStartMLP, path, *, config: dict | None = None) -> None:
    """Save weights, normalisation statistics and ``config`` (loadable with ``weights_only=True``)."""
    path = Path(path)
    ckpt = dict(format="torchplan.warmstart/1", hidden=model.hidden, layers=model.layers,
                state_dict=model.state_dict(), config=json.dumps(config or {}))
    atomic_write(path, lambda tmp: torch.save(ckpt, tmp))


def load_model(path) -> tuple[WarmStartMLP, dict]:
    """``(model, config)`` from :func:`save_model`'s file (``torch.load(weights_only=True)``)."""
    try:
        ckpt = torch.load(path, weights_only=True, map_location="cpu")
    except FileNotFoundError:
        raise ValueError(f"model: {path} does not exist; train one with `torchplan warmstart train`") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != "torchplan.warmstart/1":
        raise ValueError(f"model: {path} is not a torchplan warm-start checkpoint")
    model = WarmStartMLP(hidden=ckpt["hidden"], layers=ckpt["layers"])
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model, json.loads(ckpt["config"])


def predict_lam0(model: WarmStartMLP, x0, target, T) -> np.ndarray:
    """``(N, 5)`` learned initial guesses."""
    with torch.no_grad():
        return model(features(x0, target, T)).numpy()


def training_data(table, *, mode: str = "priority"):
    """Features and solutions of the converged rows of ``mode`` in a results table."""
    d = table.to_pydict()
    rows = [i for i, (m, s) in enumerate(zip(d["mode"], d["status"])) if m == mode and s == "converged"]
    if not rows:
        raise ValueError(f"data: no converged rows of mode {mode!r}; solve more problems or pick another --mode")
    z = features([d["x0"][i] for i in rows], [d["target"][i] for i in rows], [d["T"][i] for i in rows])
    lam = torch.tensor([d["lam"][i] for i in rows], dtype=torch.float64)
    return z, lam


def evaluate(model: WarmStartMLP, problems, solver, *, mode: str = "priority", seed: int = 0) -> dict:
    """Solve ``problems`` (a :class:`~torchplan.ship.batch.ProblemSet`) from the default and from
    the learned ``lam0`` in one mode; returns per-start statistics and the per-problem iterations.

    ``report["table"]`` is the results table with a ``start`` column
    (``"default"`` or ``"learned"``) after the ``mode`` column.
    """
    import dataclasses as dc

    import pyarrow as pa

    from ..ship.batch import ProblemSet, solve_batch
    from .montecarlo import summarize

    solver = dc.replace(solver, modes=(mode,))
    learned = ProblemSet(problem_id=problems.problem_id, x0=problems.x0, target=problems.target, T=problems.T,
                         lam0=predict_lam0(model, problems.x0, problems.target, problems.T))
    # One batch: the two starts of a problem are solved as ids 2 i (default) and 2 i + 1 (learned).
    both = ProblemSet(problem_id=np.concatenate([2 * problems.problem_id, 2 * problems.problem_id + 1]),
                      x0=np.concatenate([problems.x0, learned.x0]), target=np.concatenate([problems.target, learned.target]),
                      T=np.concatenate([problems.T, learned.T]), lam0=np.concatenate([problems.lam0, learned.lam0]))
    t0 = time.perf_counter()
    table = solve_batch(both, solver, seed=seed).table
    wall = time.perf_counter() - t0
    d = table.to_pydict()
    start = ["learned" if pid % 2 else "default" for pid in d["problem_id"]]
    table = table.add_column(table.schema.get_field_index("mode") + 1, "start", pa.array(start))
    table = table.set_column(0, "problem_id", pa.array([pid // 2 for pid in d["problem_id"]], pa.int64()))
    return dict(mode=mode, n=len(problems), wall_time=wall, starts=summarize(table, by="start"),
                **iteration_savings(table), table=table)


def iteration_savings(table) -> dict:
    """Iterations saved by the learned start on the problems that converged from both starts.

    ``table``: a results table with ``problem_id``, ``start`` (``"default"`` / ``"learned"``, one
    row of each per problem, in any order), ``status`` and ``iterations``.  For each such problem
    ``i`` the saving is ``s_i = it_default(i) - it_learned(i)`` (negative: the learned start cost
    iterations); returns ``both_converged`` (their number) and
    ``iteration_reduction_both_converged = {mean s_i, median s_i, mean s_i / max(it_default(i), 1)}``
    (NaN without such problems).
    """
    d = table.to_pydict()
    rows = {}
    for pid, start, status, it in zip(d["problem_id"], d["start"], d["status"], d["iterations"]):
        if (pid, start) in rows:
            raise ValueError(f"table: problem {pid} has two rows of start {start!r}")
        rows[(pid, start)] = (status == "converged", int(it))
    pids = sorted({pid for pid, _ in rows})
    both = [p for p in pids if rows.get((p, "default"), (False,))[0] and rows.get((p, "learned"), (False,))[0]]
    default = np.array([rows[(p, "default")][1] for p in both], dtype=np.float64)
    red = default - np.array([rows[(p, "learned")][1] for p in both], dtype=np.float64)
    nan = float("nan")
    return dict(both_converged=len(both),
                iteration_reduction_both_converged=dict(
                    mean=float(red.mean()) if red.size else nan,
                    median=float(np.median(red)) if red.size else nan,
                    mean_relative=float((red / np.maximum(default, 1)).mean()) if red.size else nan))


def eval_markdown(report: dict) -> str:
    lines = [f"Warm start vs default lam0 ({report['n']} held-out problems, mode {report['mode']})", "",
             "| start | success | 95 % Wilson | converged | max_iter | diverged | singular | iter median | iter mean | iter p90 |",
             "|" + "---|" * 10]
    for s in ("default", "learned"):
        st = report["starts"][s]
        c, it = st["status_counts"], st["iterations_converged"]
        lo, hi = st["success_rate_wilson95"]
        f = lambda k: f"{it[k]:.1f}" if k in it else "-"  # noqa: E731
        lines.append(f"| {s} | {st['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | {c['converged']} | {c['max_iter']} | "
                     f"{c['diverged']} | {c['singular']} | {f('median')} | {f('mean')} | {f('p90')} |")
    r = report["iteration_reduction_both_converged"]
    lines += ["", f"Converged from both starts: {report['both_converged']}; iterations saved by the learned start: "
                  f"mean {r['mean']:.1f}, median {r['median']:.1f} ({100 * r['mean_relative']:.1f} % of the default's)."]
    return "\n".join(lines)
