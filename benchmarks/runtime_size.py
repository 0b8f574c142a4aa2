"""The size of the process layer (issue 25's target: messaging/ + runtime/ at most 3,500 lines, no function
over 80 lines): lines per file and every function longer than 80 lines, as Markdown.

    python benchmarks/runtime_size.py [--out benchmarks/results/runtime_size.md]

Lines are physical lines of the .py files (docstrings and comments included, as ``wc -l`` counts them).
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "src" / "gcr"
PARTS = ("messaging", "runtime")
LIMIT_LINES, LIMIT_FN = 3500, 80


def long_functions(path: Path) -> list[tuple[str, int]]:
    """(qualified name, lines) of every function in ``path`` longer than LIMIT_FN lines."""
    tree = ast.parse(path.read_text())
    out = []

    def visit(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = child.end_lineno - child.lineno + 1
                if n > LIMIT_FN:
                    out.append((prefix + child.name, n))
                visit(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")

    visit(tree, "")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "runtime_size.md"))
    args = ap.parse_args()
    files = sorted(p for part in PARTS for p in (ROOT / part).rglob("*.py"))
    rows = [(p.relative_to(ROOT), len(p.read_text().splitlines()), long_functions(p)) for p in files]
    total = sum(n for _, n, _ in rows)
    long = [(f"{p}:{name}", n) for p, _, fns in rows for name, n in fns]
    lines = [
        f"`python benchmarks/runtime_size.py`: src/gcr/{{{','.join(PARTS)}}}/**.py.",
        "",
        f"**{total:,} lines** in {len(rows)} files (target: at most {LIMIT_LINES:,}); "
        f"**{len(long)} functions over {LIMIT_FN} lines** (target: none).",
        "",
        "| file | lines | functions over 80 lines |",
        "|---|---|---|",
    ]
    for p, n, fns in sorted(rows, key=lambda r: -r[1]):
        lines.append(f"| {p} | {n:,} | {', '.join(f'{name} ({k})' for name, k in fns) or '-'} |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:3]))


if __name__ == "__main__":
    main()
