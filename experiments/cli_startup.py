"""Start-up of one solve from the shell (docs/benchmarks.md, "Start-up: one solve from the shell").

Times, alternating ``--repeat`` times (the order rotated each round), the wall time of five fresh
processes, each measured by ``time.perf_counter`` around ``subprocess.run`` (and the child's CPU time,
user + system, from ``getrusage(RUSAGE_CHILDREN)``: less stretched than wall time by other jobs):

* ``import_torch``: ``python -c "import torch"`` (the floor: every solve imports torch);
* ``import_torch_freeze``: ``python -c "import torch, gc; gc.freeze()"`` (the floor with the exit that the
  command's own process has since it ends with ``gc.freeze()``: ``solve`` minus this is torchplan's import
  and the solve alone);
* ``import_torchplan``: ``python -c "import torchplan"`` (imports no torch: the public names are lazy);
* ``solve``: ``python -m torchplan solve --variant son-nomoto -q`` (the command the target is about);
* ``solve_json``: the same with ``--json``, whose ``config.wall_time`` is the solve's own wall time inside
  the process (``first_solve_wall``: the first and only solve of that process).

One warm-up run of each command comes first (the kernel cache is warm, and the ``.pyc`` files of the
measured tree are written).  The target: ``median(solve) - median(import_torch) <= 0.3 s``; the
per-round difference (``paired_diff``: each round's solve minus the same round's import torch) is
recorded beside it (``paired_vs_import_torch``: the same for every command), as the machine is shared and
its load drifts.  Runs use ``--root`` (default: this
tree) as ``PYTHONPATH`` and working directory; ``PYTHONDONTWRITEBYTECODE`` is dropped from the children's
environment (an installed package has its bytecode; ``--keep-env`` keeps the environment as it is).
``--baseline DIR`` adds ``solve_baseline``: the ``solve`` command run on another tree (e.g. the commit
before a change) in the same rotation, so that before and after are measured side by side;
``--one-thread`` adds ``solve_1thread``: the ``solve`` command with ``OMP_NUM_THREADS=1``.

    PYTHONPATH=$PWD python experiments/cli_startup.py                  # -> results/cli_startup.json
    PYTHONPATH=$PWD python experiments/cli_startup.py --baseline /path/to/tree/before --out cli_startup_ab
    PYTHONPATH=$PWD python experiments/cli_startup.py --doc            # rewrite the docs block (no runs)
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import ROOT, fill_docs, load_result, write_json  # noqa: E402

NAME = "cli_startup"
#: the target of the issue: one solve from the shell within import torch + this [s]
TARGET_S = 0.3
SOLVE = ["-m", "torchplan", "solve", "--variant", "son-nomoto", "-q"]
COMMANDS = {
    "import_torch": ["-c", "import torch"],
    "import_torch_freeze": ["-c", "import torch, gc; gc.freeze()"],
    "import_torchplan": ["-c", "import torchplan"],
    "solve": SOLVE,
    "solve_json": [*SOLVE, "--json"],
}


def _commit(path: str) -> dict:
    def git(*args):
        try:
            return subprocess.run(["git", "-C", path, *args], capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    status = git("status", "--porcelain", "--untracked-files=no", "--", "torchplan")  # the measured package
    return dict(commit=git("rev-parse", "HEAD"), dirty=None if status is None else bool(status))


def _env(root: str, keep: bool) -> dict:
    env = dict(os.environ)
    if not keep:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_once(name: str, root: str, env: dict) -> tuple[float, float, float | None]:
    """``(wall s of the process, its CPU s (user + system), the solve's own wall s for solve_json else None)``."""
    cmd = [sys.executable, *COMMANDS[name.removesuffix("_baseline").removesuffix("_1thread")]]
    c0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - c0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit status {proc.returncode}\n{proc.stderr[-2000:]}")
    inner = json.loads(proc.stdout)["config"]["wall_time"] if name == "solve_json" else None
    return wall, cpu, inner


def _stats(xs: list[float]) -> dict:
    return dict(median=statistics.median(xs), min=min(xs), max=max(xs), samples=xs)


def measure(root: str, repeat: int, keep_env: bool, baseline: str | None = None, one_thread: bool = False) -> dict:
    import torch  # the version only (the children import their own)

    trees = {n: root for n in COMMANDS}
    if baseline is not None:
        trees["solve_baseline"] = baseline
    if one_thread:
        trees["solve_1thread"] = root
    envs = {n: _env(r, keep_env) for n, r in trees.items()}
    if one_thread:
        envs["solve_1thread"]["OMP_NUM_THREADS"] = "1"
    names = list(trees)
    for name in names:  # warm-up: kernel cache, .pyc files, the page cache
        run_once(name, trees[name], envs[name])
    walls = {n: [] for n in names}
    cpus = {n: [] for n in names}
    inner, load = [], []
    for r in range(repeat):
        order = names[r % len(names):] + names[:r % len(names)]
        load.append(os.getloadavg())
        for name in order:
            wall, cpu, inside = run_once(name, trees[name], envs[name])
            walls[name].append(wall)
            cpus[name].append(cpu)
            if inside is not None:
                inner.append(inside)
        print(f"round {r + 1}/{repeat}: " + ", ".join(f"{n} {walls[n][-1]:.3f}" for n in names)
              + f" s; load {load[-1][0]:.2f}", flush=True)
    load.append(os.getloadavg())
    out = {n: _stats(v) for n, v in walls.items()}
    diff = out["solve"]["median"] - out["import_torch"]["median"]
    paired = [s - t for s, t in zip(walls["solve"], walls["import_torch"])]
    return dict(
        root=root, **_commit(root), baseline=None if baseline is None else dict(root=baseline, **_commit(baseline)),
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        torch=torch.__version__, python=platform.python_version(), cores=os.cpu_count(),
        env_threads={k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "TORCHPLAN_KERNEL_THREADS")},
        bytecode="as the environment says" if keep_env else "written and read (PYTHONDONTWRITEBYTECODE dropped)",
        repeat=repeat, commands={n: " ".join(["python", *c]) for n, c in COMMANDS.items()},
        wall=out, cpu={n: _stats(v) for n, v in cpus.items()}, first_solve_wall=_stats(inner), load_average=load,
        solve_minus_import_torch=diff, paired_diff=_stats(paired),
        cpu_solve_minus_import_torch=statistics.median(cpus["solve"]) - statistics.median(cpus["import_torch"]),
        solve_minus_import_torch_freeze=out["solve"]["median"] - out["import_torch_freeze"]["median"],
        paired_diff_freeze=_stats([s - t for s, t in zip(walls["solve"], walls["import_torch_freeze"])]),
        paired_vs_import_torch={n: _stats([s - t for s, t in zip(v, walls["import_torch"])]) for n, v in walls.items()},
        target_s=TARGET_S, target_met=diff <= TARGET_S)


def result() -> dict:
    data = load_result(NAME)
    if data is None:
        raise FileNotFoundError(f"experiments/results/{NAME}.json: run `python experiments/{NAME}.py` first")
    return data


def startup_paragraph(data: dict) -> str:
    """The measured medians against the target, from the result file."""
    w, c, p = data["wall"], data["cpu"], data["paired_vs_import_torch"]
    la = [x[0] for x in data["load_average"]]
    met = "within" if data["target_met"] else "over"

    def row(name, label):
        return (f"{label} {w[name]['median']:.2f} s wall (min {w[name]['min']:.2f}; {c[name]['median']:.2f} s CPU), "
                f"{p[name]['median']:+.2f} s against import torch in the same round (median)")

    text = (f"Medians of {data['repeat']} rounds, the commands alternating (`experiments/results/{NAME}.json`, "
            f"commit `{(data['commit'] or 'unknown')[:7]}`, torch {data['torch']}, {data['cores']} cores shared with "
            f"other jobs, load average {min(la):.1f}-{max(la):.1f}, warm kernel cache): "
            f"`python -c \"import torch\"` {w['import_torch']['median']:.2f} s wall (min {w['import_torch']['min']:.2f}; "
            f"{c['import_torch']['median']:.2f} s CPU); `python -c \"import torchplan\"` "
            f"{w['import_torchplan']['median']:.3f} s (no torch); "
            + row("solve", "`torchplan solve --variant son-nomoto -q`") + ".  "
            f"Median(solve) - median(import torch) = {data['solve_minus_import_torch']:+.2f} s "
            f"(CPU {data['cpu_solve_minus_import_torch']:+.2f} s), {met} the {data['target_s']:g} s target: the "
            f"command's exit skips the collector's pass over torch's objects that `import torch` still pays.  Against "
            f"`python -c \"import torch, gc; gc.freeze()\"` (the same exit; {w['import_torch_freeze']['median']:.2f} s, "
            f"{c['import_torch_freeze']['median']:.2f} s CPU) what the command adds, torchplan's modules and the solve, "
            f"is {data['paired_diff_freeze']['median']:+.2f} s per round (median; "
            f"{data['solve_minus_import_torch_freeze']:+.2f} s between the medians); the solve's own wall time inside "
            f"the process (`--json`, `config.wall_time`) is {data['first_solve_wall']['median']:.3f} s.")
    if "solve_baseline" in w:
        b = data["baseline"]
        text += "  " + row("solve_baseline", f"The same command on commit `{(b['commit'] or 'unknown')[:7]}` "
                                             "(before these changes), in the same rounds:") + "."
    if "solve_1thread" in w:
        text += "  " + row("solve_1thread", "With `OMP_NUM_THREADS=1` (on a loaded machine each op that torch splits "
                                            "over two threads waits for the busy second core):") + "."
    return text


def doc_cli_startup():
    import textwrap

    print(textwrap.fill(startup_paragraph(result()), 100, break_on_hyphens=False))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", "-n", type=int, default=7, help="rounds of the commands (default: 7)")
    ap.add_argument("--root", default=ROOT, help="the tree to measure (PYTHONPATH and working directory; default: this one)")
    ap.add_argument("--out", default=NAME, help=f"result file results/<OUT>.json (default: {NAME})")
    ap.add_argument("--baseline", metavar="DIR", help="also time the solve command on this tree (solve_baseline)")
    ap.add_argument("--one-thread", action="store_true", help="also time the solve with OMP_NUM_THREADS=1 (solve_1thread)")
    ap.add_argument("--keep-env", action="store_true", help="keep PYTHONDONTWRITEBYTECODE if it is set")
    ap.add_argument("--doc", action="store_true", help="rewrite the generated block of docs/benchmarks.md and exit")
    args = ap.parse_args(argv)
    if args.doc:
        print(", ".join(fill_docs(NAME, globals())))
        return 0
    if args.repeat < 1:
        ap.error("--repeat: at least 1")
    data = measure(os.path.abspath(args.root), args.repeat, args.keep_env,
                   None if args.baseline is None else os.path.abspath(args.baseline), args.one_thread)
    path = write_json(args.out, data)
    print(f"solve {data['wall']['solve']['median']:.3f} s - import torch {data['wall']['import_torch']['median']:.3f} s "
          f"= {data['solve_minus_import_torch']:.3f} s (target {TARGET_S} s: {'met' if data['target_met'] else 'missed'}); "
          f"first solve in the process {data['first_solve_wall']['median']:.3f} s"
          + (f"; baseline solve {data['wall']['solve_baseline']['median']:.3f} s" if args.baseline else "")
          + f"; wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
