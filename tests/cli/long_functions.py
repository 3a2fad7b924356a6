"""List functions longer than a limit (``def`` line to the end of the body, decorators not counted).

    python tests/cli/long_functions.py [--max 60] FILE_OR_FOLDER...

Prints ``path:line name length`` per offender and exits 1 if there is one.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path


def long_functions(path: Path, max_lines: int = 60) -> list[tuple[str, int, str, int]]:
    """(path, line, qualified name, length) of every function in ``path`` longer than ``max_lines``."""
    tree = ast.parse(Path(path).read_text(), filename=str(path))
    found = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = child.end_lineno - child.lineno + 1
                if length > max_lines:
                    found.append((str(path), child.lineno, prefix + child.name, length))
                visit(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")

    visit(tree, "")
    return found


def python_files(paths: list[str]) -> list[Path]:
    out = []
    for p in map(Path, paths):
        out += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max", type=int, default=60, help="longest function allowed [lines]")
    ap.add_argument("paths", nargs="+")
    a = ap.parse_args(argv)
    rows = [r for f in python_files(a.paths) for r in long_functions(f, a.max)]
    for path, line, name, length in rows:
        print(f"{path}:{line} {name} {length} lines")
    return 1 if rows else 0


if __name__ == "__main__":
    sys.exit(main())
