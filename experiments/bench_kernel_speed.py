"""The generated C++ kernel alone (``tp_sens``, one worker) of two source trees, side by side.

    python experiments/bench_kernel_speed.py --before /path/to/main --after $PWD

Each tree runs in its own subprocess (``PYTHONPATH=<tree>``, one torch thread, ``TORCHPLAN_KERNEL_THREADS=1``),
so each compiles and loads the kernel its own code generator writes (the library cache is keyed by the
source).  The subprocesses alternate, ``--rounds`` times per batch size, and each times ``--reps`` calls
of the prepared kernel call (:meth:`~torchplan.integrate.kernel.cpu.KernelBackend.prepare`: one
library call on fresh output tensors, what the planner calls every iteration) on the paper case
(son-nomoto ship, 750 RK4 steps of 2 s, sensitivities included) at the bench's sample problems.  Times
are the calling thread's CPU time (``time.thread_time``), the minimum and the median over all calls of
all rounds; ``sample_iterations_per_s`` = B / minimum (one sample-iteration = one rollout with its
variational equations of one sample).  The load average is recorded before and after.

Differences: the largest relative difference (max |a - b| / max |b|) of ``x_T`` and ``xi_T`` between the
trees, over the whole batch, and of each tree against ``torchdiffeq.odeint`` (the reference backend,
``Integrator(backend="torchdiffeq")``) on the first ``--ref-samples`` samples.

Writes ``results/kernel_speed.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _commit(path: str) -> dict:
    def git(*a):
        try:
            return subprocess.run(["git", "-C", path, *a], capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    dirty = [ln.split(maxsplit=1)[-1] for ln in (git("status", "--porcelain", "--untracked-files=no") or "").splitlines()]
    kernel = git("rev-parse", "HEAD:torchplan/integrate/kernel")  # tree hash of the kernel's sources
    return dict(commit=git("rev-parse", "HEAD"), branch=git("rev-parse", "--abbrev-ref", "HEAD"),
                kernel_sources_tree=kernel, modified_files=dirty,
                kernel_sources_modified=any(f.startswith(("torchplan/integrate/", "torchplan/systems/", "torchplan/ship/"))
                                            for f in dirty))


def child(args) -> int:
    """One tree, one batch size: time ``--reps`` prepared kernel calls, save the end points."""
    import torch

    torch.set_num_threads(1)
    import torchplan
    from torchplan.integrate import Integrator, rollout
    from torchplan.integrate.backend import RolloutRequest
    from torchplan.integrate.kernel import cpu as kcpu
    from torchplan.ship.problem import paper_problem
    from torchplan.studies.bench_timing import sample_problems

    prob = paper_problem("son-nomoto")
    system, basis = prob.system, prob.basis
    integ = Integrator(step_size=2.0, backend="kernel")
    sp = sample_problems(max(args.batch, 8), seed=0)
    x0, lam = sp.x0[:args.batch].contiguous(), sp.lam0[:args.batch].contiguous()
    req = RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=prob.T, integrator=integ, times=None,
                         sensitivity=True)
    run = kcpu.KernelBackend().prepare(req)
    assert run is not None, "the kernel backend cannot prepare this request"
    tr = run(x0, lam)  # compiles or loads the library
    check = rollout(system, basis, x0, lam, prob.T, integrator=integ, sensitivity=True)
    assert check.backend == "kernel" and torch.equal(check.x_T, tr.x_T) and torch.equal(check.xi_T, tr.xi_T)
    times = []
    for _ in range(args.reps[0]):
        c0 = time.thread_time()
        run(x0, lam)
        times.append(time.thread_time() - c0)
    ref_rel = None
    if args.ref_samples:
        k = min(args.ref_samples, args.batch)
        ref = rollout(system, basis, x0[:k], lam[:k], prob.T, integrator=Integrator(step_size=2.0, backend="torchdiffeq"),
                      sensitivity=True)
        ref_rel = dict(x_T=((tr.x_T[:k] - ref.x_T).abs().max() / ref.x_T.abs().max()).item(),
                       xi_T=((tr.xi_T[:k] - ref.xi_T).abs().max() / ref.xi_T.abs().max()).item(), samples=k)
    torch.save(dict(x_T=tr.x_T, xi_T=tr.xi_T), args.save)
    lib = kcpu.kernel_library(system, basis.owner)
    json.dump(dict(times=times, torchplan=torchplan.__file__, library=lib, ref_rel=ref_rel,
                   torch_threads=torch.get_num_threads(), kernel_threads=kcpu.kernel_threads()), sys.stdout)
    return 0


def kernel_table(rec: dict) -> str:
    """The docs/benchmarks.md table of ``results/kernel_speed.json``: per B the two trees' minimum CPU time per
    call, the rate, whether the bits agree and each tree's largest difference against torchdiffeq."""
    t = rec["trees"]
    lines = [f"Trees: before `{t['before'].get('commit', '?')[:7]}`, after `{t['after'].get('commit', '?')[:7]}`; "
             f"{rec['rows'][0]['rounds']} alternating rounds per B, one worker, load average "
             f"{min(r['load_average'][0] for r in rec['rows']):.1f}-{max(r['load_average'][0] for r in rec['rows']):.1f}.",
             "",
             "| B | before: min CPU per call [ms] | after [ms] | sample-iterations/s per core | speed-up | same bits | "
             "max rel. diff. vs torchdiffeq (x_T, xi_T; before / after) |",
             "|---|---|---|---|---|---|---|"]
    for r in rec["rows"]:
        b, a = r["before"], r["after"]
        fmt = lambda v: f"{v:.3f}" if v < 1 else f"{v:.1f}"  # noqa: E731
        ref = lambda x: f"{x['max_rel_vs_torchdiffeq']['x_T']:.1e}, {x['max_rel_vs_torchdiffeq']['xi_T']:.1e}"  # noqa: E731
        same = "yes" if r["bit_identical"] else f"no ({r['max_rel_after_vs_before']['x_T']:.1e} in x_T)"
        lines.append(f"| {r['batch']} | {fmt(b['min_cpu_ms'])} | {fmt(a['min_cpu_ms'])} | "
                     f"{b['sample_iterations_per_s']:,.0f} -> {a['sample_iterations_per_s']:,.0f} | "
                     f"{r['speedup_min']:.2f}x | {same} | {ref(b)} / {ref(a)} |")
    return "\n".join(lines)


def doc_kernel_table():
    with open(os.path.join(HERE, "results", "kernel_speed.json"), encoding="utf-8") as fh:
        print(kernel_table(json.load(fh)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--doc", action="store_true", help="rewrite the generated blocks of docs/benchmarks.md and exit")
    ap.add_argument("--before", default="/work/main", help="tree measured as 'before'")
    ap.add_argument("--after", default=os.path.dirname(HERE), help="tree measured as 'after' (default: this one)")
    ap.add_argument("--batches", type=int, nargs="+", default=[4096, 1])
    ap.add_argument("--reps", type=int, nargs="+", default=None,
                    help="calls per subprocess, one per batch size (default: 5 at B >= 1024, 300 at B = 1, else 20)")
    ap.add_argument("--rounds", type=int, default=4, help="alternations before/after per batch size")
    ap.add_argument("--ref-samples", type=int, default=16, help="samples checked against torchdiffeq (0: none)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "kernel_speed.json"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--save", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.doc:
        sys.path.insert(0, HERE)
        from _common import fill_docs

        print(", ".join(fill_docs("bench_kernel_speed", globals())))
        return 0
    if args.child:
        return child(args)
    import torch

    trees = dict(before=os.path.abspath(args.before), after=os.path.abspath(args.after))
    reps = args.reps or [5 if b >= 1024 else 300 if b == 1 else 20 for b in args.batches]
    if len(reps) != len(args.batches):
        ap.error("--reps: one count per batch size")
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", TORCHPLAN_KERNEL_THREADS="1")
    rec = dict(script="experiments/bench_kernel_speed.py", argv=sys.argv[1:], trees={k: dict(path=v, **_commit(v))
               for k, v in trees.items()}, python=sys.version.split()[0], torch=torch.__version__,
               cpu=_cpu(), nproc=os.cpu_count(), load_average_start=os.getloadavg(), rows=[])
    t_start = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        for B, r in zip(args.batches, reps):
            runs = {k: [] for k in trees}
            info = {}
            for rnd in range(args.rounds):
                for k in (("before", "after") if rnd % 2 == 0 else ("after", "before")):
                    save = os.path.join(tmp, f"{k}-{B}.pt")
                    cmd = [sys.executable, os.path.abspath(__file__), "--child", "--batch", str(B), "--reps", str(r),
                           "--save", save, "--ref-samples", str(args.ref_samples if rnd < 2 else 0)]
                    p = subprocess.run(cmd, env=dict(env, PYTHONPATH=trees[k]), capture_output=True, text=True,
                                       cwd=tmp)
                    if p.returncode:
                        sys.stderr.write(p.stderr)
                        raise SystemExit(f"{k} tree failed at B = {B}")
                    out = json.loads(p.stdout)
                    if not out["torchplan"].startswith(trees[k]):
                        raise SystemExit(f"{k}: imported {out['torchplan']}, not the tree {trees[k]}")
                    runs[k] += out["times"]
                    if out["ref_rel"] is not None:
                        info[k] = out
            a = {k: torch.load(os.path.join(tmp, f"{k}-{B}.pt")) for k in trees}
            diff = {q: ((a["after"][q] - a["before"][q]).abs().max() / a["before"][q].abs().max()).item()
                    for q in ("x_T", "xi_T")}
            row = dict(batch=B, reps_per_round=r, rounds=args.rounds, load_average=os.getloadavg(),
                       bit_identical=all(torch.equal(a["after"][q], a["before"][q]) for q in ("x_T", "xi_T")),
                       max_rel_after_vs_before=diff)
            for k in trees:
                ts = sorted(runs[k])
                row[k] = dict(min_cpu_ms=1e3 * ts[0], median_cpu_ms=1e3 * ts[len(ts) // 2], calls=len(ts),
                              sample_iterations_per_s=B / ts[0], library=os.path.basename(info[k]["library"]),
                              torch_threads=info[k]["torch_threads"], kernel_threads=info[k]["kernel_threads"],
                              max_rel_vs_torchdiffeq=info[k]["ref_rel"])
            row["speedup_min"] = row["before"]["min_cpu_ms"] / row["after"]["min_cpu_ms"]
            rec["rows"].append(row)
            print(f"B = {B}: before {row['before']['min_cpu_ms']:.3f} ms (median {row['before']['median_cpu_ms']:.3f}), "
                  f"after {row['after']['min_cpu_ms']:.3f} ms (median {row['after']['median_cpu_ms']:.3f}), "
                  f"{row['after']['sample_iterations_per_s']:.0f} vs {row['before']['sample_iterations_per_s']:.0f} "
                  f"sample-iterations/s, x{row['speedup_min']:.3f}, bit-identical {row['bit_identical']}, "
                  f"load {row['load_average'][0]:.2f}", flush=True)
    rec["load_average_end"] = os.getloadavg()
    rec["seconds"] = time.time() - t_start
    from torchplan.atomic import atomic_write_json

    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    atomic_write_json(args.out, rec)
    print(args.out)
    return 0


def _cpu() -> str | None:
    sys.path.insert(0, HERE)
    from _common import cpu_model

    return cpu_model()


if __name__ == "__main__":
    sys.exit(main())
