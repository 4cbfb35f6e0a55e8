"""docs/architecture.md, "Two paths for a few samples" (``experiments/small_path_b1.py``,
``experiments/results/small_path_b1.json``)."""
from __future__ import annotations

from ._results import load_result

DOC = "docs/architecture.md"


def small_path_b1():
    """The B = 1 times of the two paths, per rule."""
    r = load_result("small_path_b1")
    parts = []
    for rule, v in r["rules"].items():
        parts.append(f"the {rule} rule {v['small_ms']:.1f} ms on the small path against {v['batched_ms']:.1f} ms "
                     f"on the batched rules ({v['ratio_batched_over_small']:.1f}x; {v['evaluations'][0]} evaluations "
                     "on both)")
    print(f"Measured on the paper problem (`son-nomoto`, B = 1, one thread, {r['cpu']}): " + "; ".join(parts)
          + " (`experiments/results/small_path_b1.json`).")


BLOCKS = {"small_path_b1": small_path_b1}
