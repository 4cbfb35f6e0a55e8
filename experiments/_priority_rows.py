"""The priority rule with set-based constraint rows counted as they act: a proposed patch of
``torchplan/planner/rules/priority.py``, measured here without touching that file (a helper module
of ``experiments/constraints.py`` and ``tests/planner/test_priority_systems.py``, not a script).

:class:`~torchplan.planner.rules.priority.PriorityStep` treats every row of the primary task as a
constraint that takes one dimension of the null space:

* ``start`` refuses a problem whose secondary task weighs no more coefficients than the primary has
  rows, and with constraints the primary is ``[e1; rho]`` (``StackedPrimary``): one row per control
  bound, per disc.  The ship's paper basis (d = 5, the energy weighs the 4 rudder coefficients) with
  one disc, or with ``ControlBound`` rows on the rudder and the thrust, is refused although the rows
  are inactive (zero) wherever the constraint holds;
* ``_model`` takes the last ``d - r`` right singular vectors of ``[R J1 D S; I_H]`` as the null space
  and keeps ``|S| - r`` of them.  An inactive row is a zero row: the null space then has
  ``|S| - r_active`` dimensions, and the rule keeps only ``|S| - r`` of them (an arbitrary subspace),
  so the tangent step and the stationarity ``||Z^T g|| / ||g_S||`` miss directions and the rule can
  call a plan ``converged`` that is not stationary on the constraint set.

:class:`PriorityActiveRows` changes exactly these two places (everything else is the parent's):
``start`` counts the primary task's own rows (the end point's), and ``_model`` counts the rows that
are non-zero on the secondary's free set (``r_active``), keeps ``|S| - r_active`` null-space
directions (none when the active rows use up the freedom) and measures the stationarity on them.
Without constraints every row is active and the rule is the parent's, step for step
(``tests/planner/test_priority_systems.py``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from torchplan.planner.rules.priority import PriorityStep
from torchplan.planner.rules.priority_parts import State, min_norm

__all__ = ["PriorityActiveRows", "own_rows"]


def own_rows(problem) -> int:
    """Rows of the primary task without the stacked constraint rows."""
    t = problem.tasks[0]
    inner = getattr(t, "primary", None)
    return inner.size(problem.system, problem.basis) if inner is not None else problem.sizes[0]


@dataclass(frozen=True)
class PriorityActiveRows(PriorityStep):
    """:class:`PriorityStep` with the two changes of the module docstring."""

    def start(self, problem, loop):
        """The parent's ``start`` with the row-count check on the primary task's own rows."""
        B, d = problem.B, problem.basis.d
        lam0 = problem.lam0
        dtype, dev = lam0.dtype, lam0.device
        if len(problem.tasks) > 2:
            raise ValueError("step='priority': handles a primary task and at most one secondary task; "
                             "use step='fixed' or 'adaptive' for more")
        two = len(problem.tasks) == 2
        Wm = problem.tasks[1].weighted_coefficients(d, dev) if two else torch.ones(d, dtype=torch.bool, device=dev)
        r = problem.sizes[0]
        r_own = own_rows(problem)  # the change: the constraint rows are not counted here
        if two and int(Wm.sum()) <= r_own:
            raise ValueError(f"step='priority': the second task weighs {int(Wm.sum())} coefficients, not more than "
                             f"the primary task's {r_own} rows: no room for it in the primary's null space")

        def full(*shape, v=0.0):
            return torch.full(shape, v, dtype=dtype, device=dev)

        Hm = ~Wm
        D = torch.where(Hm[None, :] & (lam0.abs() > 0), lam0.abs(), torch.ones_like(lam0))
        secondary = (problem.gains[:, 1] > 0) if two else torch.zeros(B, dtype=torch.bool, device=dev)
        freed = torch.full((B,), not self.hold, dtype=torch.bool, device=dev)
        loop.rule_state = st = State(
            Wm=Wm, Hm=Hm, D=D, two=two, secondary=secondary, freed=freed,
            freed_at=torch.full((B,), -1, dtype=torch.long, device=dev),
            mu=full(B),
            flow=torch.zeros(B, dtype=torch.long, device=dev), flows=torch.zeros(B, dtype=torch.long, device=dev),
            t0=torch.zeros(B, dtype=torch.long, device=dev),
            fw=full(B, v=self.free_weight if self.free_weight_start is None or not self.hold
                    else self.free_weight_start),
            e=full(B, r), J=full(B, r, d), F=full(B), th=full(B), g=full(B, d),
            Bh=full(B, d, d), R=full(B, r, v=1.0), pn=full(B, d), pt=full(B, d), alpha=full(B, v=1.0),
            beta=full(B, v=1.0), rho=full(B), phi=full(B), pred=full(B), elin=full(B, r),
            stat=full(B, v=float("nan")), th_check=full(B, v=float("inf")),
            soc=torch.zeros(B, dtype=torch.bool, device=dev), need_hessian=torch.ones(B, dtype=torch.bool, device=dev),
            weights_set=torch.zeros(B, dtype=torch.bool, device=dev))
        moves_held = self.secondary_free or self.secondary_always
        st.reg_on = Hm[None, :] & (freed[:, None] | self.secondary_always) & moves_held
        return torch.arange(B, device=dev)

    def _model(self, problem, st, idx):
        """The parent's ``_model`` with the null space of the *active* rows (module docstring)."""
        J, e, Rr, Dk = st.J[idx], st.e[idx], st.R[idx], st.D[idx]
        d = J.shape[2]
        m = self._metric(st, J, idx)
        st.pn[idx] = -m * min_norm(Rr[:, :, None] * J * m[:, None, :], Rr * e, mu=st.mu[idx] if self.levenberg else None)
        sec = st.secondary[idx]
        if not st.two or not bool(sec.any()):
            st.pt[idx] = 0.0
            st.rho[idx] = 0.0
            return
        S = self._secondary_set(st, idx)
        g_u = st.g[idx]
        y, Ju = self._multipliers(st, J, g_u, idx)
        st.rho[idx] = 2.0 * y.norm(dim=1) + 1e-12
        A = torch.cat([Ju, torch.diag_embed((~S).to(J.dtype))], dim=1)  # (n, r + d, d)
        Z = torch.linalg.svd(A, full_matrices=True).Vh.transpose(-1, -2)  # (n, d, d): all right singular vectors
        r_act = (Ju.abs().amax(dim=2) > 0).sum(1)  # rows that constrain the free set (an inactive row is zero)
        k_s = (S.sum(1) - r_act).clamp_min(0)
        vm = (torch.arange(d, device=J.device)[None, :] >= (d - k_s)[:, None]).to(J.dtype)
        Zg = (Z.transpose(-1, -2) @ g_u.unsqueeze(-1)).squeeze(-1) * vm
        st.stat[idx] = torch.where(sec, Zg.norm(dim=1) / (g_u * S).norm(dim=1).clamp_min(1e-300), torch.nan)
        Bk = st.Bh[idx]
        Hr = (Z.transpose(-1, -2) @ Bk @ Z) * vm[:, :, None] * vm[:, None, :] + torch.diag_embed(1.0 - vm)
        rhs = g_u + (Bk @ (st.pn[idx] / Dk).unsqueeze(-1)).squeeze(-1)
        c = (Z.transpose(-1, -2) @ rhs.unsqueeze(-1)).squeeze(-1) * vm
        w = torch.linalg.solve(Hr, c.unsqueeze(-1)).squeeze(-1)
        pt = -Dk * (Z @ w.unsqueeze(-1)).squeeze(-1)
        if self.tangent_radius is not None:
            lam_u = (st.lam_now[idx] * st.Wm).norm(dim=1).clamp_min(1e-12)
            pn_ = (pt / Dk).norm(dim=1)
            pt = pt * (self.tangent_radius * lam_u / pn_.clamp_min(1e-300)).clamp(max=1.0)[:, None]
        if not self.tangent_far:
            pt = torch.where((st.th[idx] > self.far)[:, None], 0.0, pt)
        st.pt[idx] = torch.where(sec[:, None], pt, 0.0)
