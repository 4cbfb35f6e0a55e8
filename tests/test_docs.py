"""Every generated number of README.md and docs/*.md is what the committed result files give now.

The blocks ``<!-- BEGIN name -->...<!-- END name -->`` are declared by the page modules of
``docs/docblocks/`` (``DOC`` and ``BLOCKS``: block -> function).  Each block is regenerated in memory by its function from ``experiments/results/`` (no solving) and compared with the
file; every result file that the text cites (``experiments/results/<name>.json|parquet|log``) must
exist.  To refresh the blocks after a new run: ``python experiments/render_docs.py [PAGE ...]``.
"""
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
CITED = re.compile(r"experiments/results/([A-Za-z0-9_.\-]+\.(?:json|parquet|log))")
BEGIN = re.compile(r"<!-- BEGIN (\S+) -->")


def _docblocks():
    docs = str(ROOT / "docs")
    if docs not in sys.path:
        sys.path.insert(0, docs)
    import docblocks

    return docblocks


def registry() -> dict:
    """``{doc: {block: (module, function)}}``: the page modules of ``docs/docblocks/``."""
    return _docblocks().registry()


def blocks_of(text: str) -> dict:
    """block name -> text between its markers (the END marker's indentation not included)."""
    out = {}
    for name in BEGIN.findall(text):
        m = re.search(rf"<!-- BEGIN {re.escape(name)} -->\n(.*?)\n?[ \t]*<!-- END {re.escape(name)} -->", text, re.S)
        assert m, f"block {name}: no END marker"
        out[name] = m.group(1)
    return out


REGISTRY = [(doc, block, where) for doc, blocks in registry().items() for block, (where, _) in blocks.items()]


def test_every_block_in_the_docs_is_registered_and_every_registered_block_is_there():
    registry_ = registry()
    for path in DOCS:
        rel = path.relative_to(ROOT).as_posix()
        names = BEGIN.findall(path.read_text(encoding="utf-8"))
        assert len(names) == len(set(names)), f"{rel}: a block name twice"
        assert set(names) == set(registry_.get(rel, {})), (
            f"{rel}: blocks in the file {sorted(set(names))} vs the registered ones (docs/docblocks/) "
            f"{sorted(registry_.get(rel, {}))}")
    assert set(registry_) <= {p.relative_to(ROOT).as_posix() for p in DOCS}


@pytest.mark.parametrize("doc,block,where", REGISTRY, ids=[f"{d}:{b}" for d, b, _ in REGISTRY])
def test_generated_block_matches_the_committed_results(doc, block, where):
    fn = registry()[doc][block][1]
    text = (ROOT / doc).read_text(encoding="utf-8")
    expected = _docblocks().render(fn)
    assert blocks_of(text)[block] == expected, (
        f"{doc}, block {block}: the text differs from what {where} prints from experiments/results/; "
        f"rerun `python experiments/render_docs.py {doc}` or fix the generator")


def test_the_doc_writer_reproduces_every_file_unchanged():
    """``replace_blocks`` with the regenerated texts is the identity on the committed files (no
    whitespace drift around the markers)."""
    for doc, blocks in registry().items():
        text = (ROOT / doc).read_text(encoding="utf-8")
        texts = {b: blocks_of(text)[b] for b in blocks}
        assert _docblocks().replace_blocks(text, texts) == text, doc


def test_every_cited_result_file_exists():
    missing = []
    for path in DOCS:
        for name in sorted(set(CITED.findall(path.read_text(encoding="utf-8")))):
            if not (EXPERIMENTS / "results" / name).is_file():
                missing.append(f"{path.relative_to(ROOT)}: experiments/results/{name}")
    assert not missing, "cited but not in the repository:\n" + "\n".join(missing)


def test_the_generators_import_without_side_effects():
    """Importing the page modules (in a fresh interpreter) runs no study, loads no plotting backend and leaves
    no temporary file in experiments/results/."""
    import subprocess

    code = (f"import sys, os; sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'docs')!r}]\n"
            "import docblocks; docblocks.modules()\n"
            "assert 'matplotlib.pyplot' not in sys.modules, 'matplotlib.pyplot imported'\n"
            f"assert not [f for f in os.listdir({str(EXPERIMENTS / 'results')!r}) if f.endswith('.tmp')]\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout == "", f"importing the page modules printed: {out.stdout[:500]}"
