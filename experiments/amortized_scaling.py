"""Warm starts from a dataset against its size: the start's miss, the evaluations, and what fewer would ask.

Regenerates ``experiments/results/amortized_scaling.json`` and ``docs/figures/amortized_scaling.png``
(``docs/sensitivity.md``, "How far a lookup goes"): for each ship variant and mode, one dataset of
``max(--sizes)`` Monte Carlo problems (default: 40,000 in single mode, 160,000 in priority mode; the default
distribution and rule) solved once with its sensitivities, the ``--n-test`` held-out problems of
``experiments/amortized.py`` warm-started from its first ``N`` rows for each ``N``, and the planner's
contraction constant measured on their histories (:func:`torchplan.studies.amortized_scaling.scaling_study`).
One thread.  The file is rewritten after each variant and mode, merged with what it holds then: an
interruption keeps the finished ones, one process per variant can run in parallel, and a run of some
``--modes`` keeps the variant's other modes.  ``--plot-only`` redraws the figure from the file.

Usage: ``OMP_NUM_THREADS=1 python experiments/amortized_scaling.py [--variants son-nomoto paper]``, then
``python experiments/render_docs.py docs/sensitivity.md``.
"""
from __future__ import annotations

import argparse
import os

from _common import RESULTS, load_result, pyplot, record_variants, save_figure, setup

from torchplan.studies.amortized_scaling import scaling_study

NAME = "amortized_scaling"
#: the default dataset sizes per mode (priority mode: until the median reaches its goal on both variants)
SIZES = dict(single=(2500, 5000, 10000, 20000, 40000), priority=(2500, 5000, 10000, 20000, 40000, 80000, 160000))


def plot(res):
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ticks = set()
    for v, st in res["variants"].items():
        for mode, rec in st["modes"].items():
            ns = [int(n) for n in rec["sizes"]]
            ticks |= set(ns)
            rows = [rec["sizes"][str(n)] for n in ns]
            style = dict(marker="o", ls="-" if mode == "priority" else "--", label=f"{v} {mode} (goal {rec['goal']})")
            a1.loglog(ns, [r["miss_median"] for r in rows], **style)
            a1.axhline(rec["contraction"]["miss_for_goal"], color=a1.lines[-1].get_color(), lw=0.8, ls=":")
            a2.semilogx(ns, [100.0 * r["at_goal"] / r["n"] for r in rows], **style)
    a2.axhline(50.0, color="k", lw=0.8, ls=":")
    for ax in (a1, a2):
        ax.set_xticks(sorted(ticks), [f"{n / 1000:g}k" for n in sorted(ticks)])
        ax.minorticks_off()
    a1.set(xlabel="dataset problems N", ylabel="start's median miss [m]",
           title="first-order start (dotted: the miss the goal asks)")
    a2.set(xlabel="dataset problems N", ylabel="held-out problems converged [%]",
           title="within the goal's evaluations (dotted: the median)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    return fig


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="dataset sizes N (default: 2,500 to 40,000 in single mode, to 160,000 in priority mode)")
    ap.add_argument("--n-test", type=int, default=1000)
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--modes", nargs="+", default=["single", "priority"])
    ap.add_argument("--plot-only", action="store_true")
    args = ap.parse_args(argv)
    setup(threads=1)
    if not args.plot_only:
        def run(v, mode):
            return scaling_study(v, sizes=args.sizes or SIZES[mode], n_test=args.n_test, modes=(mode,),
                                 log=lambda m: print(m, flush=True))

        record_variants(os.path.join(RESULTS, NAME + ".json"),
                        [(v, lambda v=v, mode=mode: run(v, mode)) for v in args.variants for mode in args.modes])
    res = load_result(NAME)
    print(save_figure(plot(res), NAME))


if __name__ == "__main__":
    main()
