"""No function in ``acq/``, ``runtime/``, ``training/`` and the command-line layer is longer than 60 lines."""

from pathlib import Path

from .long_functions import long_functions, python_files

ROOT = Path(__file__).resolve().parents[2]
CHECKED = ["acq", "runtime", "training", "features/cli.py", "macro_cli.py", "macro_demo.py", "schemas/cli.py"]
ALLOWED: dict[str, str] = {}  # "path" -> why a function there may be longer


def test_no_function_is_longer_than_60_lines():
    files = [f for f in python_files([str(ROOT / p) for p in CHECKED])
             if f.relative_to(ROOT).as_posix() not in ALLOWED]
    assert len(files) >= 60
    assert [r for f in files for r in long_functions(f, 60)] == []


def test_the_lister_counts_from_def_to_the_end_of_the_body(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("@decorator\ndef short():\n    pass\n\n\nclass C:\n    def long(self):\n"
                   + "        x = 1\n" * 60 + "\n\ndef nested():\n    def inner():\n" + "        y = 2\n" * 3)
    assert long_functions(src, 60) == [(str(src), 7, "C.long", 61)]
    assert [r[2] for r in long_functions(src, 3)] == ["C.long", "nested", "nested.inner"]
