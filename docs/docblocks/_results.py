"""Reading the committed result files (``experiments/results/``) for the page modules."""
from __future__ import annotations

import json
import os

from . import ROOT

RESULTS = os.path.join(ROOT, "experiments", "results")


def path(name: str) -> str:
    """``experiments/results/<name>`` (``name`` with its extension)."""
    return os.path.join(RESULTS, name)


def load_result(name: str):
    """``experiments/results/<name>.json`` as a dict, or ``None`` if it does not exist."""
    p = path(name + ".json")
    if not os.path.exists(p):
        return None
    with open(p, encoding="utf-8") as fh:
        return json.load(fh)
