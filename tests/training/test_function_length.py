"""No function in ``training/`` is longer than 60 lines, counted from ``def`` to the last line of its body."""

import ast
from pathlib import Path

MAX_LINES = 60
TRAINING = Path(__file__).resolve().parents[2] / "training"


def long_functions(root: Path, max_lines: int = MAX_LINES) -> list[str]:
    """``path:line name (n lines)`` for every function or method under ``root`` longer than ``max_lines``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > max_lines:
                    found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({n} lines)")
    return found


def test_no_training_function_is_longer_than_60_lines():
    assert long_functions(TRAINING) == []


def test_the_count_runs_from_def_to_the_last_body_line(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))  # def + 60 lines = 61
    (tmp_path / "m.py").write_text(f"def f():\n{body}\n\n\ndef g():\n    return 1\n")
    assert long_functions(tmp_path) == [f"{tmp_path.name}/m.py:1 f (61 lines)"]
    assert long_functions(tmp_path, MAX_LINES + 1) == []
