"""README.md, the step rules' line of the documentation list: the default rule (``auto``) against the adaptive
and the fixed rule on the 1,000 problems (``experiments/results/montecarlo_steps.json``)."""
from __future__ import annotations

from ._results import load_result

DOC = "README.md"


def readme_defaults(res) -> str:
    """README's sentence on the default step rule (``auto``): success of it, the adaptive and the fixed rule
    on both variants."""
    run = {(r["variant"], r["step"]): r for r in res["runs"]}
    variants = list(dict.fromkeys(r["variant"] for r in res["runs"]))

    def a(v, st, m):
        return f"{100 * run[(v, st)]['modes'][m]['success_rate']:.1f} %"

    def more(st):
        return all(run[(v, st)]["modes"][m]["converged"] > run[(v, "fixed")]["modes"][m]["converged"]
                   for v in variants for m in ("single", "priority"))

    cells = "; ".join(f"`{v}` {a(v, 'auto', 'single')} / {a(v, 'auto', 'priority')} against "
                      f"{a(v, 'adaptive', 'single')} / {a(v, 'adaptive', 'priority')} with the adaptive rule and "
                      f"{a(v, 'fixed', 'single')} / {a(v, 'fixed', 'priority')} with the fixed rule" for v in variants)
    head = ("on the 1,000-problem study `auto` converges on more problems than the fixed rule in both variants "
            "and both modes" if more("auto") else "on the 1,000-problem study")
    return (f"{head} (single / priority, a priority-mode sample counting only where both levels converged: "
            f"{cells}; `experiments/results/montecarlo_steps.json`, [docs/montecarlo.md](docs/montecarlo.md))")


def doc_readme_step_defaults():
    print(readme_defaults(load_result("montecarlo_steps")))



BLOCKS = {"readme_step_defaults": doc_readme_step_defaults}
