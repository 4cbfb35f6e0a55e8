"""The small-batch path against the batched rules on Monte Carlo problems: the same decisions, the plans to rounding.

For each variant, the problems ``--ids`` of the Monte Carlo distribution (seed 2026) are solved in priority mode
by the default rule, in batches of ``--batch`` problems of one horizon, once on the small-batch path and once
with it switched off (``torchplan.planner.small.SMALL_BATCH = 0``), and, as the yardstick of rounding, once more
by the batched rule with ``lam0`` moved by one ulp.  Writes ``results/small_path_agreement.json``: per variant
the problems whose statuses, updates, evaluations, freeing and restarts agree, the largest relative difference
of ``lam`` between the paths and under the 1-ulp change, and the CPU time of both paths::

    python experiments/small_path_agreement.py --ids 0:120
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import setup, write_json  # noqa: E402


def _rel(a, b) -> np.ndarray:
    """Per sample ``max_j |a_j - b_j| / |b_j|`` (0 where both are 0)."""
    return ((a - b).abs() / b.abs()).nan_to_num(0.0).amax(1).numpy()


def compare(variant: str, ids, batch: int) -> dict:
    from torchplan.planner import small
    from torchplan.ship.batch import SolveConfig
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    cfg = SolveConfig(variant=variant)
    ps = sample_problems(SamplerConfig(), 2026, ids)
    rows, cpu = [], dict(small=0.0, batched=0.0)
    for T in sorted(set(ps.T.tolist())):
        g = ps.subset(ps.T == T)
        for k in range(0, len(g), batch):
            sl = slice(k, k + batch)

            def make(ulp=False):
                t = lambda a: torch.tensor(a[sl], dtype=torch.float64)  # noqa: E731
                lam0 = torch.nextafter(t(g.lam0), 2 * t(g.lam0)) if ulp else t(g.lam0)
                return cfg.problem(T=float(T), x0=t(g.x0), target=t(g.target), lam0=lam0, settings=cfg.settings())

            c0 = time.process_time()
            a = make().solve("priority")
            cpu["small"] += time.process_time() - c0
            old = small.SMALL_BATCH
            small.SMALL_BATCH = 0
            try:
                c0 = time.process_time()
                b = make().solve("priority")
                cpu["batched"] += time.process_time() - c0
                c = make(ulp=True).solve("priority")
            finally:
                small.SMALL_BATCH = old
            same = [a.status[j] == b.status[j] and a.iterations[j] == b.iterations[j]
                    and a.evaluations[j] == b.evaluations[j]
                    and all(a.info[f][j] == b.info[f][j] for f in ("freed", "freed_at", "fallbacks"))
                    for j in range(len(b.status))]
            for j, (pid, s, d_path, d_ulp) in enumerate(zip(g.problem_id[sl].tolist(), same, _rel(a.lam, b.lam),
                                                            _rel(c.lam, b.lam))):
                rows.append(dict(problem_id=pid, same_decisions=bool(s), status=b.status_labels()[j],
                                 freed=bool(b.info["freed"][j]), fallbacks=int(b.info["fallbacks"][j]),
                                 evaluations=int(b.evaluations[j]), lam_rel_paths=float(d_path),
                                 lam_rel_ulp=float(d_ulp)))
    same = [r for r in rows if r["same_decisions"]]
    held = [r for r in same if not r["freed"]]
    return dict(variant=variant, batch=batch, problems=len(rows), same_decisions=len(same),
                freed=sum(r["freed"] for r in rows), fallbacks=sum(r["fallbacks"] > 0 for r in rows),
                max_lam_rel_paths=max((r["lam_rel_paths"] for r in same), default=None),
                max_lam_rel_ulp=max((r["lam_rel_ulp"] for r in rows), default=None),
                max_lam_rel_paths_held=max((r["lam_rel_paths"] for r in held), default=None),
                cpu_s=cpu, rows=rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ids", default="0:120", help="START:STOP of the Monte Carlo problem ids")
    ap.add_argument("--batch", type=int, nargs=2, default=[1, 4], metavar=("B_SON_NOMOTO", "B_PAPER"),
                    help="problems per solve (at most SMALL_BATCH) for son-nomoto and paper")
    args = ap.parse_args(argv)
    setup(1)
    lo, hi = (int(v) for v in args.ids.split(":"))
    out = dict(ids=[lo, hi], torch=torch.__version__, load_average=os.getloadavg(), variants={})
    for variant, B in zip(("son-nomoto", "paper"), args.batch):
        r = out["variants"][variant] = compare(variant, np.arange(lo, hi), B)
        print(f"{variant}: {r['same_decisions']}/{r['problems']} the same decisions ({r['freed']} freed, "
              f"{r['fallbacks']} fell back); lam between the paths {r['max_lam_rel_paths']:.1e} "
              f"(held: {r['max_lam_rel_paths_held']:.1e}), under 1 ulp of lam0 {r['max_lam_rel_ulp']:.1e}; "
              f"CPU small {r['cpu_s']['small']:.1f} s, batched {r['cpu_s']['batched']:.1f} s", flush=True)
    print("wrote", write_json("small_path_agreement", out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
