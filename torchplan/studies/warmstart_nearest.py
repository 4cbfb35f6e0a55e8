"""The lookup warm start (:mod:`torchplan.studies.warmstart`): :class:`NearestNeighbourWarmStart`
over the :func:`solved_rows` of a results table, in the :func:`relative_features` of a problem.
"""
from __future__ import annotations

import numpy as np
import torch

from ..ship.batch import SENSITIVITY_COLUMN

__all__ = ["NearestNeighbourWarmStart", "relative_features", "solved_rows"]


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

    sensitivity: add instead ``S_j (y_d - y_d,j)``, ``S_j = dlam*/d y_d`` the sensitivity of the neighbour's
    plan (:meth:`~torchplan.result.PlanResult.sensitivity`: in priority mode the prioritised one, which keeps
    the energy stationary on the solution set), ``y_d,j`` its target; read from the table's ``sensitivity``
    column where it has one (``torchplan dataset --sensitivity``), else computed once per row in
    :meth:`from_table` (rows without one are left out of the lookup).

    Arrays: x0 ``(M, 6)``, target ``(M, 3)``, T ``(M,)``, lam ``(M, d)``; with first_order also
    ``y (M, 3)`` (end points of ``lam``) and ``J (M, 3, d)``; with sensitivity ``S (M, d, 3)``.
    """

    def __init__(self, x0, target, T, lam, *, k: int = 8, first_order: bool = False, y=None, J=None,
                 sensitivity: bool = False, S=None):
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
        self.sensitivity = bool(sensitivity)
        if self.first_order and self.sensitivity:
            raise ValueError("sensitivity: first_order and sensitivity are two corrections; pick one")
        if self.sensitivity:
            if S is None:
                raise ValueError("S: sensitivity needs the plans' sensitivities dlam/d target; build it with "
                                 "NearestNeighbourWarmStart.from_table(..., sensitivity=True, solver=...)")
            self.S = np.asarray(S, dtype=np.float64)
            if self.S.shape != (len(z), self.lam.shape[1], 3):
                raise ValueError(f"S: expected ({len(z)}, {self.lam.shape[1]}, 3), got {self.S.shape}")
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
        return (f"NearestNeighbourWarmStart({len(self)} solutions, k={self.k}, first_order={self.first_order}, "
                f"sensitivity={self.sensitivity})")

    @classmethod
    def from_table(cls, table, *, mode: str = "priority", k: int = 8, first_order: bool = False, solver=None,
                   variant: str | None = None, sensitivity: bool = False) -> "NearestNeighbourWarmStart":
        """From the converged rows of ``mode`` in a results table (a dataset, a Monte Carlo study).

        variant: keep the rows of this ship variant (``None``: the table must hold one variant, or
        ``solver.variant`` when a solver is given).  first_order needs ``solver``
        (a :class:`~torchplan.ship.batch.SolveConfig`: variant, ``dt``, backend) to compute the
        Jacobians at the solutions; sensitivity takes the table's ``sensitivity`` column (a dataset written
        with ``SolveConfig(sensitivity=True)``, ``torchplan dataset --sensitivity``) and otherwise needs it
        to re-solve each row's plan (from itself: one or two evaluations) and differentiate it
        (``1 + 2 |W|`` evaluations in priority mode, 1 in single mode).
        """
        stored = sensitivity and SENSITIVITY_COLUMN in table.column_names
        if (first_order or (sensitivity and not stored)) and solver is None:
            raise ValueError("solver: first_order=True, and sensitivity=True on a table without a sensitivity "
                             "column, need the SolveConfig (variant, dt) the derivatives are computed with")
        if variant is None and solver is not None:
            variant = solver.variant
        d = solved_rows(table, mode=mode, variant=variant)
        y = J = S = None
        if first_order:
            y, J = _endpoint_jacobians(d["x0"], d["lam"], d["T"], solver)
        if sensitivity:
            lam, S = (d["lam"], d["S"]) if stored else _plan_sensitivities(d, mode, solver)
            keep = np.isfinite(S).all(axis=(1, 2))
            d = {key: v[keep] for key, v in dict(d, lam=lam).items()}
            S = S[keep]
        return cls(d["x0"], d["target"], d["T"], d["lam"], k=k, first_order=first_order, y=y, J=J,
                   sensitivity=sensitivity, S=S)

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
        elif self.sensitivity:
            N, k = idx.shape
            flat = idx.reshape(-1)
            y_d = _in_frame_of(np.repeat(x0, k, axis=0), np.repeat(target, k, axis=0), self.x0[flat])
            guess = guess + np.einsum("mdr,mr->md", self.S[flat], y_d - self.target[flat]).reshape(N, k, -1)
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


def _plan_sensitivities(rows: dict, mode: str, solver) -> tuple[np.ndarray, np.ndarray]:
    """``(lam (M, d), S (M, d, 3))``: the rows' plans re-solved from themselves with ``solver``'s settings (one
    batch per ``T``) and their target sensitivities (NaN where the re-solve or the sensitivity failed)."""
    T = np.asarray(rows["T"], dtype=np.float64)
    lam = np.array(rows["lam"], dtype=np.float64)
    S = np.full(lam.shape + (3,), np.nan)
    for t in sorted(set(T.tolist())):
        sel = T == t
        f = lambda a: torch.as_tensor(np.asarray(a)[sel], dtype=torch.float64)  # noqa: E731
        prob = solver.problem(T=float(t), x0=f(rows["x0"]), target=f(rows["target"]), lam0=f(rows["lam"]),
                              settings=solver.settings())
        gains = tuple(solver.mode_gains(mode))
        res = prob.solve(mode, gains=gains[:1] if mode == "single" else gains)
        sens = res.sensitivity(wrt=("target",))
        lam[sel] = res.lam.numpy()
        S[sel] = torch.where(sens.valid[:, None, None], sens.target, torch.nan).numpy()
    return lam, S


def solved_rows(table, *, mode: str = "priority", variant: str | None = None) -> dict:
    """``x0 (M, 6), target (M, 3), T (M,), lam (M, d)`` of the converged rows of ``mode`` in a results table.

    variant: keep only this ship variant's rows; ``None`` requires the table to hold one variant
    (solutions of different ships must not be mixed).  ``S (M, d, 3)`` too where the table has a
    ``sensitivity`` column (``torchplan dataset --sensitivity``; NaN where a row has none).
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
    rows = dict(x0=np.array([d["x0"][i] for i in keep]), target=np.array([d["target"][i] for i in keep]),
                T=np.array([d["T"][i] for i in keep], dtype=np.float64), lam=np.array([d["lam"][i] for i in keep]))
    if SENSITIVITY_COLUMN in d:
        shape = rows["lam"].shape + (3,)
        rows["S"] = np.stack([np.full(shape[1:], np.nan) if d[SENSITIVITY_COLUMN][i] is None
                              else np.reshape(d[SENSITIVITY_COLUMN][i], shape[1:]) for i in keep])
    return rows
