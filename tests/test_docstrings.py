"""Every dotted ``torchplan.x.y`` name in a docstring of torchplan names something that exists.

The docstrings of every module of the package, and of the public classes, functions, methods and
properties each module defines, are scanned for ``torchplan.<name>(.<name>)*`` (in a role such as
:class:`~torchplan.integrate.Trajectory`, in double back-quotes or bare); each must import as a module or
resolve by ``getattr`` from the longest importable prefix.  A name written inside quotes (a metadata key
such as ``b"torchplan.dataset"``, a format tag) is not a reference and is skipped.
"""
import importlib
import inspect
import pkgutil
import re

import pytest

import torchplan

# not after a word character, a dot, a quote or a slash: skips file names and quoted keys
REF = re.compile(r"(?<![\w.\"'/])torchplan(?:\.[A-Za-z_]\w*)+")

# modules whose import needs an optional extra (skipped when it is missing)
OPTIONAL = {"triton", "ray", "casadi", "pandas", "pyarrow", "matplotlib", "tqdm", "sympy"}


def _modules():
    names = ["torchplan"] + [m.name for m in pkgutil.walk_packages(torchplan.__path__, "torchplan.")
                             if not m.name.endswith("__main__")]  # importing __main__ runs the command line
    out = []
    for name in names:
        try:
            out.append(importlib.import_module(name))
        except ImportError as exc:  # an optional dependency; the reference check needs the module
            if getattr(exc, "name", None) and exc.name.split(".")[0] in OPTIONAL:
                continue
            raise
    return out


def _docstrings(module):
    """``(where, docstring)`` of the module and of the public objects it defines."""
    yield module.__name__, module.__doc__ or ""
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isclass(obj):
            yield f"{module.__name__}.{name}", obj.__doc__ or ""
            for attr, member in vars(obj).items():
                if attr.startswith("_") and attr != "__init__":
                    continue
                target = member.fget if isinstance(member, property) else getattr(member, "__func__", member)
                doc = getattr(target, "__doc__", None) if callable(target) or isinstance(member, property) else None
                if doc:
                    yield f"{module.__name__}.{name}.{attr}", doc
        elif inspect.isfunction(obj):
            yield f"{module.__name__}.{name}", obj.__doc__ or ""


def resolves(ref: str) -> bool:
    parts = ref.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for p in parts[i:]:
                obj = getattr(obj, p)
        except AttributeError:
            return False
        return True
    return False


def references():
    seen = []
    for module in _modules():
        for where, doc in _docstrings(module):
            seen += [(where, ref) for ref in REF.findall(doc)]
    return seen


def test_the_scan_finds_the_references_it_should():
    refs = references()
    assert len({r for _, r in refs}) >= 30, refs  # the package's docstrings cross-reference a lot
    found = {r for _, r in refs}
    assert "torchplan.integrate.Trajectory" in found  # tasks.FunctionTask's docstring
    assert not resolves("torchplan.rollout.Trajectory") and not resolves("torchplan.baseline.CasadiShipPlanner")
    assert resolves("torchplan.systems.base.AffineSystem.rhs") and resolves("torchplan.ship.problem")
    assert REF.findall('key ``b"torchplan.dataset"``, file constraints_torchplan.png') == []


@pytest.mark.parametrize("where,ref", sorted(set(references())), ids=lambda v: v if isinstance(v, str) else None)
def test_every_dotted_torchplan_name_in_a_docstring_resolves(where, ref):
    assert resolves(ref), f"{where}: {ref} does not exist (import + getattr)"
