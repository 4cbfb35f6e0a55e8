"""The learned warm start (:mod:`torchplan.studies.warmstart`): :class:`WarmStartMLP`
``(x0, target, T) -> lam0``, its :func:`features`, :func:`train`, the checkpoint
(:func:`save_model`, :func:`load_model`) and the :func:`training_data` of a results table.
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
from .warmstart_nearest import solved_rows

__all__ = ["WarmStartMLP", "features", "TrainResult", "train", "save_model", "load_model", "training_data",
           "TARGET_COLUMNS"]

N_FEATURES = 10
#: the target's columns among the :func:`features`
TARGET_COLUMNS = [6, 7, 8]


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

    def normalised_with_tangents(self, z: torch.Tensor, cols) -> tuple[torch.Tensor, torch.Tensor]:
        """``(out (N, 5), d out / d z_n[:, cols] (N, 5, k))`` in standardised units: forward-mode through the
        layers along the standardised inputs ``cols`` (``k`` indices), differentiable in the weights."""
        h = (z - self.in_mean) / self.in_std
        k = len(cols)
        t = torch.zeros(z.shape[0], k, z.shape[1], dtype=z.dtype, device=z.device)  # (N, k, n_in)
        t[:, torch.arange(k, device=z.device), torch.as_tensor(cols, device=z.device)] = 1.0
        for mod in self.net:
            if isinstance(mod, nn.Linear):
                h, t = mod(h), t @ mod.weight.T
            else:  # tanh
                h = mod(h)
                t = t * (1.0 - h * h)[:, None, :]
        return h, t.transpose(1, 2)

    def target_jacobian(self, z: torch.Tensor) -> torch.Tensor:
        """``(N, 5, 3)``: ``d lam0 / d target`` of the guesses at the features ``z (N, 10)``."""
        with torch.no_grad():
            _, t = self.normalised_with_tangents(z, TARGET_COLUMNS)
            return self.out_std[None, :, None] * t / self.in_std[TARGET_COLUMNS][None, None, :]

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
          lr: float = 3e-3, weight_decay: float = 0.0, val_fraction: float = 0.1, seed: int = 0,
          jacobian: torch.Tensor | None = None, sobolev: float = 1.0) -> TrainResult:
    """Fit :class:`WarmStartMLP` to ``lam (N, 5)`` from features ``z (N, 10)`` (full-batch Adam).

    ``val_fraction`` of the rows (a seeded random split) is held out for
    ``val_loss``.  ``jacobian (N, 5, 3)``: ``dlam*/d target`` of the solutions (their sensitivities,
    :meth:`~torchplan.result.PlanResult.sensitivity`); the loss then adds ``sobolev`` times the mean squared
    error of the network's own ``d lam0 / d target`` against it, both in standardised units (Sobolev
    training).  ``loss`` and ``val_loss`` stay the value error alone.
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
    if jacobian is not None:
        if tuple(jacobian.shape) != (len(z), lam.shape[1], 3):
            raise ValueError(f"jacobian: expected ({len(z)}, {lam.shape[1]}, 3), got {tuple(jacobian.shape)}")
        dtarget = (jacobian * model.in_std[TARGET_COLUMNS][None, None, :] / model.out_std[None, :, None])[tr]
        good = torch.isfinite(dtarget).flatten(1).all(dim=1)
    opt = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    losses, val_losses = [], []
    t0 = time.perf_counter()
    for _ in range(epochs):
        opt.zero_grad()
        if jacobian is None:
            loss = ((model.normalised(z[tr]) - target[tr]) ** 2).mean()
            total = loss
        else:
            out, dout = model.normalised_with_tangents(z[tr], TARGET_COLUMNS)
            loss = ((out - target[tr]) ** 2).mean()
            total = loss + sobolev * ((dout[good] - dtarget[good]) ** 2).mean()
        total.backward()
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


def training_data(table, *, mode: str = "priority", variant: str | None = None):
    """Features ``(M, 10)`` and solutions ``(M, 5)`` of the converged rows of ``mode`` in a results table."""
    d = solved_rows(table, mode=mode, variant=variant)
    return features(d["x0"], d["target"], d["T"]), torch.as_tensor(d["lam"])
