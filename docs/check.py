"""Check the documentation pages: every relative link resolves, every module named in backticks imports,
and every ``python`` code block runs.

Run by ``make docs``; exits 1 listing what is wrong.
"""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
MODULE = re.compile(r"`((?:fgraph|kalman|i2c)(?:\.[A-Za-z_]\w*)*)`")
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def problems_of(page: Path) -> list:
    text = page.read_text()
    found = []
    for target in LINK.findall(text):
        if "://" not in target and not (page.parent / target).exists():
            found.append(f"{page.name}: link to {target} does not resolve")
    for name in sorted(set(MODULE.findall(text))):
        try:
            importlib.import_module(name)
        except ImportError:
            parent, _, attr = name.rpartition(".")
            try:
                if not parent or not hasattr(importlib.import_module(parent), attr):
                    found.append(f"{page.name}: `{name}` is neither a module nor a name in one")
            except ImportError:
                found.append(f"{page.name}: `{name}` does not import")
    for k, block in enumerate(BLOCK.findall(text), 1):
        try:
            exec(compile(block, f"{page.name} block {k}", "exec"), {"__name__": "__docs__"})
        except Exception as exc:  # a page's example that fails is what this check reports
            found.append(f"{page.name}: python block {k} raised {type(exc).__name__}: {exc}")
    return found


def main() -> int:
    sys.path.insert(0, str(ROOT))
    pages = sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.relative_to(DOCS).parts)
    found = [p for page in pages for p in problems_of(page)]
    for line in found:
        print(line, file=sys.stderr)
    print(f"docs: {len(pages)} pages checked, {len(found)} problems")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
