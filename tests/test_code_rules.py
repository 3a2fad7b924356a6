"""Rules of the code base that a reviewer would otherwise check by hand, as tests that fail on a breach.

The function-length rule is in ``tests/cli/test_function_length.py``."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("acq", "features", "labeling", "training", "runtime", "schemas")
LIMIT_HOME = "schemas/rig.py"


def _sources(packages=PACKAGES):
    for pkg in packages:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def limit_literals(text: str) -> list[int]:
    """Lines (1-based) of ``text`` that write 27 or 30 beside an F_max / dT_max name (comments ignored)."""
    name = re.compile(r"(?i)(f_max|dt_max)")
    number = re.compile(r"(?<![\w.])(27|30)(\.0*)?(?![\w.])")
    return [i for i, line in enumerate(text.splitlines(), 1)
            if name.search(line.split("#", 1)[0]) and number.search(line.split("#", 1)[0])]


def test_the_limit_rule_catches_a_literal_limit_and_nothing_else():
    text = ('f_max, dT_max = float(cfg.get("f_max_n", 27.0)), 30.0\n'
            'def penalty(f, dT_max_c: float = 30): ...\n'
            'x = 127.05 + f_max  # 27 N in a comment\n'
            'y = 27.0\n')
    assert limit_literals(text) == [1, 2]


def test_the_safety_limits_are_written_only_in_schemas_rig():
    """27 N and 30 C appear as numbers beside an F_max / dT_max name only in ``schemas/rig.py``; every
    other place imports them (or reads them from a rig file or bundle)."""
    found = []
    for path in _sources(PACKAGES + ("twin",)):
        rel = path.relative_to(ROOT).as_posix()
        if rel != LIMIT_HOME:
            found += [f"{rel}:{i}" for i in limit_literals(path.read_text())]
    assert not found, "safety limits written outside schemas.rig: " + ", ".join(found)


#: which project packages each package may import (docs/architecture.md, "Packages and the import direction")
ALLOWED_IMPORTS = {
    "schemas": set(),
    "twin": set(),
    "acq": {"schemas", "twin"},
    "labeling": {"schemas"},
    "features": {"schemas", "labeling"},
    "training": {"schemas", "features"},
    "runtime": {"schemas", "acq", "features", "labeling", "training"},
}
#: sub-packages allowed more than their package: acq's tools that sit above features and labeling, and
#: features' export, whose Minari format holds train policy's transitions (training computes them: the
#: observer's dT_hat, eq. 9); training never imports features.export, so no cycle forms
ALLOWED_EXTRA = {"acq/calibrate": {"features", "labeling"}, "acq/importer": {"features", "labeling"},
                 "features/export": {"training"}}
TOP_LEVEL = set(ALLOWED_IMPORTS) | {"macro_cli", "macro_demo"}


def project_imports(path: Path) -> set[str]:
    """Top-level project packages that a source file imports (absolute imports, at any depth of the file)."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {n.split(".")[0] for n in names} & TOP_LEVEL
    return found


def test_the_import_rule_sees_imports_inside_functions(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import numpy\nfrom schemas.rig import F_MAX_N\ndef f():\n    import runtime.loop\n"
                   "    from . import sibling\n")
    assert project_imports(src) == {"schemas", "runtime"}


def test_nothing_below_features_export_imports_it():
    """``features.export`` may import ``training`` only because nothing it imports comes back to it:
    no module of ``training`` (nor of the rest of ``features``, other than its command line) imports it."""
    import ast

    found = []
    for path in _sources(("training", "features")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("features/export/") or rel == "features/cli.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n == "features.export" or n.startswith("features.export.") for n in names) or (
                    isinstance(node, ast.ImportFrom) and node.level > 0 and (node.module or "").startswith("export")):
                found.append(rel)
    assert not found, "imports of features.export: " + ", ".join(found)


def test_packages_import_only_downwards():
    """Each package imports only the packages below it (ALLOWED_IMPORTS); nothing imports the umbrella
    command, so the layers cannot form a cycle."""
    breaches = []
    for pkg, allowed in ALLOWED_IMPORTS.items():
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            extra = set().union(*(v for k, v in ALLOWED_EXTRA.items() if rel.startswith(k + "/")))
            bad = project_imports(path) - allowed - extra - {pkg}
            breaches += [f"{rel} imports {b}" for b in sorted(bad)]
    assert not breaches, "imports against docs/architecture.md: " + "; ".join(breaches)
