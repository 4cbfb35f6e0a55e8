"""Reproduction study of the paper's ship experiment (docs/paper_reproduction.md).

Grid: model variant {paper, son-nomoto} x omega in {2 pi/T, pi/T, 4 pi/T}
x (stop at primary convergence | continue up to N extra iterations) x both
algorithms.  Each (variant, omega) cell is ONE batched solve of both
algorithms with ``extra_iterations = N`` and the per-iteration record of
``lam``: the "stop" reading is the iterate at the first iteration with
``||e_1|| <= tol`` (what a run with ``extra_iterations = 0`` returns), the
"continue" reading is the end of the run.

Every cell is written to ``OUT/cells/<variant>_w<k>piT.json`` (atomically) as
soon as it finishes; finished cells are skipped on a rerun, so an interrupted
study resumes where it stopped.  ``--summary`` only collects the cells into
``OUT/summary.json`` and prints the table; ``--report`` also writes the
figures of docs/paper_reproduction.md to ``docs/figures/`` and prints its
markdown tables (claims evaluated per cell and reading).

    OMP_NUM_THREADS=1 python experiments/paper_reproduction.py [--variant paper] [--extra 500]
    python experiments/paper_reproduction.py --summary --report
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from torchplan.atomic import atomic_write_text  # noqa: E402
from torchplan.ship.paper import ALGORITHMS, run_paper, write_figures  # noqa: E402
from torchplan.ship.problem import PAPER, ShipProblem  # noqa: E402
from torchplan.integrate import Integrator  # noqa: E402

VARIANTS = ("paper", "son-nomoto")
OMEGA_K = (2, 1, 4)  # omega = k pi / T


def cell_name(variant: str, k: int) -> str:
    return f"{variant}_w{k}piT"


def run_cell(variant: str, k: int, *, extra: int, max_iter: int, dt: float, progress: bool) -> dict:
    omega = k * math.pi / PAPER["T"]
    run = run_paper(variant, omega=omega, max_iter=max_iter, extra_iterations=extra, dt=dt, progress=progress)
    return dict(cell=cell_name(variant, k), variant=variant, omega_k=k, omega=omega,
                config=run.config, wall_time=run.wall_time,
                stop=run.rows("stop"), final=run.rows("final"), history=run.history_dict())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/paper_reproduction")
    ap.add_argument("--variant", choices=VARIANTS, action="append", help="repeatable; default both")
    ap.add_argument("--omega-k", type=int, action="append", help="omega = k pi/T; repeatable; default 2 1 4")
    ap.add_argument("--extra", type=int, default=500, help="extra iterations after primary convergence")
    ap.add_argument("--max-iter", type=int, default=1000, help="total update budget per run")
    ap.add_argument("--dt", type=float, default=2.0)
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--summary", action="store_true", help="only collect finished cells")
    ap.add_argument("--report", action="store_true", help="write docs/figures/ and print the markdown tables")
    ap.add_argument("--docs", default="docs", help="folder of paper_reproduction.md (with --report)")
    ap.add_argument("--source", action="append", help="with --summary: grid folders (cells/*.json) and `torchplan "
                    "paper` output folders (results.json) to collect; repeatable; default --out")
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    cells_dir = os.path.join(args.out, "cells")
    os.makedirs(cells_dir, exist_ok=True)
    if not args.summary:
        for k in args.omega_k or OMEGA_K:
            for variant in args.variant or VARIANTS:
                path = os.path.join(cells_dir, cell_name(variant, k) + ".json")
                if os.path.exists(path):
                    print(f"{cell_name(variant, k)}: done already ({path})", flush=True)
                    continue
                t0 = time.perf_counter()
                cell = run_cell(variant, k, extra=args.extra, max_iter=args.max_iter, dt=args.dt,
                                progress=args.progress)
                atomic_write_text(path, json.dumps(cell, indent=1) + "\n")
                print(f"{cell_name(variant, k)}: {time.perf_counter() - t0:.0f} s -> {path}", flush=True)
    cells, histories = collect(args.source or [args.out])
    atomic_write_text(os.path.join(args.out, "summary.json"), json.dumps(cells, indent=1) + "\n")
    if args.report:
        report(cells, histories, args.docs)
        return 0
    hdr = f"{'cell':<18} {'reading':<8} {'algorithm':<9} {'status':<9} {'iter':>5} {'||e1||':>9} {'thrust':>10} {'max|d|':>7} {'energy':>8} {'out':>6}"
    print(hdr)
    for c in cells:
        for reading in ("stop", "final"):
            for r in c[reading]:
                print(f"{c['cell']:<18} {reading:<8} {r['algorithm']:<9} {r['status']:<9} {r['iterations']:>5} "
                      f"{r['error_norm']:>9.2e} {r['thrust']:>10.1f} {r['max_abs_rudder']:>7.4f} {r['energy']:>8.4f} "
                      f"{r['fraction_outside_bound']:>6.3f}")
    return 0


BOUND = PAPER["rudder_bound"]
OMEGA_LABEL = {2: "2π/T", 1: "π/T", 4: "4π/T"}


def claims(rows: list[dict]) -> dict:
    """The paper's claims evaluated on one (cell, reading): True/False per claim; the rudder and
    energy claims are None (not applicable) unless both algorithms converged."""
    s, p = rows
    both = all(r["status"] == "converged" for r in rows)
    return dict(
        under_500=all(r["first_convergence"] is not None and r["first_convergence"] < 500 for r in rows),
        thrust_300kN=all(abs(r["thrust"] - 3e5) / 3e5 < 0.01 for r in rows),
        single_leaves_band=s["max_abs_rudder"] > BOUND if both else None,
        priority_inside_band=p["max_abs_rudder"] <= BOUND if both else None,
        priority_less_energy=p["energy"] < s["energy"] if both else None,
    )


def yn(v) -> str:
    return "n/a" if v is None else ("yes" if v else "**no**")


def load_paper_output(folder: str) -> tuple[dict, dict]:
    """A ``torchplan paper`` output folder as a cell (``extra_iterations = 0``: stop = final)."""
    with open(os.path.join(folder, "results.json"), encoding="utf-8") as fh:
        doc = json.load(fh)
    cfg = doc["config"]
    k = round(cfg["omega"] * cfg["T"] / math.pi, 9)
    cell = dict(cell=f"{cfg['variant']}_w{k:g}piT_dt{cfg['dt']:g}_paper", variant=cfg["variant"], omega_k=int(k),
                omega=cfg["omega"], config=cfg, wall_time=doc["results"][0]["wall_time"], source=folder,
                stop=doc["stop_at_primary"] or doc["results"], final=doc["results"])
    return cell, doc["history"]


def collect(folders: list[str]) -> tuple[list[dict], dict]:
    """Cells of grid folders (``cells/*.json``) and ``torchplan paper`` folders (``results.json``)."""
    cells, histories = [], {}
    for folder in folders:
        if os.path.exists(os.path.join(folder, "results.json")):
            c, h = load_paper_output(folder)
            cells.append(c)
            histories[c["cell"]] = h
            continue
        cdir = os.path.join(folder, "cells")
        for name in sorted(os.listdir(cdir)) if os.path.isdir(cdir) else []:
            if name.endswith(".json") and not name.startswith("."):
                with open(os.path.join(cdir, name), encoding="utf-8") as fh:
                    c = json.load(fh)
                c["cell"] = f"{c['cell']}_dt{c['config']['dt']:g}_x{c['config']['extra_iterations']}"
                c["source"] = folder
                histories[c["cell"]] = c.pop("history", None)
                cells.append(c)
    order = {k: i for i, k in enumerate(OMEGA_K)}
    cells.sort(key=lambda c: (order.get(c["omega_k"], 9), c["variant"] != "paper", c["config"]["dt"],
                              c["config"]["extra_iterations"]))
    return cells, histories


def report(cells: list[dict], histories: dict, docs: str) -> None:
    """Figures under ``docs/figures/`` (the 2 pi/T cells) and the markdown tables on stdout."""
    import matplotlib

    matplotlib.use("Agg")
    from torchplan.ship.paper import EXTRA_FIGURES, FIGURES

    figdir = os.path.join(docs, "figures")
    allnames = {**FIGURES, **EXTRA_FIGURES}
    for c in cells:
        if c["omega_k"] != 2:
            continue
        cfg = c["config"]
        prob = ShipProblem(variant=c["variant"], omega=c["omega"])
        integ = Integrator(step_size=cfg["dt"])
        extra = cfg["extra_iterations"]
        if extra == 0:  # a stopped run: all figures (the paper's Figs 1-6 for variant paper)
            full = c["variant"] == "paper" and cfg["dt"] == 2.0
            prefix = f"{c['variant']}_" if cfg["dt"] == 2.0 else f"{c['variant']}_dt{cfg['dt']:g}_"
            readings = [("final", prefix, list(allnames) if full else ["route_both", "rudder_both", "convergence"],
                         "stop at primary convergence")]
        else:
            readings = [("stop", f"{c['variant']}_dt{cfg['dt']:g}_stop_", ["route_both", "rudder_both"],
                         "stop at primary convergence"),
                        ("final", f"{c['variant']}_extra{extra}_dt{cfg['dt']:g}_", ["route_both", "rudder_both", "convergence"],
                         f"+ up to {extra} extra iterations")]
        for reading, prefix, keys, what in readings:
            lam = torch.tensor([r["lam"] for r in c[reading]], dtype=torch.float64)
            tag = f"(variant {c['variant']}, ω = 2π/T, dt = {cfg['dt']:g} s, {what})"
            names = {k: prefix + v for k, v in allnames.items()}
            hist = histories[c["cell"]]
            if reading == "stop":  # the history a run with extra_iterations = 0 has
                hist = {a: {k: v[: r["iterations"] + 1] for k, v in hist[a].items()} for a, r in zip(ALGORITHMS, c["stop"])}
            for path in write_figures(figdir, problem=prob, lam=lam, history=hist, integrator=integ,
                                      names=names, tag=tag):
                if os.path.basename(path) not in [names[k] for k in keys]:
                    os.unlink(path)
    print(grid_table(cells))
    print()
    print("| variant | ω | dt [s] | reading | both < 500 it. | thrust ≈ 300 kN | single leaves ±0.175 | "
          "priority inside ±0.175 | priority less energy (ratio) |")
    print("|---|---|---:|---|---|---|---|---|---|")
    for c in cells:
        for reading in readings_of(c):
            cl = claims(c[reading])
            s_, p_ = c[reading]
            print(f"| {c['variant']} | {OMEGA_LABEL[c['omega_k']]} | {c['config']['dt']:g} | {reading_label(c, reading)} | "
                  f"{yn(cl['under_500'])} | {yn(cl['thrust_300kN'])} | {yn(cl['single_leaves_band'])} "
                  f"({s_['max_abs_rudder']:.3f}) | {yn(cl['priority_inside_band'])} ({p_['max_abs_rudder']:.3f}) | "
                  f"{yn(cl['priority_less_energy'])} ({p_['energy'] / s_['energy']:.3f}) |")


def readings_of(c: dict) -> tuple[str, ...]:
    return ("stop",) if c["config"]["extra_iterations"] == 0 else ("stop", "final")


def reading_label(c: dict, reading: str) -> str:
    return "stop" if reading == "stop" else f"+{c['config']['extra_iterations']} extra"


CELLS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "paper_reproduction_cells.json")


def _cells() -> dict:
    """cell name -> cell of ``docs/paper_reproduction_cells.json`` (the committed cells of this study)."""
    with open(CELLS, encoding="utf-8") as fh:
        cells = json.load(fh)
    for c in cells:  # the fields that collect() adds
        c.setdefault("variant", c["config"]["variant"])
        c.setdefault("omega_k", round(c["config"]["omega"] * c["config"]["T"] / math.pi))
    return {c["cell"]: c for c in cells}


def _minus(text: str) -> str:
    return text.replace("-", "−")


def default_table(variant: str) -> str:
    """The table of the default case at dt = 2 s (``torchplan paper``), from its cell."""
    c = _cells()[f"{variant}_w2piT_dt2_torchplan_paper"]
    names = {"single": "single-task", "priority": "task-priority"}
    lines = ["| algorithm | status | iterations | final ‖e1‖ | λ | thrust [kN] | max abs δ [rad] | rudder energy ½λᵀQλ | "
             f"time with abs δ > {c['config']['rudder_bound']:g} | wall time [s] |",
             "|---|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in c["stop"]:
        lam = ", ".join(_minus(f"{v:.6g}") for v in r["lam"])
        lines.append(f"| {names[r['algorithm']]} | {r['status']} | {r['iterations']} | {r['error_norm']:.3e} | ({lam}) | "
                     f"{r['thrust'] / 1e3:.6f} | {r['max_abs_rudder']:.4f} | {r['energy']:.4f} | "
                     f"{100 * r['fraction_outside_bound']:.1f} % | {r['wall_time']:.1f} |")
    return "\n".join(lines)


def step_size_check() -> str:
    """"Step size, honestly": the default cases at dt = 2 s against dt = 10 s, and the failing cells at dt = 10 s."""
    cells = _cells()
    its, digits, lam = [], [], []
    for v in VARIANTS:
        a, b = cells[f"{v}_w2piT_dt2_torchplan_paper"]["stop"], cells[f"{v}_w2piT"]["stop"]
        its.append("/".join(str(r["iterations"]) for r in a))
        assert [r["iterations"] for r in a] == [r["iterations"] for r in b]
        for x, y in zip(a, b):
            for k in ("max_abs_rudder", "energy"):
                digits.append(-math.log10(max(abs(x[k] - y[k]) / abs(x[k]), 1e-17)))
            lam.append(max(abs(p - q) / max(abs(p), 1e-300) for p, q in zip(x["lam"], y["lam"]) if abs(p) > 1e-3))
    p4, s4, s1 = cells["paper_w4piT"]["stop"], cells["son-nomoto_w4piT"]["stop"], cells["son-nomoto_w1piT"]["stop"]
    lam_e = f"{max(lam):.0e}".replace("e-0", "e-")
    return "\n".join([
        f"iteration counts ({' and '.join(its)}) and the same max |δ| and energy to at least {math.floor(min(digits)):.0f}",
        f"significant digits, λ to {lam_e} relative (grid table below). At dt = {cells['paper_w4piT']['config']['dt']:g} s, "
        f"`paper`, 4π/T ends `{p4[0]['status']}` after {p4[0]['iterations']} update;",
        f"`son-nomoto`, 4π/T ends `{s4[0]['status']}` after {s4[0]['iterations']} iterations (‖e1‖ = "
        f"{s4[0]['error_norm']:.0f} m); `son-nomoto`, π/T",
        f"ends `{s1[0]['status']}`, the values non-finite at iterations {s1[0]['iterations']} and {s1[1]['iterations']} "
        "(`docs/paper_reproduction_cells.json`).",
        "These failures were re-checked at dt = 2 s where that was cheap and behaved the same way",
        "(the same divergence, the same `singular` stop, the same runaway of the rudder amplitudes);",
        "those re-check runs were not kept, so their figures are not quoted here.",
    ])


def doc_default_paper():
    print(default_table("paper"))


def doc_default_son_nomoto():
    print(default_table("son-nomoto"))


def doc_step_size_check():
    print(step_size_check())


def grid_table(cells: list[dict]) -> str:
    """The grid table: one row per cell, reading and algorithm."""
    lines = ["| variant | ω | dt [s] | reading | algorithm | status | iterations (first ‖e1‖ ≤ 1e-6) | final ‖e1‖ | "
             "thrust Γ [N] | max abs δ [rad] | time abs δ > 0.175 | rudder energy | λ₂..λ₅ |",
             "|---|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for c in cells:
        for reading in readings_of(c):
            for r in c[reading]:
                lam = ", ".join(f"{v:.4f}" for v in r["lam"][1:])
                first = r["first_convergence"] if r["first_convergence"] is not None else "never"
                lines.append(f"| {c['variant']} | {OMEGA_LABEL[c['omega_k']]} | {c['config']['dt']:g} | "
                             f"{reading_label(c, reading)} | {r['algorithm']} | {r['status']} | {r['iterations']} ({first}) | "
                             f"{r['error_norm']:.2e} | {r['thrust']:.4f} | {r['max_abs_rudder']:.4f} | "
                             f"{100 * r['fraction_outside_bound']:.1f} % | {r['energy']:.4f} | {lam} |")
    return "\n".join(lines)


GRID_ORDER = ("paper_w2piT_dt2_torchplan_paper", "paper_w2piT", "son-nomoto_w2piT_dt2_torchplan_paper", "son-nomoto_w2piT",
              "paper_w1piT", "son-nomoto_w1piT", "paper_w4piT", "son-nomoto_w4piT")


def doc_grid_table():
    cells = _cells()
    print(grid_table([cells[n] for n in GRID_ORDER]))


def claims_doc_table(cells: list[dict]) -> str:
    """The table of "Which claims hold, under which reading" (the claims of :func:`claims`, with the figures
    behind each verdict)."""
    lines = ["| variant | ω | dt [s] | reading | both reach the target in < 500 it. | thrust ≈ 300 kN | single-task rudder "
             f"leaves ±{BOUND:g} (max abs δ) | task-priority rudder stays inside (max abs δ) | less energy with priority "
             "(ratio E_prio / E_single) |", "|---|---|---:|---|---|---|---|---|---|"]
    for c in cells:
        for reading in readings_of(c):
            rows = c[reading]
            cl, (s_, p_) = claims(rows), rows
            st = [r["status"] for r in rows]
            if cl["under_500"]:
                reach = "yes" + (f" ({s_['iterations']}, {p_['iterations']})" if reading == "stop" else "")
            elif "max_iter" in st:
                r = rows[st.index("max_iter")]
                reach = f"**no** ({r['algorithm']}: ‖e1‖ = {r['error_norm']:.2g} m after {r['iterations']})"
            elif st == ["diverged", "diverged"]:
                reach = "**no** (both diverge" + (" at the 1st update)" if s_["iterations"] == p_["iterations"] == 1 else ")")
            elif st[0] == st[1]:
                reach = f"**no** (both {st[0]}" + (f" at {s_['iterations']})" if s_["iterations"] == p_["iterations"] else ")")
            else:
                reach = f"**no** ({', '.join(st)})"
            if cl["single_leaves_band"] is None:
                rest = ["n/a", "n/a", "n/a"]
            else:
                ratio = p_["energy"] / s_["energy"]
                less = yn(cl["priority_less_energy"])
                rest = [f"{yn(cl['single_leaves_band'])} ({s_['max_abs_rudder']:.3f})",
                        f"{yn(cl['priority_inside_band'])} ({p_['max_abs_rudder']:.3f})",
                        (f"{less}, barely ({ratio:.5f})" if less == "yes" and ratio > 0.999 else f"{less} ({ratio:.3f})")]
            lines.append(f"| {c['variant']} | {OMEGA_LABEL[c['omega_k']]} | {c['config']['dt']:g} | {reading_label(c, reading)} | "
                         + " | ".join([reach, yn(cl["thrust_300kN"])] + rest) + " |")
    return "\n".join(lines)


def doc_claims_table():
    cells = _cells()
    print(claims_doc_table([cells[n] for n in GRID_ORDER]))


def claims_3_to_5() -> str:
    """Claims 3-5 and "Stop vs continue" (the default cells at dt = 2 s; the extra iterations of the dt = 10 s cells;
    the projected gradients of ``experiments/results/stationarity.json``)."""
    cells = _cells()
    d = {v: cells[f"{v}_w2piT_dt2_torchplan_paper"]["stop"] for v in VARIANTS}
    (ps, pp), (ss, sp) = d["paper"], d["son-nomoto"]
    pct = lambda r: f"{100 * r['fraction_outside_bound']:.1f} %"  # noqa: E731
    rel = lambda a, b: (b["energy"] - a["energy"]) / a["energy"]  # noqa: E731
    ten = {v: cells[f"{v}_w2piT"] for v in VARIANTS}
    e_stop = {v: ten[v]["stop"][1]["energy"] for v in VARIANTS}
    e_fin = {v: ten[v]["final"][1]["energy"] for v in VARIANTS}
    dd = max(abs(ten[v]["final"][i]["max_abs_rudder"] - ten[v]["stop"][i]["max_abs_rudder"]) for v in VARIANTS for i in (0, 1))
    err = max(r["error_norm"] for v in VARIANTS for r in ten[v]["final"])
    st_path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "stationarity.json")
    with open(st_path, encoding="utf-8") as fh:
        st = {(r["variant"], r["reading"], r["algorithm"]): r["P1_Qlam_over_Qlam"] for r in json.load(fh)["rows"] if r["dt"] == 10.0}
    e = lambda x: f"{x:.1e}".replace("e-0", "e-")  # noqa: E731
    sn_single = st[("son-nomoto", "stop", "single")]
    dd_text = "5e-6" if dd < 5e-6 else f"{dd:.0e}".replace("e-0", "e-")
    err_text = f"{err:.0e}".replace("e-", "e-").replace("e-0", "e-")
    return "\n".join([
        f"**Claim 3 — the single-task rudder leaves the ±{BOUND:g} rad band.** Holds for the `paper`",
        f"variant (max |δ| = {ps['max_abs_rudder']:.3f} rad, outside the band {pct(ps)} of the time), fails for the",
        f"`son-nomoto` variant (max |δ| = {ss['max_abs_rudder']:.3f} rad, "
        + ("never outside)." if ss["fraction_outside_bound"] == 0 else f"outside {pct(ss)}).") ,
        "",
        "**Claim 4 — the task-priority rudder stays inside the band.** Fails for the `paper`",
        f"variant (max |δ| = {pp['max_abs_rudder']:.3f} rad, outside {pct(pp)} of the time; the rudder curves of the two",
        f"algorithms are almost on top of each other), holds for `son-nomoto` ({sp['max_abs_rudder']:.3f} rad) — but",
        "there the single-task rudder stays inside too, so under no reading do claims 3 and 4 hold",
        "together. Continuing for 500 more iterations does not change this: see below.",
        "",
        "**Claim 5 — the task-priority algorithm uses less rudder energy.** Holds in every",
        f"converged case, strongly for `son-nomoto` ({sp['energy']:.4f} vs {ss['energy']:.4f}, "
        f"{_minus(f'{100 * rel(ss, sp):.0f}')} %), negligibly for",
        f"`paper` ({pp['energy']:.4f} vs {ps['energy']:.4f}, {_minus(f'{100 * rel(ps, pp):.3f}')} %).",
        "",
        "**Stop vs continue.** Continuing up to 500 iterations after primary convergence changes",
        f"nothing measurable: the task-priority rudder energy goes from {e_stop['paper']:.10f} to",
        f"{e_fin['paper']:.10f} (`paper`) and from {e_stop['son-nomoto']:.10f} to {e_fin['son-nomoto']:.10f} "
        f"(`son-nomoto`), max |δ| by",
        f"< {dd_text} rad, while ‖e1‖ drops to ~{err_text}. The reason: at the moment the primary task",
        "converges, the task-priority iterate is already close to a stationary point of the energy on",
        "the solution set — the energy gradient projected on the null space of J1, ‖P1 Qλ‖ / ‖Qλ‖, is",
        f"{e(st[('paper', 'stop', 'priority')])} (`paper`) and {e(st[('son-nomoto', 'stop', 'priority')])} (`son-nomoto`) "
        f"there and {e(st[('paper', 'final', 'priority')])} and {e(st[('son-nomoto', 'final', 'priority')])} after the 500 extra",
        f"iterations, against {e(st[('paper', 'stop', 'single')])} and {sn_single:.2g} "
        "at the single-task solutions (dt = 10 s cells;",
        "`experiments/results/stationarity.json`, from `experiments/stationarity.py`). The paper's",
        "stopping rule is therefore not what limits the energy task here.",
    ])


def doc_claims_3_to_5():
    print(claims_3_to_5())


def claims_1_2() -> str:
    """Claims 1 and 2 (the cells of ``docs/paper_reproduction_cells.json``, the π/T history included)."""
    cells = _cells()
    default = [r for v in VARIANTS for r in cells[f"{v}_w2piT_dt2_torchplan_paper"]["stop"]]
    its = sorted(r["iterations"] for r in default)
    p1 = cells["paper_w1piT"]
    s1, q1 = p1["stop"]
    h = p1["history"]["priority"]["error_norm"]
    p4, s4 = cells["paper_w4piT"]["stop"], cells["son-nomoto_w4piT"]["stop"]
    conv = [r for c in cells.values() for rd in readings_of(c) for r in c[rd] if r["status"] == "converged"]
    bad = [r for c in cells.values() for rd in readings_of(c) for r in c[rd] if r["status"] != "converged"]
    dconv = max(abs(r["thrust"] - 3e5) for r in conv)
    dbad = max(abs(r["thrust"] - 3e5) for r in bad)
    bound_conv = next(b for b in (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3) if dconv < b)
    return "\n".join([
        "**Claim 1 — both algorithms reach the target in under 500 iterations.** Holds for",
        f"ω = 2π/T in both variants ({its[0]}–{its[-1]} iterations, ‖e1‖ < 1e-6, pinned in",
        "`tests/ship/test_paper_case.py`). It fails for the other two frequencies in both variants: at π/T the",
        f"`paper` single-task run converges ({s1['iterations']} iterations, but with max |δ| = "
        f"{s1['max_abs_rudder']:.2f} rad) while the",
        f"task-priority run stalls and slowly drifts away (‖e1‖ = {h[250]:.2g} m at iteration 250,",
        f"{q1['error_norm']:.2g} m at {q1['iterations']}: the error grows while the energy term is active, which the "
        "single-task",
        "run, identical but for γ2 = 0, does not show; not analysed further); the `son-nomoto` runs",
        "at π/T grow the rudder amplitude without bound (tens of radians) until the values are",
        f"non-finite. At 4π/T the very first update of the `paper` variant asks for a {p4[0]['max_abs_rudder']:.1f} rad",
        "rudder and the values at that control are non-finite; the `son-nomoto` variant reaches a",
        f"numerically singular J1 J1ᵀ after {s4[0]['iterations']} iterations at ‖e1‖ = {s4[0]['error_norm']:.0f} m. "
        "So the claim holds",
        "under the natural reading ω = 2π/T only, which suggests that the paper used it.",
        "",
        "**Claim 2 — thrust stays about 300 kN.** Holds everywhere, but for a reason that makes it",
        f"uninformative: thrust moves by less than {bound_conv:.0e} N in every converged run (by at most".replace("e-0", "e-"),
        f"{dbad:.2g} N even in the diverging ones). The end-point Jacobian's thrust column is tiny against",
        "the rudder columns (in metres per newton against metres per radian; the column norms were",
        "measured at the solution but not kept in a result file),",
        "so the Euclidean pseudo-inverse, which minimises ‖Δλ‖, practically never moves λ1. Thrust",
        "is fixed by the initial guess λ0, not chosen by the planner. To let the planner use",
        "thrust one needs the weighted inner product of the paper's R(t) (or any metric that",
        "scales λ1 to the rudder coefficients); with it the thrust claim would become a real test.",
    ])


def doc_claims_1_2():
    print(claims_1_2())


def closing_note() -> str:
    """The closing note (the default cells at dt = 2 s)."""
    cells = _cells()
    ps, pp = cells["paper_w2piT_dt2_torchplan_paper"]["stop"]
    ss, sp = cells["son-nomoto_w2piT_dt2_torchplan_paper"]["stop"]
    dth = max(abs(r["thrust"] - 3e5) for r in (ps, pp))
    bound = next(b for b in (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3) if dth < b)
    out = round(100 * min(ps["fraction_outside_bound"], pp["fraction_outside_bound"]))
    out2 = round(100 * max(ps["fraction_outside_bound"], pp["fraction_outside_bound"]))
    outs = f"{out} %" if out == out2 else f"{out}-{out2} %"
    e_p = 100 * (ps["energy"] - pp["energy"]) / ps["energy"]
    e_s = 100 * (sp["energy"] - ss["energy"]) / ss["energy"]
    return "\n".join([
        "Under the default settings (`torchplan paper`: variant `paper`, ω = 2π/T, RK4 dt = 2 s,",
        "stop at ‖e1‖ ≤ 1e-6) both algorithms converge in "
        + (f"{ps['iterations']} iterations" if ps["iterations"] == pp["iterations"]
           else f"{ps['iterations']} / {pp['iterations']} iterations") + "; thrust stays at",
        f"300 kN (to {bound:.0e} N); the single-task rudder reaches {ps['max_abs_rudder']:.4f} rad and the task-priority "
        "rudder".replace("e-0", "e-"),
        f"{pp['max_abs_rudder']:.4f} rad, both outside ±{BOUND:g} rad for {outs} of the time; the rudder energy is "
        f"{ps['energy']:.4f}",
        f"(single) vs {pp['energy']:.4f} (priority). Of the paper's claims, \"< 500 iterations\", \"≈ 300 kN\", \"the",
        "single-task rudder leaves the band\" and \"less energy with priority\" hold (the thrust claim",
        f"trivially, the energy claim by {e_p:.3f} %); \"the task-priority rudder stays inside the band\"",
        f"does not. With the `son-nomoto` sign (dt = 2 s too: {ss['iterations']} and {sp['iterations']} iterations) "
        f"the energy saving is real ({_minus(f'{e_s:.0f}')} %) and the",
    ])


def doc_closing_note():
    print(closing_note())


def doc_closing_note_paragraph():
    """``doc_closing_note`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    doc_closing_note()
    print('priority rudder stays inside the band, but so does the single-task rudder. No reading of the\ngrid reproduces all five claims at once; continuing after primary convergence changes\nnothing, and at the other two basis frequencies the two algorithms do not both converge\n(only the `paper`-variant single-task run at π/T does).')


if __name__ == "__main__":
    if sys.argv[1:] == ["--doc"]:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _common import fill_docs

        print(", ".join(fill_docs("paper_reproduction", globals())))
        sys.exit(0)
    sys.exit(main())
