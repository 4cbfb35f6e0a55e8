"""Statistics, reports and figures of Monte Carlo convergence studies.

A study samples problems (:mod:`torchplan.studies.sampling`), solves them in
shards (:mod:`torchplan.studies.dataset`, through the one batch solve
:func:`torchplan.ship.batch.solve_batch`) and summarises the results table
here: success rates with Wilson intervals (the statistics themselves: :mod:`torchplan.studies.summary`), iteration and rudder statistics,
a Markdown report and figures.

CLI: ``torchplan montecarlo --n N --seed S --batch-size B --out DIR`` writes
``DIR/results.parquet`` (one row per problem and mode), ``summary.json``,
``summary.md`` and figures; see ``docs/montecarlo.md``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..ship.problem import PAPER
from .summary import describe, paired_difference_interval, quantiles, wilson_interval

# wilson_interval and paired_difference_interval live in .summary; imported here for the callers that use them from here
__all__ = ["summarize", "summary_markdown", "plot_study", "STATUSES"]

RUDDER_BOUND = PAPER["rudder_bound"]
#: the statuses every summary counts, each in a column of its own (others are counted where they occur)
STATUSES = ("converged", "max_iter", "diverged", "singular", "discretisation")


def summarize(table, *, bound: float = RUDDER_BOUND, by: str = "mode") -> dict:
    """Per-mode statistics of a results table (a ``pyarrow.Table``); ``by``: the column to group by.

    success = status ``converged``; iteration, end-point evaluation (where the table has an
    ``evaluations`` column) and rudder statistics over the converged rows; error statistics over all rows (finite values; ``nonfinite``
    counts the others).
    """
    d = table.to_pydict()
    out = {}
    for mode in dict.fromkeys(d[by]):
        idx = [i for i, m in enumerate(d[by]) if m == mode]
        status = [d["status"][i] for i in idx]
        conv = [i for i in idx if d["status"][i] == "converged"]
        n, k = len(idx), len(conv)
        lo, hi = wilson_interval(k, n)
        out[mode] = dict(
            n=n, converged=k, success_rate=k / n if n else float("nan"), success_rate_wilson95=[lo, hi],
            status_counts={s: status.count(s) for s in (*STATUSES, *sorted(set(status) - set(STATUSES)))},
            iterations_converged=describe([d["iterations"][i] for i in conv]),
            **({"evaluations_converged": describe([d["evaluations"][i] for i in conv])} if "evaluations" in d else {}),
            error_norm_all=describe([d["error_norm"][i] for i in idx]),
            error_norm_converged=describe([d["error_norm"][i] for i in conv]),
            fraction_error_below={f"{t:g}": sum(d["error_norm"][i] <= t for i in idx) / n if n else float("nan")
                                  for t in (1e-6, 1e-3, 1.0)},
            max_abs_rudder_converged=describe([d["max_abs_rudder"][i] for i in conv]),
            energy_converged=describe([d["energy"][i] for i in conv]),
            within_rudder_bound_converged=(sum(d["max_abs_rudder"][i] <= bound for i in conv) / k) if k else float("nan"),
            **_discretisation(d, idx, conv),
        )
    return out


def _discretisation(d: dict, idx: list, conv: list) -> dict:
    """The integrator's part of a mode's summary, where the table records it: the methods, the steps of the
    converged plans, and the distribution of the half-step error estimate (converged rows, and the rows that
    ended ``discretisation``)."""
    if "step_size" not in d:
        return {}
    out = dict(method=sorted({str(d["method"][i]) for i in idx if d["method"][i] is not None}),
               step_size_converged=describe([d["step_size"][i] for i in conv if d["step_size"][i] is not None]))
    est = [d["discretisation_error"][i] for i in conv if d["discretisation_error"][i] is not None]
    out["discretisation_error_converged"] = quantiles(est, (0.5, 0.9, 0.99, 1.0))
    bad = [d["discretisation_error"][i] for i in idx if d["status"][i] == "discretisation"
           and d["discretisation_error"][i] is not None]
    out["discretisation_error_failed"] = quantiles(bad, (0.5, 1.0))
    return out


def summary_markdown(summary: dict, *, title: str = "Monte Carlo study", config: dict | None = None) -> str:
    """A Markdown report of :func:`summarize`'s output."""
    lines = [f"# {title}", ""]
    if config:
        lines += ["```", json.dumps(config, indent=1, default=str), "```", ""]
    lines += ["| mode | n | success | 95 % Wilson | converged | max_iter | diverged | singular | discretisation | "
              "iter median | iter p90 | iter max | evaluations median | evaluations p90 | max ||e1|| (conv) | "
              "median max|delta| | within 0.175 |",
              "|" + "---|" * 17]
    for mode, s in summary.items():
        c, it, ru = s["status_counts"], s["iterations_converged"], s["max_abs_rudder_converged"]
        ev = s.get("evaluations_converged", {})
        lo, hi = s["success_rate_wilson95"]
        g = lambda d, k, f="{:.0f}": f.format(d[k]) if d and k in d else "-"  # noqa: E731
        lines.append(f"| {mode} | {s['n']} | {s['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | {c['converged']} | "
                     f"{c['max_iter']} | {c['diverged']} | {c['singular']} | {c.get('discretisation', 0)} | "
                     f"{g(it, 'median')} | {g(it, 'p90')} | "
                     f"{g(it, 'max')} | {g(ev, 'median')} | {g(ev, 'p90')} | {g(s['error_norm_converged'], 'max', '{:.2e}')} | {g(ru, 'median', '{:.3f}')} | "
                     f"{s['within_rudder_bound_converged']:.3f} |")
    if any("step_size_converged" in s for s in summary.values()):
        lines += ["", "Integration (converged plans): the method, the step the plan was solved and checked at, and "
                  "the half-step estimate of its end-point error on the continuous system "
                  "(`discretisation_error`; a row that ends `discretisation` failed it at the finest step allowed).", "",
                  "| mode | method | step min [s] | step median [s] | step max [s] | error median [m] | error p90 [m] | "
                  "error p99 [m] | error max [m] | failed: error max [m] |", "|" + "---|" * 10]
        for mode, s in summary.items():
            st, e, f = (s.get("step_size_converged") or {}), (s.get("discretisation_error_converged") or {}), \
                (s.get("discretisation_error_failed") or {})
            q = lambda d, k: next((f"{d[c]:.2e}" for c in (k, str(k)) if d and d.get(c) is not None), "-")  # noqa: E731
            lines.append(f"| {mode} | {'+'.join(s.get('method', [])) or '-'} | {g(st, 'min', '{:g}')} | "
                         f"{g(st, 'median', '{:g}')} | {g(st, 'max', '{:g}')} | {q(e, 0.5)} | {q(e, 0.9)} | "
                         f"{q(e, 0.99)} | {q(e, 1.0)} | {q(f, 1.0)} |")
    lines += ["", "Fraction of all rows with final ||e1|| below 1e-6 / 1e-3 / 1 m: "
              + "; ".join(f"{m} " + " / ".join(f"{v:.3f}" for v in s["fraction_error_below"].values())
                          for m, s in summary.items()), ""]
    return "\n".join(lines)


def plot_study(table, out_dir, *, bound: float = RUDDER_BOUND) -> list[str]:
    """Write the study's figures (PNG) into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = table.to_pydict()
    modes = list(dict.fromkeys(d["mode"]))
    status = np.array(d["status"])
    mode = np.array(d["mode"])
    its = np.array(d["iterations"])
    rud = np.array(d["max_abs_rudder"])
    tgt = np.array(d["target"])
    x0 = np.array(d["x0"])
    dist = np.hypot(tgt[:, 0] - x0[:, 0], tgt[:, 1] - x0[:, 1])
    heading = tgt[:, 2]
    conv = status == "converged"
    out_dir = Path(out_dir)
    paths = []

    def save(fig, name):
        p = out_dir / name
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(str(p))

    fig, ax = plt.subplots(figsize=(6, 4))
    hi = max(1, int(its.max()) if its.size else 1)
    bins = np.linspace(0, hi, 40)
    for m in modes:
        ax.hist(its[(mode == m) & conv], bins=bins, alpha=0.6, label=f"{m} (converged)")
    ax.set_xlabel("iterations [-]"), ax.set_ylabel("problems [-]"), ax.legend(), ax.set_title("Iterations to convergence")
    save(fig, "iterations_hist.png")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, x, label in ((axes[0], dist, "target distance [m]"), (axes[1], heading, "target heading [rad]")):
        edges = np.linspace(x.min(), x.max() + 1e-9, 11) if x.size else np.linspace(0, 1, 11)
        centres = 0.5 * (edges[1:] + edges[:-1])
        for m in modes:
            sel = mode == m
            rate = [conv[sel & (x >= a) & (x < b)].mean() if (sel & (x >= a) & (x < b)).any() else np.nan
                    for a, b in zip(edges[:-1], edges[1:])]
            ax.plot(centres, rate, "o-", label=m)
        ax.set_xlabel(label), ax.set_ylabel("success rate [-]"), ax.set_ylim(-0.05, 1.05), ax.legend()
    fig.suptitle("Success rate")
    save(fig, "success_vs_distance_heading.png")

    fig, axes = plt.subplots(1, len(modes), figsize=(5.5 * len(modes), 5), squeeze=False)
    colours = dict(converged="tab:green", max_iter="tab:orange", diverged="tab:red", singular="tab:purple",
                   discretisation="tab:brown")
    for ax, m in zip(axes[0], modes):
        for s, c in colours.items():
            sel = (mode == m) & (status == s)
            if sel.any():
                ax.scatter(tgt[sel, 1], tgt[sel, 0], s=8, c=c, label=f"{s} ({int(sel.sum())})")
        ax.plot([x0[0, 1]] if len(x0) else [0], [x0[0, 0]] if len(x0) else [0], "k^", ms=9, label="x0")
        ax.set_xlabel("e [m]"), ax.set_ylabel("n [m]"), ax.set_aspect("equal"), ax.set_title(m), ax.legend(fontsize=7)
    save(fig, "targets_outcome.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    top = max(bound * 1.5, float(rud[conv].max()) if conv.any() else bound)
    bins = np.linspace(0, top, 40)
    for m in modes:
        ax.hist(rud[(mode == m) & conv], bins=bins, alpha=0.6, label=m)
    ax.axvline(bound, color="k", ls="--", label=f"bound {bound} rad")
    ax.set_xlabel("max |delta| [rad] (converged)"), ax.set_ylabel("problems [-]"), ax.legend()
    save(fig, "max_rudder_hist.png")
    return paths
