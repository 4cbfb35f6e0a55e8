"""docs/montecarlo.md, "Dataset throughput, local vs Ray" (``experiments/results/dataset_throughput.json``,
``experiments/dataset_throughput.py``)."""
from __future__ import annotations

from ._bench import run

DOC = "docs/montecarlo.md"


def table(res) -> str:
    """The table of "Dataset throughput, local vs Ray"."""
    lines = ["| N, shard size | load average before | executor | wall [s] | problems/s | shard solve [s] min–max (sum) |",
             "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['n']}, {r['shard_size']} | {r['load_before']:.1f} | {r['executor']} | {r['wall']:.1f} | "
                     f"{r['problems_per_s']:.2f} | {r['shard_solve_min']:.1f}–{r['shard_solve_max']:.1f} "
                     f"({r['shard_solve_sum']:.1f}) |")
    return "\n".join(lines)


def prose(res) -> str:
    """The paragraph under the table: verification and the local/Ray comparison per size."""
    rows = res["rows"]
    ok = all(r["verify_ok"] for r in rows)
    same_all = all(r.get("same_table_as_local", True) for r in rows if r["executor"] == "ray")
    loads = [r["load_before"] for r in rows]
    by = {(r["n"], r["executor"]): r for r in rows}
    sizes = sorted({r["n"] for r in rows})
    out = [("Every run passes `--verify`" if ok else "Not every run passes `--verify`")
           + (", and each Ray run holds the same table as the local" if same_all else
              "; not every Ray run holds the same table as the local"),
           "one (`batch_wall_time` aside; NaN errors of diverged rows compared as equal).",
           f"The machine was shared with other jobs ({res['cpu_count']} cores, load average "
           f"{min(loads):.0f}–{max(loads):.0f} before each run), so these wall",
           "times are several times what an idle machine gives."]
    for n in sizes:
        lo, ra = by[(n, "local")], by[(n, "ray")]
        shards = n // lo["shard_size"]
        if ra["wall"] >= lo["wall"]:
            out.append(f"At N = {n} ({shards} shards) Ray's start-up and shutdown eat the gain of running two shards "
                       f"at a time ({ra['wall']:.0f} vs {lo['wall']:.0f} s);")
        else:
            out.append(f"at N = {n} ({shards} shards) its two workers finish in {ra['wall']:.0f} s against "
                       f"{lo['wall']:.0f} s locally: on a busy machine two processes simply get a larger share of "
                       "the two cores.")
    return "\n".join(out)


def doc_table():
    print(table(run("dataset_throughput")))


def doc_prose_paragraph():
    """The prose under the table and the rest of its paragraph (fixed text), so that the block is a whole
    paragraph."""
    print(prose(run("dataset_throughput")))
    print("An earlier series on a less loaded machine (not committed as a result\nfile, so its times are not quoted) had Ray level with local at N = 128. The executor\npays off on a cluster with idle cores or GPUs: shards are independent, so\nthroughput scales with workers until the driver's Parquet writes dominate.")


BLOCKS = {"dataset_throughput_table": doc_table, "dataset_throughput_prose": doc_prose_paragraph}
