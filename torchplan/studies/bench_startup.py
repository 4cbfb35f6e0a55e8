"""Start-up of one solve from the shell: fresh processes of :data:`COMMANDS`, alternating.

:func:`measure_startup` times, ``repeat`` rounds with the order rotated each round, the wall time of fresh
processes (``time.perf_counter`` around ``subprocess.run``) and their CPU time (user + system of the child,
from ``getrusage(RUSAGE_CHILDREN)``: less stretched than wall time by other jobs):

* ``import_torch``: ``python -c "import torch"`` (the floor: every solve imports torch);
* ``import_torch_freeze``: ``python -c "import torch, gc; gc.freeze()"`` (the floor with the exit the command's
  own process has, since it ends with ``gc.freeze()``);
* ``import_torchplan``: ``python -c "import torchplan"`` (no torch: the public names are lazy);
* ``solve``: ``python -m torchplan solve --variant son-nomoto -q`` (the command the target is about);
* ``solve_json``: the same with ``--json``, whose ``config.wall_time`` is the solve's own wall time inside the
  process (``first_solve_wall``).

One warm-up run of each command comes first (the kernel cache, the ``.pyc`` files, the page cache).  The
target: ``median(solve) - median(import_torch) <= TARGET_S``; each round's difference is recorded beside it
(``paired_diff``, ``paired_vs_import_torch``), as a shared machine's load drifts.  Run by
``experiments/cli_startup.py`` (``experiments/results/cli_startup.json``).
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

__all__ = ["COMMANDS", "SOLVE", "TARGET_S", "child_env", "git_state", "measure_startup", "run_once", "stats"]

#: the target of the issue: one solve from the shell within import torch + this [s]
TARGET_S = 0.3
SOLVE = ["-m", "torchplan", "solve", "--variant", "son-nomoto", "-q"]
#: name -> the interpreter's arguments
COMMANDS = {
    "import_torch": ["-c", "import torch"],
    "import_torch_freeze": ["-c", "import torch, gc; gc.freeze()"],
    "import_torchplan": ["-c", "import torchplan"],
    "solve": SOLVE,
    "solve_json": [*SOLVE, "--json"],
}


def git_state(path: str) -> dict:
    """``commit`` (HEAD at ``path``) and ``dirty`` (tracked files under ``torchplan/`` changed); ``None``
    outside a repository."""
    def git(*args):
        try:
            return subprocess.run(["git", "-C", path, *args], capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    status = git("status", "--porcelain", "--untracked-files=no", "--", "torchplan")  # the measured package
    return dict(commit=git("rev-parse", "HEAD"), dirty=None if status is None else bool(status))


def child_env(root: str, *, keep: bool = False) -> dict:
    """This environment with ``root`` first on ``PYTHONPATH``; ``PYTHONDONTWRITEBYTECODE`` dropped unless
    ``keep`` (an installed package has its bytecode)."""
    env = dict(os.environ)
    if not keep:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_once(args: list, root: str, env: dict, *, inner: bool = False) -> tuple[float, float, float | None]:
    """Run ``python *args`` in ``root``: ``(wall s of the process, its CPU s (user + system), the
    ``config.wall_time`` of its JSON output if ``inner`` else None)``; a failure raises with its stderr."""
    cmd = [sys.executable, *args]
    c0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - c0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit status {proc.returncode}\n{proc.stderr[-2000:]}")
    return wall, cpu, json.loads(proc.stdout)["config"]["wall_time"] if inner else None


def stats(xs: list) -> dict:
    """``median``, ``min``, ``max`` and the ``samples`` themselves."""
    return dict(median=statistics.median(xs), min=min(xs), max=max(xs), samples=list(xs))


def measure_startup(root: str, *, repeat: int = 7, keep_env: bool = False, baseline: str | None = None,
                    one_thread: bool = False, commands: dict | None = None, log=print) -> dict:
    """Time :data:`COMMANDS` (or ``commands``, the same names) on the tree ``root`` (``PYTHONPATH`` and working
    directory); ``baseline``: also ``solve_baseline``, the ``solve`` command on that tree in the same
    rotation; ``one_thread``: also ``solve_1thread`` with ``OMP_NUM_THREADS=1``.

    Returns the JSON-ready record: ``wall`` and ``cpu`` (name -> :func:`stats`), ``first_solve_wall``,
    ``solve_minus_import_torch`` (between the medians), ``paired_diff`` (per round), the same against
    ``import_torch_freeze``, ``paired_vs_import_torch`` (every command), ``target_met``, the load average per
    round, the tree's :func:`git_state` and the versions.
    """
    import torch  # the version only (the children import their own)

    if repeat < 1:
        raise ValueError(f"repeat: at least 1, got {repeat}")
    commands = dict(COMMANDS if commands is None else commands)
    base_of = {n: n for n in commands}
    trees = {n: root for n in commands}
    if baseline is not None:
        trees["solve_baseline"], base_of["solve_baseline"] = baseline, "solve"
    if one_thread:
        trees["solve_1thread"], base_of["solve_1thread"] = root, "solve"
    envs = {n: child_env(r, keep=keep_env) for n, r in trees.items()}
    if one_thread:
        envs["solve_1thread"]["OMP_NUM_THREADS"] = "1"
    names = list(trees)

    def once(name):
        return run_once(commands[base_of[name]], trees[name], envs[name], inner=name == "solve_json")

    for name in names:  # warm-up: kernel cache, .pyc files, the page cache
        once(name)
    walls, cpus = {n: [] for n in names}, {n: [] for n in names}
    inner, load = [], []
    for r in range(repeat):
        order = names[r % len(names):] + names[:r % len(names)]
        load.append(os.getloadavg())
        for name in order:
            wall, cpu, inside = once(name)
            walls[name].append(wall)
            cpus[name].append(cpu)
            if inside is not None:
                inner.append(inside)
        log(f"round {r + 1}/{repeat}: " + ", ".join(f"{n} {walls[n][-1]:.3f}" for n in names)
            + f" s; load {load[-1][0]:.2f}")
    load.append(os.getloadavg())
    out = {n: stats(v) for n, v in walls.items()}
    diff = out["solve"]["median"] - out["import_torch"]["median"]
    paired = [s - t for s, t in zip(walls["solve"], walls["import_torch"])]
    return dict(
        root=root, **git_state(root), baseline=None if baseline is None else dict(root=baseline, **git_state(baseline)),
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        torch=torch.__version__, python=platform.python_version(), cores=os.cpu_count(),
        env_threads={k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "TORCHPLAN_KERNEL_THREADS")},
        bytecode="as the environment says" if keep_env else "written and read (PYTHONDONTWRITEBYTECODE dropped)",
        repeat=repeat, commands={n: " ".join(["python", *c]) for n, c in commands.items()},
        wall=out, cpu={n: stats(v) for n, v in cpus.items()}, first_solve_wall=stats(inner), load_average=load,
        solve_minus_import_torch=diff, paired_diff=stats(paired),
        cpu_solve_minus_import_torch=statistics.median(cpus["solve"]) - statistics.median(cpus["import_torch"]),
        solve_minus_import_torch_freeze=out["solve"]["median"] - out["import_torch_freeze"]["median"],
        paired_diff_freeze=stats([s - t for s, t in zip(walls["solve"], walls["import_torch_freeze"])]),
        paired_vs_import_torch={n: stats([s - t for s, t in zip(v, walls["import_torch"])]) for n, v in walls.items()},
        target_s=TARGET_S, target_met=diff <= TARGET_S)
