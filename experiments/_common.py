"""Small helpers shared by the experiment scripts (not part of the package)."""
from __future__ import annotations

import json
import os
import tempfile

import torch

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
FIGURES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "figures")


def setup(threads: int = 1) -> None:
    torch.set_num_threads(threads)
    os.makedirs(RESULTS, exist_ok=True)
    os.makedirs(FIGURES, exist_ok=True)


def to_jsonable(obj):
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().tolist()
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


def write_json(name: str, data) -> str:
    """Write ``results/<name>.json`` atomically (temp file + rename)."""
    path = os.path.join(RESULTS, name + ".json")
    fd, tmp = tempfile.mkstemp(dir=RESULTS, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(to_jsonable(data), fh, indent=1)
    os.replace(tmp, path)
    return path


def load_result(name: str):
    """``results/<name>.json`` as a dict, or ``None`` if it does not exist."""
    path = os.path.join(RESULTS, name + ".json")
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


def save_figure(fig, name: str) -> str:
    """Save ``docs/figures/<name>.png`` atomically at a modest dpi (< 300 KB)."""
    path = os.path.join(FIGURES, name + ".png")
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=90, bbox_inches="tight")
    os.replace(tmp, path)
    return path


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Every generated block of README.md and docs/*.md: doc -> block name -> "script.function".  The function
# (of experiments/<script>.py) prints the block's text from experiments/results/ only (no solving);
# ``python experiments/<script>.py --doc`` (constraints.py: ``doc``) rewrites the blocks of that script,
# and tests/test_docs.py checks that every block in the files is what its function prints now.
DOC_BLOCKS = {
    "README.md": {
        "readme_speed": "bench.doc_readme_speed",
        "readme_step_defaults": "step_rules.doc_readme_step_defaults",
    },
    "docs/benchmarks.md": {
        "bench_w1": "bench.doc_w1",
        "bench_b1_table": "bench_overhead.doc_b1_table",
        "bench_b1_targets": "bench_overhead.doc_b1_sentence",
        "bench_kernel_speed": "bench_kernel_speed.doc_kernel_table",
        "bench_kernel_dop853": "bench_kernel_dop853.doc_dop853_table",
        "bench_after_kernel": "bench.doc_after_kernel",
        "bench_speed_targets": "bench.doc_speed_targets",
        "bench_w2": "bench.doc_w2",
        "bench_converge": "bench.doc_converge",
        "bench_breakdown": "bench.doc_breakdown",
        "bench_memory": "bench.doc_memory",
        "bench_load": "bench.doc_load",
        "bench_baseline": "bench.doc_baseline",
        "bench_compile": "bench.doc_compile",
        "bench_compile_second": "bench.doc_compile_second",
        "bench_threads": "bench.doc_threads",
        "bench_threads_prose": "bench.doc_threads_prose",
        "bench_targets": "bench.doc_targets",
        "bench_machine": "bench.doc_machine",
        "bench_breakdown_note": "bench.doc_breakdown_note",
        "bench_w1_converged": "bench.doc_w1_converged",
        "bench_converge_baseline": "bench.doc_converge_baseline",
        "bench_memory_prose": "bench.doc_memory_prose",
        "bench_memory_glibc": "bench.doc_memory_glibc",
        "bench_time_goes": "bench.doc_time_goes",
        "bench_perf_dev_w1": "bench.doc_perf_dev_w1",
        "bench_perf_dev_kernel": "bench.doc_perf_dev_kernel",
        # --- time to solution (experiments/bench_tts.py, experiments/results/bench_tts.json) ---
        "bench_tts_setup": "bench_tts.doc_tts_setup",
        "bench_tts": "bench_tts.doc_tts_table",
        "bench_tts_at_plan_thrust": "bench_tts.doc_tts_at_plan_thrust",
        "bench_tts_reading": "bench_tts.doc_tts_reading",
        # --- start-up of one solve from the shell (experiments/cli_startup.py, experiments/results/cli_startup.json) ---
        "cli_startup": "cli_startup.doc_cli_startup",
    },
    "docs/step_rules.md": {
        "step_rules_table": "step_rules.doc_step_rules_table",
        "adaptive_tuning_table": "step_rules.doc_adaptive_tuning_table",
        "step_rules_targets": "step_rules.doc_step_rules_targets",
        "step_rules_observations": "step_rules.doc_step_rules_observations",
        "step_rules_targets_second": "step_rules.doc_step_rules_targets_second",
        "step_rules_refine_thrust": "step_rules.doc_step_rules_refine_thrust",
        "step_rules_ipopt_gap": "step_rules.doc_step_rules_ipopt_gap",
        "step_rules_diagnosis": "step_rules.doc_step_rules_diagnosis",
        "step_rules_first_rerun": "step_rules.doc_step_rules_first_rerun",
        "step_rules_tuning_findings": "step_rules.doc_step_rules_tuning_findings",
        "step_rules_fixed_paper_case": "step_rules.doc_step_rules_fixed_paper_case",
        "step_rules_refine_convergence": "step_rules.doc_step_rules_refine_convergence_paragraph",
        "step_rules_adaptive_paper_case": "step_rules.doc_step_rules_adaptive_paper_case",
        # --- the priority rule's two sections (experiments/priority_rule_proto.py) ---
        "priority_files": "priority_rule_proto.doc_priority_files",
        "priority_paper_case": "priority_rule_proto.doc_priority_paper_case",
        "priority_table": "priority_rule_proto.doc_priority_table",
        "priority_ipopt": "priority_rule_proto.doc_priority_ipopt",
        "priority_shortfall": "priority_rule_proto.doc_priority_shortfall",
        "priority_v2_intro": "priority_rule_proto.doc_priority_v2_intro",
        "priority_v2_table": "priority_rule_proto.doc_priority_v2_table",
        "priority_v2_targets": "priority_rule_proto.doc_priority_v2_targets",
        "priority_v2_why": "priority_rule_proto.doc_priority_v2_why",
        "priority_v2_variants": "priority_rule_proto.doc_priority_v2_variants",
        "priority_v2_summary": "priority_rule_proto.doc_priority_v2_summary",
        "priority_1000": "priority_rule_proto.doc_priority_1000",
        "priority_heldout": "priority_rule_proto.doc_priority_heldout",
        # --- end of the priority rule's blocks ---
    },
    "docs/paper_reproduction.md": {
        "paper_default_table": "paper_reproduction.doc_default_paper",
        "paper_default_son_nomoto_table": "paper_reproduction.doc_default_son_nomoto",
        "paper_step_size_check": "paper_reproduction.doc_step_size_check",
        "paper_grid_table": "paper_reproduction.doc_grid_table",
        "paper_claims_table": "paper_reproduction.doc_claims_table",
        "paper_claims_1_2": "paper_reproduction.doc_claims_1_2",
        "paper_claims_3_to_5": "paper_reproduction.doc_claims_3_to_5",
        "paper_closing_note": "paper_reproduction.doc_closing_note_paragraph",
    },
    "docs/montecarlo.md": {
        "montecarlo_steps_table": "step_rules.doc_montecarlo_steps_table",
        "montecarlo_steps_paired": "step_rules.doc_montecarlo_steps_paired",
        "montecarlo_steps_vs_fixed": "step_rules.doc_montecarlo_steps_vs_fixed",
        "montecarlo_steps_findings": "step_rules.doc_montecarlo_steps_findings",
        "montecarlo_1000_table": "montecarlo_report.doc_summary_table",
        "montecarlo_1000_time": "montecarlo_report.doc_time",
        "montecarlo_1000_findings": "montecarlo_report.doc_findings",
        "dataset_throughput_table": "dataset_throughput.doc_table",
        "dataset_throughput_prose": "dataset_throughput.doc_prose_paragraph",
        "ws_first_tables": "montecarlo_report.doc_ws_first_tables",
        "ws_first_prose": "montecarlo_report.doc_ws_first_prose",
        "ws_compare_table": "warmstart_compare.doc_compact_same",
        "ws_compare_adaptive_data_table": "warmstart_compare.doc_compact_adaptive_data",
        "ws_compare_gain": "warmstart_compare.doc_findings_gain",
        "ws_compare_which": "warmstart_compare.doc_findings_which",
    },
    "docs/constraints.md": {
        "oracle_table": "constraints.section_table",
        "oracle_table_prose": "constraints.section_table_prose",
        "oracle_mc": "constraints.section_mc",
        "oracle_mc_prose": "constraints.section_mc_prose",
        "oracle_obstacles": "constraints.section_obstacles",
        "oracle_obstacles_prose": "constraints.section_obstacles_prose",
        "planner_choices": "constraints.section_choices",
        "oracle_versus": "constraints.section_versus",
        "constraints_which": "constraints.section_which_prose",
        "oracle_nonblocking": "constraints.section_nonblocking",
        "constraints_meaning": "constraints.section_meaning",
        "oracle_checks_endpoint": "constraints.section_checks_endpoint",
        "oracle_checks_route": "constraints.section_checks_route",
        "constraints_sat_rounding": "constraints.section_sat_rounding_paragraph",
        "oracle_saturated_plans": "constraints.section_saturated_plans_paragraph",
        "constraints_torchplan_caption": "constraints.section_torchplan_caption",
        "oracle_priority": "constraints.section_priority",
        "oracle_priority_findings": "constraints.section_priority_findings",
    },
    "docs/beyond_the_paper.md": {
        "rudder": "beyond_report.rudder",
        "obstacle": "beyond_report.obstacle",
        "obstacle_hovercraft": "beyond_report.obstacle_hovercraft",
        "metric": "beyond_report.metric",
        "hovercraft": "beyond_report.hover",
        "bases": "beyond_report.bases",
        "bases_hard": "beyond_report.bases_hard",
        "gap": "beyond_report.gap",
        "rudder_prose": "beyond_report.rudder_prose",
        "gap_prose": "beyond_report.gap_prose",
        "closing_note": "beyond_report.closing_note",
        "metric_prose": "beyond_report.metric_prose",
        "obstacle_prose": "beyond_report.obstacle_prose",
        "obstacle_hovercraft_prose": "beyond_report.obstacle_hovercraft_prose",
        "hovercraft_prose": "beyond_report.hover_prose",
        "bases_hard_prose": "beyond_report.bases_hard_prose",
        "step_sizes": "beyond_report.step_sizes",
        "rudder_intro": "beyond_report.rudder_intro_paragraph",
        "obstacle_intro": "beyond_report.obstacle_intro_paragraph",
        "bases_intro": "beyond_report.bases_intro",
        "gap_intro": "beyond_report.gap_intro_paragraph",
        "priority_systems": "priority_systems.doc_priority_systems",
    },
}


def render(fn) -> str:
    """What ``fn()`` prints, without leading and trailing newlines: the text of a generated block."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        fn()
    return buf.getvalue().strip("\n")


def replace_blocks(doc: str, texts: dict) -> str:
    """``doc`` with the text of each block ``<!-- BEGIN name -->\n...<!-- END name -->`` replaced by
    ``texts[name]`` (an END marker keeps its indentation)."""
    import re

    for name, text in texts.items():
        pat = re.compile(rf"(<!-- BEGIN {name} -->\n).*?([ \t]*<!-- END {name} -->)", re.S)
        doc = pat.sub(lambda m: m.group(1) + text + "\n" + m.group(2), doc)
    return doc


def fill_doc(path: str, sections: dict) -> None:
    """Replace the blocks ``<!-- BEGIN name -->...<!-- END name -->`` of ``path`` by what
    ``sections[name]()`` prints (atomically: temp file + rename)."""
    with open(path) as fh:
        doc = fh.read()
    doc = replace_blocks(doc, {name: render(fn) for name, fn in sections.items()})
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(doc)
    os.replace(tmp, path)


def fill_docs(script: str, namespace: dict, only: str | None = None) -> list[str]:
    """Rewrite every block of :data:`DOC_BLOCKS` that ``script`` fills, with the functions of
    ``namespace`` (the script's ``globals()``); ``only``: just that doc.  Returns the docs written."""
    done = []
    for doc, blocks in DOC_BLOCKS.items():
        if only is not None and os.path.abspath(only) != os.path.join(ROOT, doc):
            continue
        mine = {b: namespace[ref.split(".", 1)[1]] for b, ref in blocks.items() if ref.split(".", 1)[0] == script}
        if mine:
            fill_doc(os.path.join(ROOT, doc), mine)
            done.append(doc)
    return done


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo``), or ``None`` where it cannot be read."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None
