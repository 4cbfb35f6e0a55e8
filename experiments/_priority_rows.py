"""The priority rule with set-based constraint rows counted as they act (the *active-rows patch*).

Measured first as a subclass of :class:`~torchplan.planner.rules.priority.PriorityStep`, the change is
now in the rule itself (``torchplan/planner/rules/priority.py``): ``start`` checks the room for the
secondary task against the primary task's own rows (the end point's, not the stacked constraint
rows, which are zero wherever their constraint holds), and ``_model`` keeps ``|S| - r_active``
null-space directions, ``r_active`` the rows that are non-zero on the secondary's free set.  Before,
every stacked row took a dimension: the ship with one disc or with ``ControlBound`` rows was refused,
and an inactive row left the tangent step and the stationarity without one direction, so a plan that
was not stationary could end ``converged`` (``tests/planner/test_priority_systems.py``).

:class:`PriorityActiveRows` is kept under this name so that ``experiments/constraints.py`` reruns its
``.../priority-rows`` rows as they were measured; it is :class:`PriorityStep` now.  The rows
``.../priority`` of the committed result files are the rule before the change.
"""
from __future__ import annotations

from dataclasses import dataclass

from torchplan.planner.rules.priority import PriorityStep

__all__ = ["PriorityActiveRows", "own_rows"]


def own_rows(problem) -> int:
    """Rows of the primary task without the stacked constraint rows."""
    t = problem.tasks[0]
    inner = getattr(t, "primary", None)
    return inner.size(problem.system, problem.basis) if inner is not None else problem.sizes[0]


@dataclass(frozen=True)
class PriorityActiveRows(PriorityStep):
    """:class:`PriorityStep` (the change of the module docstring is in it now)."""
