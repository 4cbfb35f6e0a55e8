"""A griffe extension for the API reference: Sphinx roles in docstrings become Markdown.

The docstrings cite objects the Sphinx way (``:class:`~torchplan.result.PlanResult```,
``:func:`plan```); mkdocstrings renders Markdown, where those roles would show as
raw text.  Each role becomes a cross-reference (``[`PlanResult`][torchplan.result.PlanResult]``)
when its target is a torchplan object that the reference documents, otherwise inline
code.  Loaded by ``mkdocs.yml`` (``extensions:`` of the python handler).
"""
from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|exc|obj|const):`(~?)([^`<]+?)(?:\s*<([^>]+)>)?`")
#: modules rendered by docs/api/*.md (targets outside them are written as plain code)
DOCUMENTED = ("torchplan.planner", "torchplan.result", "torchplan.tasks", "torchplan.systems", "torchplan.basis",
              "torchplan.integrate", "torchplan.jacobian", "torchplan.linalg", "torchplan.metrics", "torchplan.ship",
              "torchplan.studies", "torchplan.cli", "torchplan.testing")


class SphinxRoles(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is None or ":" not in obj.docstring.value:
            return
        obj.docstring.value = ROLE.sub(lambda m: self._replace(obj, m), obj.docstring.value)

    @staticmethod
    def _replace(obj: griffe.Object, m: re.Match) -> str:
        tilde, text, target = m.group(1), m.group(2).strip(), m.group(3)
        path = (target or text).strip()
        shown = text if target else (path.rsplit(".", 1)[-1] if tilde else path)
        full = path if path.startswith("torchplan.") else None
        if full is None:
            try:
                full = obj.resolve(path.split(".", 1)[0]) + ("." + path.split(".", 1)[1] if "." in path else "")
            except (griffe.NameResolutionError, AttributeError, KeyError, ValueError):
                full = None
        if full and full.startswith(DOCUMENTED):
            return f"[`{shown}`][{full}]"
        return f"`{shown}`"
