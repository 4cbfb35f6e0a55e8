"""Random container-ship problems for Monte Carlo studies and datasets.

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
  problems of one ``T`` in one batch because a planner batch takes one ``T``);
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
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..ship.batch import ProblemSet
from ..ship.problem import PAPER

__all__ = ["SamplerConfig", "ProblemSet", "sample_problems", "problem_ids_of_shard"]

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

    x0: tuple = PAPER["x0"]
    box_n: tuple = (-4500.0, 4500.0)
    box_e: tuple = (-4500.0, 4500.0)
    r_min: float = 2000.0
    r_max: float = 4500.0
    heading: tuple = (-math.pi, math.pi)
    T_range: tuple = (1500.0, 1500.0)
    T_step: float = 0.0
    lam0_nominal: tuple = PAPER["lam0"]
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


