"""Warm starts: a small MLP ``(x0, target, T) -> lam0`` and a nearest-neighbour lookup in a dataset.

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

:class:`NearestNeighbourWarmStart` looks the problem up in a dataset instead:
the inverse-distance weighted mean of the solutions of the ``k`` nearest solved
problems in a normalised feature space (the target relative to the start, in
the start's body frame, and ``T``); ``k = 1`` is the dataset's solution nearest
in target space.  ``first_order=True`` moves each neighbour's solution by the
minimum-norm (column-scaled) Gauss-Newton correction ``S (J S)^+ (y_d - y)``
computed once per dataset row at its solution, so the guess is accurate to
second order in the distance to the neighbour (an offline cost: one
rollout + Jacobian per dataset row, no evaluation per query).

Both have ``predict(x0, target, T) -> lam0 (N, 5)``; :func:`predict_lam0`,
:func:`evaluate` and :func:`compare_starts` take either.

CLI::

    torchplan warmstart train --data DIR --out model.pt [--mode priority] [--epochs 2000]
    torchplan warmstart eval --model model.pt --n 64 --seed 99 [problem options]
    torchplan warmstart eval --method nearest --data DIR [--k 1] [--first-order] --n 64 [problem options]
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

__all__ = ["WarmStartMLP", "NearestNeighbourWarmStart", "relative_features", "features", "TrainResult", "train",
           "save_model", "load_model", "predict_lam0", "evaluate", "compare_starts", "iteration_savings",
           "evaluation_savings", "training_data", "solved_rows", "WARM_START_METHODS"]

#: the warm starts of ``torchplan warmstart eval --method``
WARM_START_METHODS = ("mlp", "knn", "nearest")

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

    def predict(self, x0, target, T) -> np.ndarray:
        """``(N, 5)`` initial guesses for x0 ``(N, 6)``, target ``(N, 3)``, T ``(N,)``."""
        with torch.no_grad():
            return self(features(x0, target, T)).numpy()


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
    except IsADirectoryError:
        raise ValueError(f"model: {path} is a folder, not a model file; a dataset is looked up with "
                         "--method knn or nearest") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != "torchplan.warmstart/1":
        raise ValueError(f"model: {path} is not a torchplan warm-start checkpoint")
    model = WarmStartMLP(hidden=ckpt["hidden"], layers=ckpt["layers"])
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model, json.loads(ckpt["config"])


def predict_lam0(model, x0, target, T) -> np.ndarray:
    """``(N, 5)`` initial guesses of a warm start (:class:`WarmStartMLP` or :class:`NearestNeighbourWarmStart`)."""
    return model.predict(x0, target, T)


def relative_features(x0, target, T) -> np.ndarray:
    """``(N, 4)``: the target relative to the start in the start's body frame and the horizon,
    ``(dn_b, de_b, dphi, T)`` with ``dn_b = cos(psi0) dn + sin(psi0) de``, ``de_b = -sin(psi0) dn +
    cos(psi0) de``, ``(dn, de) = target[:2] - x0[:2]``, ``dphi = target[2] - psi0`` (not wrapped: the
    end-point task compares headings unwrapped) and ``psi0 = x0[2]``.

    The ship's equations are invariant under rigid motions of the plane (``n, e, phi`` enter only
    through the kinematics), so two problems with the same features and the same start velocities
    ``x0[3:]`` have the same solutions.
    """
    x0, target = np.asarray(x0, dtype=np.float64), np.asarray(target, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64).reshape(-1)
    if x0.ndim != 2 or x0.shape[1] != 6 or target.shape != (len(x0), 3) or T.shape != (len(x0),):
        raise ValueError(f"x0, target, T: expected (N, 6), (N, 3), (N,), got {x0.shape}, {target.shape}, {T.shape}")
    c, s = np.cos(x0[:, 2]), np.sin(x0[:, 2])
    dn, de = target[:, 0] - x0[:, 0], target[:, 1] - x0[:, 1]
    return np.column_stack([c * dn + s * de, -s * dn + c * de, target[:, 2] - x0[:, 2], T])


def _in_frame_of(x0_from, target, x0_to) -> np.ndarray:
    """``(N, 3)``: ``target``, given relative to the starts ``x0_from``, moved rigidly to the starts ``x0_to``."""
    b = relative_features(x0_from, target, np.zeros(len(target)))[:, :3]
    c, s = np.cos(x0_to[:, 2]), np.sin(x0_to[:, 2])
    return np.column_stack([x0_to[:, 0] + c * b[:, 0] - s * b[:, 1], x0_to[:, 1] + s * b[:, 0] + c * b[:, 1],
                            x0_to[:, 2] + b[:, 2]])


class NearestNeighbourWarmStart:
    """``lam0`` = inverse-distance weighted mean of the solutions of the ``k`` nearest solved problems.

    Distances are Euclidean in the :func:`relative_features` divided by their standard deviation
    over the dataset (a constant feature, such as ``T`` of a one-horizon dataset, keeps scale 1, so a
    query with another ``T`` is far from every row); weights ``w_j = 1 / d_j`` normalised to sum 1
    (a query that coincides with dataset rows gets the mean of those rows).  ``k = 1``: the
    solution of the nearest problem.  The dataset's start velocities ``x0[3:]`` are not features:
    the lookup assumes the queries share them (the Monte Carlo distribution does).

    first_order: add to every neighbour's solution ``lam_j`` the column-scaled minimum-norm
    Gauss-Newton step ``S_j (J_j S_j)^+ (y_d - y_j)``, ``J_j`` the end-point Jacobian at ``lam_j``,
    ``y_j`` its end point, ``S_j = diag(1 / ||J_j[:, i]||)`` and ``y_d`` the query's target moved to
    the neighbour's start; the Jacobians are computed once, in :meth:`from_table` (``solver``
    gives the ship variant and the integrator).

    Arrays: x0 ``(M, 6)``, target ``(M, 3)``, T ``(M,)``, lam ``(M, d)``; with first_order also
    ``y (M, 3)`` (end points of ``lam``) and ``J (M, 3, d)``.
    """

    def __init__(self, x0, target, T, lam, *, k: int = 8, first_order: bool = False, y=None, J=None):
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"k: expected a positive integer number of neighbours, got {k!r}")
        self.x0 = np.asarray(x0, dtype=np.float64)
        self.target = np.asarray(target, dtype=np.float64)
        self.lam = np.asarray(lam, dtype=np.float64)
        z = relative_features(self.x0, self.target, T)
        if self.lam.ndim != 2 or len(self.lam) != len(z):
            raise ValueError(f"lam: expected ({len(z)}, d) solutions, one per dataset row, got {self.lam.shape}")
        if len(z) == 0:
            raise ValueError("data: no solved problems to look up; solve a dataset first (torchplan dataset)")
        self.k = int(min(k, len(z)))
        self.first_order = bool(first_order)
        if self.first_order:
            if y is None or J is None:
                raise ValueError("J: first_order needs the end points y and Jacobians J of the dataset solutions; "
                                 "build it with NearestNeighbourWarmStart.from_table(..., first_order=True, solver=...)")
            self.y = np.asarray(y, dtype=np.float64)
            self.J = np.asarray(J, dtype=np.float64)
            if self.y.shape != (len(z), 3) or self.J.shape != (len(z), 3, self.lam.shape[1]):
                raise ValueError(f"y, J: expected ({len(z)}, 3) and ({len(z)}, 3, {self.lam.shape[1]}), "
                                 f"got {self.y.shape} and {self.J.shape}")
        self.mean = z.mean(axis=0)
        sd = z.std(axis=0)
        self.scale = np.where(sd > 1e-12 * (1.0 + np.abs(self.mean)), sd, 1.0)
        self._z = torch.as_tensor((z - self.mean) / self.scale)

    def __len__(self) -> int:
        return len(self.lam)

    def __repr__(self) -> str:
        return f"NearestNeighbourWarmStart({len(self)} solutions, k={self.k}, first_order={self.first_order})"

    @classmethod
    def from_table(cls, table, *, mode: str = "priority", k: int = 8, first_order: bool = False, solver=None,
                   variant: str | None = None) -> "NearestNeighbourWarmStart":
        """From the converged rows of ``mode`` in a results table (a dataset, a Monte Carlo study).

        variant: keep the rows of this ship variant (``None``: the table must hold one variant, or
        ``solver.variant`` when a solver is given).  first_order needs ``solver``
        (a :class:`~torchplan.ship.batch.SolveConfig`: variant, ``dt``, backend) to compute the
        Jacobians at the solutions.
        """
        if first_order and solver is None:
            raise ValueError("solver: first_order=True needs the SolveConfig (variant, dt) the Jacobians are computed with")
        if variant is None and solver is not None:
            variant = solver.variant
        d = solved_rows(table, mode=mode, variant=variant)
        y = J = None
        if first_order:
            y, J = _endpoint_jacobians(d["x0"], d["lam"], d["T"], solver)
        return cls(d["x0"], d["target"], d["T"], d["lam"], k=k, first_order=first_order, y=y, J=J)

    def neighbours(self, x0, target, T) -> tuple[np.ndarray, np.ndarray]:
        """``(index (N, k), distance (N, k))`` of the nearest dataset rows, nearest first."""
        q = torch.as_tensor((relative_features(x0, target, T) - self.mean) / self.scale)
        idx, dist = [], []
        for lo in range(0, len(q), 2048):  # bounded memory: (2048, M) distances at a time
            # exact differences, not the |a|^2 + |b|^2 - 2 a.b shortcut: a query on a dataset row gets distance 0
            dd = torch.cdist(q[lo:lo + 2048], self._z, compute_mode="donot_use_mm_for_euclid_dist")
            v, i = torch.topk(dd, self.k, dim=1, largest=False, sorted=True)
            idx.append(i), dist.append(v)
        return torch.cat(idx).numpy(), torch.cat(dist).numpy()

    def predict(self, x0, target, T) -> np.ndarray:
        """``(N, d)`` initial guesses for x0 ``(N, 6)``, target ``(N, 3)``, T ``(N,)``."""
        x0, target = np.asarray(x0, dtype=np.float64), np.asarray(target, dtype=np.float64)
        idx, dist = self.neighbours(x0, target, T)
        exact = dist <= 1e-12
        w = np.where(exact.any(axis=1, keepdims=True), exact.astype(np.float64), 1.0 / np.maximum(dist, 1e-300))
        w /= w.sum(axis=1, keepdims=True)
        guess = self.lam[idx]  # (N, k, d)
        if self.first_order:
            N, k = idx.shape
            flat = idx.reshape(-1)
            y_d = _in_frame_of(np.repeat(x0, k, axis=0), np.repeat(target, k, axis=0), self.x0[flat])
            guess = guess + _scaled_gauss_newton(self.J[flat], y_d - self.y[flat]).reshape(N, k, -1)
        return (w[:, :, None] * guess).sum(axis=1)


def _scaled_gauss_newton(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``(N, d)``: ``S (J S)^+ r`` with ``S = diag(1 / ||J[:, i]||)`` (zero columns keep scale 1)."""
    J = torch.as_tensor(J)
    s = J.norm(dim=1)
    s = torch.where(s > 0, 1.0 / s, torch.ones_like(s))  # (N, d)
    step = torch.linalg.pinv(J * s[:, None, :]) @ torch.as_tensor(r)[:, :, None]
    return (s * step[:, :, 0]).numpy()


def _endpoint_jacobians(x0, lam, T, solver) -> tuple[np.ndarray, np.ndarray]:
    """End points ``(M, 3)`` and Jacobians ``(M, 3, d)`` of the solutions ``lam`` (one batch per ``T``)."""
    from ..jacobian import endpoint_jacobian
    from ..ship.problem import ShipProblem

    T = np.asarray(T, dtype=np.float64)
    y, J = np.empty((len(lam), 3)), np.empty((len(lam), 3, lam.shape[1]))
    for t in sorted(set(T.tolist())):
        sel = T == t
        prob = ShipProblem(variant=solver.variant, T=float(t), omega=solver.omega)
        ev = endpoint_jacobian(prob.system, prob.basis, torch.as_tensor(x0[sel]), torch.as_tensor(lam[sel]), float(t),
                               method=solver.jacobian, integrator=solver.integrator())
        y[sel], J[sel] = ev.y.numpy(), ev.J.numpy()
    return y, J


def solved_rows(table, *, mode: str = "priority", variant: str | None = None) -> dict:
    """``x0 (M, 6), target (M, 3), T (M,), lam (M, d)`` of the converged rows of ``mode`` in a results table.

    variant: keep only this ship variant's rows; ``None`` requires the table to hold one variant
    (solutions of different ships must not be mixed).
    """
    d = table.to_pydict()
    if variant is None and "variant" in d and len(set(d["variant"])) > 1:
        raise ValueError(f"variant: the data holds the ship variants {sorted(set(d['variant']))}; "
                         "pick one (--variant)")
    keep = [i for i, (m, s) in enumerate(zip(d["mode"], d["status"]))
            if m == mode and s == "converged" and (variant is None or d["variant"][i] == variant)]
    if not keep:
        raise ValueError(f"data: no converged rows of mode {mode!r}"
                         + (f" and variant {variant!r}" if variant else "")
                         + "; solve more problems or pick another --mode")
    return dict(x0=np.array([d["x0"][i] for i in keep]), target=np.array([d["target"][i] for i in keep]),
                T=np.array([d["T"][i] for i in keep], dtype=np.float64), lam=np.array([d["lam"][i] for i in keep]))


def training_data(table, *, mode: str = "priority", variant: str | None = None):
    """Features ``(M, 10)`` and solutions ``(M, 5)`` of the converged rows of ``mode`` in a results table."""
    d = solved_rows(table, mode=mode, variant=variant)
    return features(d["x0"], d["target"], d["T"]), torch.as_tensor(d["lam"])


def compare_starts(starts: dict, problems, solver, *, mode: str = "priority", seed: int = 0,
                   reference: str = "default") -> dict:
    """Solve ``problems`` (a :class:`~torchplan.ship.batch.ProblemSet`) in one mode from several
    initial guesses, all in ONE planner batch, and compare each with ``reference``.

    starts: ``{name: lam0 (N, d)}`` (``problems.lam0`` is the usual reference).  Returns
    ``mode, n, wall_time``, ``starts`` (:func:`~torchplan.studies.montecarlo.summarize` per start),
    ``paired`` (per start other than ``reference``: :func:`evaluation_savings` against it) and
    ``table`` (the results table with a ``start`` column after ``mode``; ``problem_id`` as in
    ``problems``).
    """
    import dataclasses as dc

    import pyarrow as pa

    from ..ship.batch import ProblemSet, solve_batch
    from .montecarlo import summarize

    names = list(starts)
    if reference not in starts:
        raise ValueError(f"reference: {reference!r} is not one of the starts {names}")
    N, S = len(problems), len(names)
    guesses = []
    for name in names:
        g = np.asarray(starts[name], dtype=np.float64)
        if g.shape != problems.lam0.shape:
            raise ValueError(f"starts: {name!r} has shape {g.shape}, expected {problems.lam0.shape} (one lam0 per problem)")
        if not np.isfinite(g).all():
            bad = np.flatnonzero(~np.isfinite(g).all(axis=1))
            raise ValueError(f"starts: {name!r} has non-finite guesses for problems {problems.problem_id[bad][:5].tolist()}")
        guesses.append(g)
    solver = dc.replace(solver, modes=(mode,))
    # One batch: start j of problem i is solved under the id S * i + j.
    rep = lambda a: np.concatenate([a] * S)  # noqa: E731
    both = ProblemSet(problem_id=np.concatenate([S * problems.problem_id + j for j in range(S)]), x0=rep(problems.x0),
                      target=rep(problems.target), T=rep(problems.T), lam0=np.concatenate(guesses))
    t0 = time.perf_counter()
    table = solve_batch(both, solver, seed=seed).table
    wall = time.perf_counter() - t0
    d = table.to_pydict()
    table = table.add_column(table.schema.get_field_index("mode") + 1, "start",
                             pa.array([names[pid % S] for pid in d["problem_id"]]))
    table = table.set_column(0, "problem_id", pa.array([pid // S for pid in d["problem_id"]], pa.int64()))
    paired = {name: evaluation_savings(table, start=name, reference=reference) for name in names if name != reference}
    return dict(mode=mode, n=N, wall_time=wall, starts=summarize(table, by="start"), paired=paired, table=table)


def evaluate(model, problems, solver, *, mode: str = "priority", seed: int = 0) -> dict:
    """Solve ``problems`` (a :class:`~torchplan.ship.batch.ProblemSet`) from the default and from
    the warm start's ``lam0`` (``model``: a :class:`WarmStartMLP` or a
    :class:`NearestNeighbourWarmStart`) in one mode, in one batch; returns per-start statistics,
    the iterations saved (:func:`iteration_savings`) and the paired comparison
    (:func:`evaluation_savings`, key ``paired``).

    ``report["table"]`` is the results table with a ``start`` column
    (``"default"`` or ``"learned"``) after the ``mode`` column.
    """
    rep = compare_starts(dict(default=problems.lam0, learned=predict_lam0(model, problems.x0, problems.target, problems.T)),
                         problems, solver, mode=mode, seed=seed)
    paired = rep.pop("paired")["learned"]
    return dict(rep, **iteration_savings(rep["table"]), paired=paired)


def _paired_rows(table, start: str, reference: str, column: str):
    d = table.to_pydict()
    rows = {}
    for pid, st, status, v in zip(d["problem_id"], d["start"], d["status"], d[column]):
        if st not in (start, reference):
            continue
        if (pid, st) in rows:
            raise ValueError(f"table: problem {pid} has two rows of start {st!r}")
        rows[(pid, st)] = (status == "converged", int(v))
    pids = sorted({pid for pid, _ in rows})
    return rows, pids


def iteration_savings(table, *, start: str = "learned", reference: str = "default") -> dict:
    """Iterations saved by ``start`` on the problems that converged from both starts.

    ``table``: a results table with ``problem_id``, ``start`` (``"default"`` / ``"learned"``, one
    row of each per problem, in any order), ``status`` and ``iterations``.  For each such problem
    ``i`` the saving is ``s_i = it_default(i) - it_learned(i)`` (negative: the learned start cost
    iterations); returns ``both_converged`` (their number) and
    ``iteration_reduction_both_converged = {mean s_i, median s_i, mean s_i / max(it_default(i), 1)}``
    (NaN without such problems).
    """
    rows, pids = _paired_rows(table, start, reference, "iterations")
    both = [p for p in pids if rows.get((p, reference), (False,))[0] and rows.get((p, start), (False,))[0]]
    default = np.array([rows[(p, reference)][1] for p in both], dtype=np.float64)
    red = default - np.array([rows[(p, start)][1] for p in both], dtype=np.float64)
    nan = float("nan")
    return dict(both_converged=len(both),
                iteration_reduction_both_converged=dict(
                    mean=float(red.mean()) if red.size else nan,
                    median=float(np.median(red)) if red.size else nan,
                    mean_relative=float((red / np.maximum(default, 1)).mean()) if red.size else nan))


def evaluation_savings(table, *, start: str = "learned", reference: str = "default", confidence: float = 0.95) -> dict:
    """``start`` against ``reference`` on the same problems (paired by ``problem_id``).

    Returns ``n`` (problems with both rows), ``success_difference`` ``{difference, low, high}``: the
    success rate of ``start`` minus that of ``reference`` with Newcombe's paired score interval
    (:func:`~torchplan.studies.summary.paired_difference_interval`), the paired counts
    ``both / only_start / only_reference / neither``, and over the ``both_converged`` problems the
    end-point evaluations saved, ``r_i = 1 - ev_start(i) / ev_reference(i)``:
    ``evaluations_saved = {median r_i, mean r_i, mean ev_reference - ev_start, ratio of the medians
    1 - median ev_start / median ev_reference}`` (NaN without such problems).
    """
    from .summary import paired_difference_interval

    rows, pids = _paired_rows(table, start, reference, "evaluations")
    paired = [p for p in pids if (p, start) in rows and (p, reference) in rows]
    ok_s = np.array([rows[(p, start)][0] for p in paired], dtype=bool)
    ok_r = np.array([rows[(p, reference)][0] for p in paired], dtype=bool)
    counts = dict(both=int((ok_s & ok_r).sum()), only_start=int((ok_s & ~ok_r).sum()),
                  only_reference=int((~ok_s & ok_r).sum()), neither=int((~ok_s & ~ok_r).sum()))
    diff, lo, hi = paired_difference_interval(counts["both"], counts["only_start"], counts["only_reference"],
                                              counts["neither"], confidence=confidence)
    both = [p for p, a, b in zip(paired, ok_s, ok_r) if a and b]
    ev_r = np.array([rows[(p, reference)][1] for p in both], dtype=np.float64)
    ev_s = np.array([rows[(p, start)][1] for p in both], dtype=np.float64)
    r = 1.0 - ev_s / np.maximum(ev_r, 1.0)
    nan = float("nan")
    return dict(n=len(paired), counts=counts, both_converged=len(both),
                success_difference=dict(difference=diff, low=lo, high=hi, confidence=confidence,
                                        interval="Newcombe paired score (hybrid Wilson)"),
                evaluations_saved=dict(
                    median_relative=float(np.median(r)) if r.size else nan,
                    mean_relative=float(r.mean()) if r.size else nan,
                    mean=float((ev_r - ev_s).mean()) if r.size else nan,
                    ratio_of_medians=float(1.0 - np.median(ev_s) / np.median(ev_r)) if r.size else nan))


def eval_markdown(report: dict) -> str:
    lines = [f"Warm start vs default lam0 ({report['n']} held-out problems, mode {report['mode']})", "",
             "| start | success | 95 % Wilson | converged | max_iter | diverged | singular | iter median | iter mean | iter p90 "
             "| evaluations median | evaluations p90 |",
             "|" + "---|" * 12]
    for s in ("default", "learned"):
        st = report["starts"][s]
        c, it, ev = st["status_counts"], st["iterations_converged"], st.get("evaluations_converged", {})
        lo, hi = st["success_rate_wilson95"]
        f = lambda d, k: f"{d[k]:.1f}" if k in d else "-"  # noqa: E731
        lines.append(f"| {s} | {st['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | {c['converged']} | {c['max_iter']} | "
                     f"{c['diverged']} | {c['singular']} | {f(it, 'median')} | {f(it, 'mean')} | {f(it, 'p90')} | "
                     f"{f(ev, 'median')} | {f(ev, 'p90')} |")
    r = report["iteration_reduction_both_converged"]
    lines += ["", f"Converged from both starts: {report['both_converged']}; iterations saved by the learned start: "
                  f"mean {r['mean']:.1f}, median {r['median']:.1f} ({100 * r['mean_relative']:.1f} % of the default's)."]
    if "paired" in report:
        p = report["paired"]
        sd, e = p["success_difference"], p["evaluations_saved"]
        lines.append(f"Success rate learned - default: {sd['difference']:+.3f}, {100 * sd['confidence']:.0f} % "
                     f"{sd['interval']} interval [{sd['low']:+.3f}, {sd['high']:+.3f}]; end-point evaluations saved "
                     f"(both converged): median {100 * e['median_relative']:.1f} %, mean {100 * e['mean_relative']:.1f} %.")
    return "\n".join(lines)
