"""Rewrite the generated blocks of README.md and docs/*.md from the committed result files (no solving).

Usage: ``python experiments/render_docs.py [PAGE ...]`` (repository-relative pages, e.g.
``docs/step_rules.md``; none: every page).  The blocks and their functions are in ``docs/docblocks/``.
"""
from __future__ import annotations

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> int:
    sys.path.insert(0, os.path.join(ROOT, "docs"))
    import docblocks

    pages = (argv if argv is not None else sys.argv[1:]) or None
    known = set(docblocks.registry())
    unknown = sorted(set(pages or ()) - known)
    if unknown:
        print(f"render_docs.py: no generated blocks in {', '.join(unknown)}; pages with blocks: "
              f"{', '.join(sorted(known))}", file=sys.stderr)
        return 2
    print(", ".join(docblocks.fill(pages)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
