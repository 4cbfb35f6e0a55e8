"""Datasets with the automatic discretisation, and the nearest-neighbour warm start trained on them.

Regenerates ``experiments/results/discretisation_dataset.json`` (``docs/reliability.md``, "A step that
meets the tolerance"): ``torchplan dataset --n N --mode priority --variant son-nomoto`` with the defaults
(``--integrator auto``) against the former default (RK4 at 2 s, the half-step check on), then
``torchplan warmstart eval --method nearest --first-order`` on the same held-out problems from each dataset,
each evaluated with the settings its dataset was made with.  One thread each.

Usage: ``python experiments/discretisation_dataset.py [--n 1024] [--held-out 200]``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from torchplan.atomic import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from discretisation import ENV, _cpu  # noqa: E402

RESULT = ROOT / "experiments" / "results" / "discretisation_dataset.json"
SETTINGS = {"default": [], "rk4_2s": ["--integrator", "rk4", "--dt", "2"]}


def run(*args) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "torchplan", *args], check=True, env=ENV, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--held-out", type=int, default=200)
    ap.add_argument("--out", default=str(ROOT / "runs" / "discretisation_dataset"))
    args = ap.parse_args()
    out = Path(args.out)
    from torchplan.studies.dataset_files import read_dataset

    res = dict(n=args.n, held_out=args.held_out, cpu=_cpu(), threads=1, datasets={}, warmstart={})
    for name, extra in SETTINGS.items():
        folder = out / f"dataset_{name}"
        wall = run("dataset", "--n", str(args.n), "--mode", "priority", "--variant", "son-nomoto", "--quiet",
                   "--out", str(folder), *extra)
        table = read_dataset(folder)
        status = table.column("status").to_pylist()
        counts = {s: status.count(s) for s in sorted(set(status))}
        res["datasets"][name] = dict(wall_time=wall, rows=len(status), status_counts=counts,
                                     converged_fraction=counts.get("converged", 0) / len(status))
        report = out / f"warmstart_{name}.json"
        run("warmstart", "eval", "--method", "nearest", "--first-order", "--model", str(folder), "--mode", "priority",
            "--variant", "son-nomoto", "--n", str(args.held_out), "--seed", "777", "--quiet", "--json", str(report),
            *extra)
        res["warmstart"][name] = json.loads(report.read_text())
        print(name, res["datasets"][name], flush=True)
    atomic_write_json(RESULT, res)
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
