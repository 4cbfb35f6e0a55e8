"""The generated blocks of ``README.md`` and ``docs/*.md``, rendered from ``experiments/results/``.

A block is the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` in a page.  Every module of
this package (names not starting with ``_``) declares the page it fills and its blocks::

    DOC = "docs/step_rules.md"
    BLOCKS = {"step_rules_table": step_rules_table, ...}   # block name -> function that prints the text

Each function reads committed result files only (no solving, no plotting backend) and prints the
block's text.  ``python experiments/render_docs.py`` rewrites the blocks of every page (or of the
pages named); ``tests/test_docs.py`` checks that every block in the pages is what its function prints
now, and that every result file a page cites exists.

The experiment scripts (``experiments/``) run the studies and write the result files; this package
turns result files into prose and tables.  It is not part of the installed library (it lives beside
the pages it fills) and is imported with ``docs/`` on ``sys.path``.
"""
from __future__ import annotations

import contextlib
import importlib
import io
import os
import pkgutil
import re

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def modules() -> list:
    """Every page module of the package, imported (sorted by name)."""
    names = sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))
    return [importlib.import_module(f"{__name__}.{n}") for n in names]


def registry() -> dict:
    """``{page: {block: (module name, function)}}`` over every page module; a block claimed twice is an
    error that names both modules."""
    out: dict = {}
    for mod in modules():
        page = out.setdefault(mod.DOC, {})
        for block, fn in mod.BLOCKS.items():
            if block in page:
                raise ValueError(f"{mod.DOC}: block {block!r} in both {page[block][0]} and {mod.__name__}")
            page[block] = (mod.__name__, fn)
    return out


def render(fn) -> str:
    """What ``fn()`` prints, without leading and trailing newlines: the text of a generated block."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        fn()
    return buf.getvalue().strip("\n")


def replace_blocks(doc: str, texts: dict) -> str:
    """``doc`` with the text of each block ``<!-- BEGIN name -->\\n...<!-- END name -->`` replaced by
    ``texts[name]`` (an END marker keeps its indentation)."""
    for name, text in texts.items():
        pat = re.compile(rf"(<!-- BEGIN {name} -->\n).*?([ \t]*<!-- END {name} -->)", re.S)
        doc = pat.sub(lambda m: m.group(1) + text + "\n" + m.group(2), doc)
    return doc


def fill(pages=None) -> list[str]:
    """Rewrite the blocks of ``pages`` (repository-relative paths; ``None``: every page), atomically
    (temp file + rename).  Returns the pages written."""
    done = []
    for page, blocks in registry().items():
        if pages is not None and page not in pages:
            continue
        path = os.path.join(ROOT, page)
        with open(path, encoding="utf-8") as fh:
            doc = fh.read()
        doc = replace_blocks(doc, {b: render(fn) for b, (_, fn) in blocks.items()})
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(doc)
        os.replace(tmp, path)
        done.append(page)
    return done
