"""Shared test helpers."""
import math

import torch

import torchplan as tp


class ChainIntegrator(tp.AffineSystem):
    """``x1' = u``, ``x2' = x1``, output the state: with a constant ``u = c`` from rest,
    ``x(T) = (c T, c T^2 / 2)``."""

    n, m, r = 2, 1, 2

    def rhs(self, x, u, ops):
        return (u[0], x[0])

    def h(self, x):
        return x

    def output_jacobian(self, x):
        return torch.eye(2, dtype=x.dtype).expand(x.shape[0], 2, 2).clone()


class DoubleIntegrator(tp.AffineSystem):
    """``p' = v``, ``v' = u``, output ``p``: with a polynomial ``u`` of degree 2 the route is a quartic,
    which RK4 integrates exactly."""

    n, m, r = 2, 1, 1

    def rhs(self, x, u, ops):
        return (x[1], u[0])

    def h(self, x):
        return x[:, :1]


def ship_batch(B=1, dtype=torch.float64):
    x0 = torch.tensor([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], dtype=dtype).repeat(B, 1)
    lam = torch.tensor([3e5, 0.0, 0.1, 0.0, 0.0], dtype=dtype).repeat(B, 1)
    return x0, lam


def paper_target():
    return [2000.0, 3500.0, -2.0 * math.pi / 3.0]


def central_fd_jacobian(fun, lam, rel=1e-5, abs_=1e-6):
    """Central differences of ``fun: (K, d) -> (K, r)`` at ``lam (d,)``, all 2d points in one batch.

    Returns ``(r, d)``.  Steps ``h_j = rel * |lam_j| + abs_``.
    """
    d = lam.numel()
    h = rel * lam.abs() + abs_
    E = torch.diag(h)
    pts = torch.cat([lam + E, lam - E], dim=0)  # (2d, d)
    vals = fun(pts)
    return ((vals[:d] - vals[d:]) / (2 * h[:, None])).T


def table_without_wall_time(table):
    """A pyarrow table's contents without ``batch_wall_time``, NaN made comparable (NaN != NaN)."""
    def fix(v):
        if isinstance(v, float) and math.isnan(v):
            return "nan"
        return [fix(x) for x in v] if isinstance(v, list) else v

    return {c: fix(v) for c, v in table.drop_columns(["batch_wall_time"]).to_pydict().items()}


def bind(task, ctx, batch_size=None):
    """``task`` bound to the system, basis, horizon, dtype and device of a :class:`~torchplan.tasks.TaskContext`."""
    return task.bind(ctx.system, ctx.basis, ctx.T, batch_size=batch_size or ctx.lam.shape[0], dtype=ctx.lam.dtype,
                     device=ctx.lam.device)


def rel(a, b) -> float:
    """``max |a - b| / max |b|`` (relative difference of two tensors)."""
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-300)).item()


def perturbed_ship_batch(B=3, seed=0, dtype=torch.float64):
    """``(x0 (B, 6), lam (B, 5))``: the paper's start and guess with seeded perturbations of heading, speeds and lam."""
    g = torch.Generator().manual_seed(seed)
    x0 = torch.tensor([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], dtype=dtype).repeat(B, 1)
    x0[:, 2:] += 0.05 * torch.randn(B, 4, generator=g, dtype=dtype)
    lam = torch.tensor([3e5, 0.0, 0.1, 0.0, 0.0], dtype=dtype) + torch.randn(B, 5, generator=g, dtype=dtype) * torch.tensor(
        [2e4, 0.05, 0.05, 0.05, 0.05], dtype=dtype)
    return x0, lam


def reachable_unicycle_problem(B, seed, *, T, integrator):
    """``(basis, x0, target, lam0)``: unicycle problems whose targets are end points of random controls."""
    from torchplan.testing.problems import UNICYCLE_LAM0, reachable_unicycle

    basis, x0, _, target = reachable_unicycle(B, seed, T=T, integrator=integrator)
    return basis, x0, target, torch.tensor(UNICYCLE_LAM0, dtype=torch.float64)


def small_sampler():
    """Short, nearby ship problems: T = 300 s (60 RK4 steps of 5 s); the ship's free run ends near (991, 19)."""
    from torchplan.studies.sampling import SamplerConfig

    return SamplerConfig(r_min=0.0, r_max=2000.0, box_n=(950.0, 1030.0), box_e=(-30.0, 70.0), heading=(-0.2, 0.2),
                         T_range=(300.0, 300.0))
