"""Start-up of one solve from the shell: ``torchplan solve`` against ``import torch``, fresh processes, alternating.

Regenerates ``experiments/results/cli_startup.json`` (docs/benchmarks.md, "Start-up: one solve from the shell",
block ``cli_startup``; the start-up target of ``bench_speed_targets``)::

    PYTHONPATH=$PWD python experiments/cli_startup.py --baseline /path/to/tree/before --one-thread
    python experiments/render_docs.py docs/benchmarks.md

``--out NAME`` writes ``results/NAME.json`` (or a path ending in ``.json``).  The study (the commands, the
warm-up, the rounds, the target): :func:`torchplan.studies.bench_startup.measure_startup`.
"""
from __future__ import annotations

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

NAME = "cli_startup"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", "-n", type=int, default=7, help="rounds of the commands (default: 7)")
    ap.add_argument("--root", default=ROOT, help="the tree to measure (PYTHONPATH and working directory; default: this one)")
    ap.add_argument("--out", default=NAME, help=f"result file results/<OUT>.json or a .json path (default: {NAME})")
    ap.add_argument("--baseline", metavar="DIR", help="also time the solve command on this tree (solve_baseline)")
    ap.add_argument("--one-thread", action="store_true", help="also time the solve with OMP_NUM_THREADS=1 (solve_1thread)")
    ap.add_argument("--keep-env", action="store_true", help="keep PYTHONDONTWRITEBYTECODE if it is set")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat: at least 1")
    from torchplan.atomic import atomic_write_json
    from torchplan.studies.bench_startup import TARGET_S, measure_startup

    data = measure_startup(os.path.abspath(args.root), repeat=args.repeat, keep_env=args.keep_env,
                           baseline=None if args.baseline is None else os.path.abspath(args.baseline),
                           one_thread=args.one_thread, log=lambda s: print(s, flush=True))
    path = args.out if args.out.endswith(".json") else os.path.join(HERE, "results", args.out + ".json")
    atomic_write_json(path, data)
    print(f"solve {data['wall']['solve']['median']:.3f} s - import torch {data['wall']['import_torch']['median']:.3f} s "
          f"= {data['solve_minus_import_torch']:.3f} s (target {TARGET_S} s: {'met' if data['target_met'] else 'missed'}); "
          f"first solve in the process {data['first_solve_wall']['median']:.3f} s"
          + (f"; baseline solve {data['wall']['solve_baseline']['median']:.3f} s" if args.baseline else "")
          + f"; wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
