"""Small helpers shared by the experiment scripts (not part of the package)."""
from __future__ import annotations

import json
import os
import platform
import tempfile

import torch

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
FIGURES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "figures")


def setup(threads: int = 1) -> None:
    torch.set_num_threads(threads)
    os.makedirs(RESULTS, exist_ok=True)
    os.makedirs(FIGURES, exist_ok=True)


def to_jsonable(obj):
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().tolist()
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


def write_json(name: str, data) -> str:
    """Write ``results/<name>.json`` atomically (temp file + rename)."""
    path = os.path.join(RESULTS, name + ".json")
    fd, tmp = tempfile.mkstemp(dir=RESULTS, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(to_jsonable(data), fh, indent=1)
    os.replace(tmp, path)
    return path


def load_result(name: str):
    """``results/<name>.json`` as a dict, or ``None`` if it does not exist."""
    path = os.path.join(RESULTS, name + ".json")
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


def save_figure(fig, name: str) -> str:
    """Save ``docs/figures/<name>.png`` atomically at a modest dpi (< 300 KB)."""
    path = os.path.join(FIGURES, name + ".png")
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=90, bbox_inches="tight")
    os.replace(tmp, path)
    return path


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo``), or ``None`` where it cannot be read."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def record_variants(path, jobs) -> dict:
    """Run ``jobs``, pairs ``(variant, run)`` with ``run()`` the variant's record, and after each merge the
    record into the result file ``path`` as it is then, written atomically: an interruption keeps the finished
    ones, and runs of other variants (or of other modes, ``record["modes"]``) in parallel keep theirs.  The file
    is stamped with the CPU, one thread and the load average when this call began."""
    from pathlib import Path

    from torchplan.atomic import atomic_write_json

    path = Path(path)
    stamp = dict(cpu=cpu_model() or platform.processor(), threads=1, load_average_start=os.getloadavg())
    res: dict = {}
    for v, run in jobs:
        st = run()
        res = (json.loads(path.read_text()) if path.exists() else {}) | stamp
        had = res.setdefault("variants", {}).get(v)
        res["variants"][v] = (st if had is None or "modes" not in st
                              else {**had, **st, "modes": {**had.get("modes", {}), **st["modes"]}})
        atomic_write_json(path, res)
    return res


def amortized_parser(doc: str, result, *, variants=("son-nomoto", "paper")):
    """The argument parser of the amortized drivers: ``--n-data``, ``--n-test`` (10,000 and 1,000),
    ``--variants`` and ``--out`` (default: the committed result file ``result``); a driver adds its own."""
    import argparse

    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--n-data", type=int, default=10000)
    ap.add_argument("--n-test", type=int, default=1000)
    ap.add_argument("--variants", nargs="+", default=list(variants))
    ap.add_argument("--out", default=str(result), help="the result file (default: the committed one)")
    return ap


def run_variants(args, study, **kw) -> None:
    """One thread; ``study(variant, n_data=..., n_test=..., log=print, **kw)`` for each of ``args.variants``, merged
    into ``args.out`` after each (:func:`record_variants`)."""
    from pathlib import Path

    torch.set_num_threads(1)
    out = Path(args.out)
    record_variants(out, [(v, lambda v=v: study(v, n_data=args.n_data, n_test=args.n_test,
                                                log=lambda m: print(m, flush=True), **kw))
                          for v in args.variants])
    print(f"wrote {out}")

