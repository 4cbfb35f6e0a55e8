"""Per-sample status codes and the batched :class:`PlanResult`.

A result can be written to a JSON file and read back (:meth:`PlanResult.save`,
:meth:`PlanResult.load`): every tensor is stored with its dtype and shape and
its values in full precision, so the round trip is bit-exact; systems and bases
are stored as their ``spec()`` (``{"type": "ContainerShip", "variant":
"paper", ...}``) and rebuilt only from the classes torchplan defines, so a
file cannot make the loader run code.  The file format is
:mod:`torchplan.result_io`.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from enum import IntEnum

import torch

from .atomic import atomic_write_text
from .basis import ControlBasis
from .integrate import Integrator, Trajectory, rollout, time_grid
# the file format (torchplan/result_io.py); every name stays importable from here
from .result_io import (_DTYPES, _NONFINITE, FORMAT, FORMAT_VERSION, SPEC_TYPES, _dec,  # noqa: F401
                        _dec_info, _dec_settings, _dec_value, _enc, _enc_info, _enc_settings, _enc_value, _from_spec,
                        _is_tensor_dict)
from .systems import AffineSystem
from .systems.bounded import saturation_boxes

__all__ = ["Status", "PlanResult", "PlanHistory", "FORMAT", "FORMAT_VERSION", "SPEC_TYPES"]


class Status(IntEnum):
    """Outcome of one sample."""

    CONVERGED = 0  #: ||e_1|| <= tol
    MAX_ITER = 1  #: iteration budget spent
    DIVERGED = 2  #: a value, a Jacobian or lam became non-finite
    SINGULAR = 3  #: the primary Gram matrix J J^T is numerically singular
    CONSTRAINT_VIOLATED = 4  #: ||e_1|| <= tol, but a hard constraint fails on its check grid
    DISCRETISATION = 5  #: ||e_1|| <= tol on the integration grid, but the continuous system misses (half-step check)
    SECONDARY_UNMET = 6  #: ||e_1|| <= tol, but the secondary task is not stationary when the budget ran out (``step="priority"``)

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass
class PlanHistory:
    """Per-iteration record, ``(I+1, B)``: NaN where a sample was no longer active.

    ``lam (I+1, B, d)``: the coefficients evaluated at each iteration (only
    with ``PlannerSettings(history_lam=True)``).
    """

    error_norm: torch.Tensor
    task_values: list[torch.Tensor]  # each (I+1, B, s_i)
    lam: torch.Tensor | None = None


@dataclass
class PlanResult:
    """Batched planner output (batch first).

    lam ``(B, d)``: final coefficients; status ``(B,)`` (:class:`Status`
    codes); iterations ``(B,)``: updates applied; error_norm ``(B,)``: final
    ``||e_1||``; task_values: per task ``(B, s_i)`` at the final ``lam``;
    y_T ``(B, r)``, x_T ``(B, n)``: final end point.  evaluations ``(B,)``:
    end-point evaluations (rollout + Jacobian) spent on each sample, rejected
    trial points of the adaptive step included (``None`` if not counted).
    constraint_names / constraint_violation ``(B, c)``: the hard constraints
    given to :func:`~torchplan.planner.plan` (one column per constraint row)
    and ``max_t g(t)`` on their check grids (``<= tolerance``: satisfied;
    ``NaN`` for samples not checked, those that did not meet ``tol``).  backend: the
    integration backend(s) that ran (``"+"``-joined if several); compiled:
    whether compiled code ran; fallback: why a preferred backend did not run
    (``None``: it did).

    info: what :func:`~torchplan.planner.plan` was given and :meth:`trajectory`
    needs: ``T``, ``settings`` (:class:`~torchplan.planner.PlannerSettings`;
    a dict of its fields after :meth:`load`), ``system``, ``basis``,
    ``x0 (B, n)`` and the primary task's ``target``.
    """

    lam: torch.Tensor
    status: torch.Tensor
    iterations: torch.Tensor
    error_norm: torch.Tensor
    task_values: list[torch.Tensor]
    task_names: list[str]
    y_T: torch.Tensor
    x_T: torch.Tensor
    wall_time: float = 0.0
    history: PlanHistory | None = None
    info: dict = field(default_factory=dict)
    backend: str = ""
    compiled: bool = False
    fallback: str | None = None
    evaluations: torch.Tensor | None = None
    constraint_names: list[str] = field(default_factory=list)
    constraint_violation: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.lam.shape[0]

    @property
    def converged(self) -> torch.Tensor:
        """``(B,)`` bool mask of converged samples."""
        return self.status == Status.CONVERGED

    @property
    def success(self) -> torch.Tensor:
        """``(B,)`` bool: the sample converged (``||e_1|| <= tol``); same as :attr:`converged`."""
        return self.status == Status.CONVERGED

    @property
    def message(self) -> list[str]:
        """One sentence per sample saying how it ended, e.g.
        ``"converged: ||e1|| = 8.1e-07 <= tol 1e-06 after 269 iterations"``."""
        settings = self.info.get("settings")
        tol, max_iter = _setting(settings, "tol"), _setting(settings, "max_iter")
        out = []
        hints = self._saturation_hints()
        for s, it, err in zip(self.status.tolist(), self.iterations.tolist(), self.error_norm.tolist()):
            after = f"after {it} iteration{'' if it == 1 else 's'}"
            e = f"||e1|| = {err:.2g}" if math.isfinite(err) else "||e1|| is not finite"
            if s == Status.CONVERGED:
                out.append(f"converged: {e}" + (f" <= tol {tol:g}" if tol is not None else "") + f" {after}")
            elif s == Status.MAX_ITER:
                budget = f" (max_iter = {max_iter})" if max_iter is not None else ""
                if max_iter is not None and it < max_iter:  # the priority rule's other budget, or a stalled search
                    budget = (f": stopped short of max_iter = {max_iter} (the step rule's evaluation budget ran out, "
                              "or its search stalled with its restarts spent)")
                else:
                    budget = f": iteration budget spent{budget}"
                out.append(f"max_iter{budget}, {e}"
                           + (f" > tol {tol:g}" if tol is not None else "") + f" {after}" + hints.get(len(out), ""))
            elif s == Status.DIVERGED:
                out.append(f"diverged: a value, a Jacobian or lam became non-finite {after}")
            elif s == Status.SINGULAR:
                out.append(f"singular: the primary Gram matrix J J^T became numerically singular {after}, {e}"
                           + hints.get(len(out), ""))
            elif s == Status.CONSTRAINT_VIOLATED:
                out.append(f"constraint_violated: {e} met tol, but a hard constraint fails on its check grid {after}"
                           + self._violated_names(len(out)))
            elif s == Status.DISCRETISATION:
                limit = self.info.get("discretisation_limit")
                fix = (f"the automatic step stopped at its limit, {limit}" if limit else
                       "use a smaller Integrator(step_size=...), or Integrator(method='auto') to let the planner "
                       "refine the step")
                out.append(f"discretisation: {e} met tol on the integration grid {after}, but the end point moves by "
                           f"{self._discretisation_error(len(out))} when re-integrated at half the step (more than "
                           f"discretisation_tol): the continuous system misses the target; {fix}")
            elif s == Status.SECONDARY_UNMET:
                st = self.info.get("stationarity")
                st = f"{float(st[len(out)]):.2g}" if isinstance(st, torch.Tensor) else "unknown"
                out.append(f"secondary_unmet: {e} met tol {after}, but the secondary task's stationarity "
                           f"||Z^T g|| / ||g|| = {st} is above stationarity_tol when the budget ran out: the end point "
                           f"is reached, the lower-priority task is not finished (raise max_evaluations / max_iter)")
            else:
                out.append(f"running: not finished {after}, {e}")
        return out

    def _saturation_hints(self) -> dict[int, str]:
        """For unconverged samples of a system with bounded inputs: which controls sat at a bound."""
        system = self.info.get("system")
        bounds = getattr(system, "bounds", None)
        if not bounds or self.info.get("basis") is None or self.info.get("T") is None:
            return {}
        bad = [i for i, s in enumerate(self.status.tolist()) if s in (Status.MAX_ITER, Status.SINGULAR)]
        if not bad:
            return {}
        t = torch.linspace(0.0, float(self.info["T"]), 1001, dtype=self.lam.dtype, device=self.lam.device)
        u = system.applied_controls(self.info["basis"].controls(self.lam[bad], t))  # (b, K, m)
        names = list(system.control_names) or [str(k) for k in range(system.m)]
        out = {}
        for row, i in enumerate(bad):
            parts = []
            for k, (lo, hi) in bounds.items():
                near = ((u[row, :, k] - lo).abs() <= 1e-3 * (hi - lo)) | ((hi - u[row, :, k]).abs() <= 1e-3 * (hi - lo))
                frac = float(near.double().mean())
                if frac >= 0.1:
                    parts.append(f"{names[k]} at its bound {100 * frac:.0f} % of the time")
            if parts:
                out[i] = f"; {', '.join(parts)}: the target may be out of reach within the bounds"
        return out

    def _discretisation_error(self, i: int) -> str:
        est = self.info.get("discretisation_error")
        return f"~{float(est[i]):.2g}" if isinstance(est, torch.Tensor) else "more than the tolerance"

    def _violated_names(self, i: int) -> str:
        if self.constraint_violation is None or not self.constraint_names:
            return ""
        bad = [f"{n} by {float(v):.3g}" for n, v in zip(self.constraint_names, self.constraint_violation[i].tolist())
               if v > 0]
        return f" ({', '.join(bad)})" if bad else ""

    #: per-sample ``info`` entries that :meth:`merge` combines (replaced, or added up for counters)
    MERGED_INFO = {"stationarity": "replace", "refine_steps": "add", "discretisation_error": "replace",
                   "step_size": "replace", "discretisation_levels": "replace",
                   "freed": "replace", "freed_at": "replace", "held_drift": "replace", "fallbacks": "add",
                   "jacobian": "replace"}

    def merge(self, sel: torch.Tensor, other: "PlanResult") -> "PlanResult":
        """Continue the samples ``sel (B_s,)`` of this result by ``other`` (a solve of those samples that
        started from this result's ``lam``), in place: per-sample outputs, status and constraint
        verdicts are replaced, ``iterations`` and ``evaluations`` add up, the per-sample ``info`` of
        :data:`MERGED_INFO` is replaced or added, the history is this one's rows followed by
        ``other``'s (NaN for the samples not in ``sel``), the backends are joined.  Returns ``self``.
        """
        if len(other) != sel.numel():
            raise ValueError(f"merge: other has {len(other)} samples, sel selects {sel.numel()}")
        self.lam[sel], self.status[sel] = other.lam, other.status
        self.iterations[sel] += other.iterations
        if self.evaluations is not None and other.evaluations is not None:
            self.evaluations[sel] += other.evaluations
        self.error_norm[sel], self.y_T[sel], self.x_T[sel] = other.error_norm, other.y_T, other.x_T
        for v, v2 in zip(self.task_values, other.task_values):
            v[sel] = v2
        if self.constraint_violation is not None and other.constraint_violation is not None:
            self.constraint_violation[sel] = other.constraint_violation
        for key, how in self.MERGED_INFO.items():
            v2 = other.info.get(key)
            if not isinstance(v2, torch.Tensor):
                continue
            v = self.info.get(key)
            if not isinstance(v, torch.Tensor):
                fill = 0 if how == "add" else float("nan")
                v = torch.full((len(self),) + tuple(v2.shape[1:]), fill, dtype=v2.dtype, device=v2.device)
                self.info[key] = v
            if how == "add":
                v[sel] += v2
            else:
                v[sel] = v2
        if self.history is not None and other.history is not None:
            self.history = _concat_history(self.history, other.history, sel, len(self))
        self.backend = "+".join(dict.fromkeys(b for b in (self.backend + "+" + other.backend).split("+") if b))
        self.compiled = self.compiled or other.compiled
        self.fallback = "; ".join(f for f in dict.fromkeys((self.fallback, other.fallback)) if f) or None
        return self

    def sensitivity(self, *, rcond: float = 1e-12, wrt=("target", "x0"), hessian: bool = True):
        """``dlam*/d target`` ``(B, d, r)`` and ``dlam*/d x0`` ``(B, d, n)`` of every converged plan, from the
        optimality system of the rule that produced it (:func:`torchplan.sensitivity.plan_sensitivity`;
        ``docs/sensitivity.md``).  Returns a :class:`~torchplan.sensitivity.Sensitivity` (NaN rows and a
        reason for the samples it does not cover); ``wrt=("target",)`` skips the start's derivatives (their
        ``2 n`` evaluations per sample; ``Sensitivity.x0`` is then ``None``); ``hessian=False`` skips the whole
        Lagrangian Hessian of priority plans (``Sensitivity.hessian`` ``None``), which the sensitivity itself
        needs only on the solution set's tangent space."""
        from .sensitivity import plan_sensitivity

        return plan_sensitivity(self, rcond=rcond, wrt=wrt, hessian=hessian)

    def vjp(self, grad, *, start: bool = True, rcond: float = 1e-12):
        """The products ``S_target^T g`` and ``S_x0^T g`` of every plan's sensitivity with ``grad (B, d)``, in the
        adjoint form that the layer's backward pass uses (:func:`torchplan.adjoint.plan_vjp`; ``start=False``:
        the target's alone).  Returns a :class:`~torchplan.adjoint.PlanVJP`."""
        from .adjoint import plan_vjp

        return plan_vjp(self, grad, start=start, rcond=rcond)

    def status_labels(self) -> list[str]:
        """Per sample the :class:`Status` label (``"converged"``, ``"max_iter"``, ...)."""
        return [Status(int(s)).label for s in self.status.tolist()]

    def counts(self) -> dict[str, int]:
        """Number of samples per status label."""
        labels = self.status_labels()
        return {s.label: labels.count(s.label) for s in Status}

    def task_value(self, name: str) -> torch.Tensor:
        """The final value ``(B, s_i)`` of the task called ``name``."""
        return self.task_values[self.task_names.index(name)]

    def summary(self) -> str:
        """One line: samples per status, iterations, worst ``||e1||`` and wall time."""
        c = self.counts()
        parts = ", ".join(f"{k} {v}" for k, v in c.items() if v)
        it = self.iterations.double()
        return (f"{len(self)} samples: {parts}; iterations median {it.median().item():.0f}, max {int(it.max())}; "
                f"max ||e1|| {self.error_norm.max().item():.3g}; {self.wall_time:.2f} s")

    # ------------------------------------------------------------------ the plan as motion
    def _problem(self):
        missing = [k for k in ("system", "basis", "x0", "T") if self.info.get(k) is None]
        if missing:
            raise ValueError(f"info: this result has no {', '.join(missing)} (a system or basis without spec() is "
                             "not saved); pass them when loading: PlanResult.load(path, system=..., basis=...)")
        return self.info["system"], self.info["basis"], self.info["x0"], float(self.info["T"])

    def controls(self, times) -> torch.Tensor:
        """The applied controls of every sample at ``times (K,)``: ``(B, K, m)``.

        ``u(t) = Psi(t) lam``, passed through the system's
        :meth:`~torchplan.systems.base.AffineSystem.applied_controls` (the
        saturation of :class:`~torchplan.systems.bounded.BoundedInputs`).
        """
        system, basis, _, _ = self._problem()
        v = basis.controls(self.lam, torch.as_tensor(times, dtype=self.lam.dtype, device=self.lam.device))
        return system.applied_controls(v)

    def trajectory(self, times=None, *, integrator: Integrator | None = None) -> Trajectory:
        """Roll the plan out: the states of every sample on ``times``.

        times: increasing grid in ``[0, T]`` (``0`` and ``T`` are added when
        missing); ``None``: the integrator's step grid (501 points for an
        adaptive method, at least 1001 for ``"dop853"``, whose steps are long).
        integrator: default the plan's (``info["settings"].integrator``, at the
        finest step of ``info["step_size"]`` where the planner refined the step
        of some samples); a backend that gives end points only is replaced by
        ``"auto"``.  ``"rk4"`` interpolates off its grid linearly (torchdiffeq's
        rule); ``"dop853"`` integrates on the step grid with every output time
        added as a node (:func:`~torchplan.integrate.union_grid`), so the states
        are the method's, not interpolated.  Returns the
        :class:`~torchplan.integrate.Trajectory` of
        :func:`~torchplan.integrate.rollout`: ``times (K,)``, ``x (B, K, n)``.
        """
        system, basis, x0, T = self._problem()
        if integrator is None:
            settings = self.info.get("settings")
            integrator = _setting(settings, "integrator") or Integrator()
            steps = self.info.get("step_size")
            if isinstance(steps, torch.Tensor) and steps.numel() and integrator.fixed_step:
                integrator = integrator.with_step(integrator.method, float(steps.min()))
        if integrator.backend in ("fused", "compiled"):
            integrator = dataclasses.replace(integrator, backend="auto")
        if times is None:
            if integrator.fixed_step and integrator.method == "dop853":
                k = max(1001, round(T / integrator.step_for(T)) + 1)
                times = torch.linspace(0.0, T, k, dtype=self.lam.dtype, device=self.lam.device)
            elif integrator.fixed_step:
                times = time_grid(T, integrator.step_for(T), dtype=self.lam.dtype, device=self.lam.device)
            else:
                times = torch.linspace(0.0, T, 501, dtype=self.lam.dtype, device=self.lam.device)
        x0 = x0.to(dtype=self.lam.dtype, device=self.lam.device)
        return rollout(system, basis, x0, self.lam, T, integrator=integrator, times=times)

    # ------------------------------------------------------------------ save / load
    def to_dict(self) -> dict:
        """A JSON-safe dict of the whole result (strict JSON: no NaN literals).

        Every tensor becomes ``{"__tensor__": dtype, "shape": [...], "data":
        nested lists}`` with non-finite values as the strings ``"nan"``,
        ``"inf"``, ``"-inf"``; ``info["system"]``/``info["basis"]`` become
        their ``spec()`` and ``info["settings"]`` a dict.  ``success``,
        ``status_labels``, ``message`` and ``saturation`` are added for readers
        and ignored by :meth:`from_dict`: ``lam`` are the coefficients of the
        virtual control ``v = Psi lam``; with a
        :class:`~torchplan.systems.bounded.BoundedInputs` system the controls
        applied are ``u = sat(v)`` into the boxes ``saturation``
        (``{control name: [lo, hi]}``, also inside ``info["system"]``), else
        ``saturation`` is ``None`` and ``u = v``.
        """
        h = self.history
        return {
            "format": FORMAT, "version": FORMAT_VERSION,
            "lam": _enc(self.lam), "status": _enc(self.status), "iterations": _enc(self.iterations),
            "error_norm": _enc(self.error_norm), "task_values": [_enc(v) for v in self.task_values],
            "task_names": list(self.task_names), "y_T": _enc(self.y_T), "x_T": _enc(self.x_T),
            "wall_time": _enc_value(self.wall_time),
            "history": None if h is None else {"error_norm": _enc(h.error_norm),
                                                "task_values": [_enc(v) for v in h.task_values],
                                                "lam": None if h.lam is None else _enc(h.lam)},
            "info": _enc_info(self.info, self.lam.dtype),
            "backend": self.backend, "compiled": bool(self.compiled), "fallback": self.fallback,
            "evaluations": None if self.evaluations is None else _enc(self.evaluations),
            "constraint_names": list(self.constraint_names),
            "constraint_violation": None if self.constraint_violation is None else _enc(self.constraint_violation),
            "success": self.success.tolist(), "status_labels": self.status_labels(), "message": self.message,
            "saturation": saturation_boxes(self.info.get("system")),
        }

    @classmethod
    def from_dict(cls, d: dict, *, system: AffineSystem | None = None, basis: ControlBasis | None = None,
                  device=None) -> "PlanResult":
        """The result of :meth:`to_dict` (tensors on ``device``, default CPU).

        ``system``/``basis`` replace the stored specs (needed for systems or
        bases without ``spec()``).
        """
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"d: not a saved PlanResult (expected \"format\": {FORMAT!r}); "
                             "write one with PlanResult.save(path)")
        if d.get("version") != FORMAT_VERSION:
            raise ValueError(f"d: PlanResult file version {d.get('version')!r} is not supported (this torchplan "
                             f"reads version {FORMAT_VERSION}); upgrade torchplan")

        def dec(x):
            return None if x is None else _dec(x, device)

        h = d.get("history")
        history = None if h is None else PlanHistory(error_norm=dec(h["error_norm"]),
                                                     task_values=[dec(v) for v in h["task_values"]],
                                                     lam=dec(h.get("lam")))
        given = {k: v for k, v in (("system", system), ("basis", basis)) if v is not None}
        info = _dec_info({k: v for k, v in (d.get("info") or {}).items() if k not in given}, device)
        info.update(given)
        return cls(lam=dec(d["lam"]), status=dec(d["status"]), iterations=dec(d["iterations"]),
                   error_norm=dec(d["error_norm"]), task_values=[dec(v) for v in d["task_values"]],
                   task_names=list(d["task_names"]), y_T=dec(d["y_T"]), x_T=dec(d["x_T"]),
                   wall_time=float(_dec_value(d.get("wall_time", 0.0))), history=history, info=info,
                   backend=d.get("backend", ""), compiled=bool(d.get("compiled", False)), fallback=d.get("fallback"),
                   evaluations=dec(d.get("evaluations")), constraint_names=list(d.get("constraint_names") or []),
                   constraint_violation=dec(d.get("constraint_violation")))

    def save(self, path) -> None:
        """Write :meth:`to_dict` as JSON to ``path`` (atomically: the old file or the new one, never half)."""
        atomic_write_text(path, json.dumps(self.to_dict(), allow_nan=False) + "\n")

    @classmethod
    def load(cls, path, *, system: AffineSystem | None = None, basis: ControlBasis | None = None,
             device=None) -> "PlanResult":
        """Read a file written by :meth:`save` (plain JSON: loading runs no code from the file).

        ``system``/``basis``: pass them when the saved ones had no ``spec()``;
        device: where the tensors go (default CPU).
        """
        with open(path, encoding="utf-8") as fh:
            try:
                d = json.load(fh)
            except json.JSONDecodeError as exc:
                raise ValueError(f"path: {str(path)!r} is not JSON ({exc}); expected a file written by "
                                 "PlanResult.save") from None
        return cls.from_dict(d, system=system, basis=basis, device=device)


def _concat_history(h1: PlanHistory, h2: PlanHistory, sel, B: int) -> PlanHistory:
    """``h1``'s rows, then ``h2``'s scattered into the full batch ``B`` (NaN elsewhere)."""
    def full(t):
        out = torch.full((t.shape[0], B) + tuple(t.shape[2:]), float("nan"), dtype=t.dtype, device=t.device)
        out[:, sel] = t
        return out

    return PlanHistory(error_norm=torch.cat([h1.error_norm, full(h2.error_norm)]),
                       task_values=[torch.cat([a, full(b)]) for a, b in zip(h1.task_values, h2.task_values)],
                       lam=None if h1.lam is None or h2.lam is None else torch.cat([h1.lam, full(h2.lam)]))


def _setting(settings, name):
    """A field of the planner settings, an object or (after :meth:`PlanResult.load`) a dict."""
    return settings.get(name) if isinstance(settings, dict) else getattr(settings, name, None)
