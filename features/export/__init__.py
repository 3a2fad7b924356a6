"""``features export``: a features dataset written for other tools (docs/interfaces.md, "Minari datasets").

This sub-package sits above ``training``: the one format, ``minari``, holds the offline transitions that
``train policy`` learns from, and those are ``training``'s to compute (the observer bundle's dT_hat, the
decision-period pairing, eq. 9; ``training.minari_io``). So ``features.export`` imports ``training``, while
``training`` imports the rest of ``features`` and never ``features.export``: no cycle forms
(``tests/test_code_rules.py``, ``ALLOWED_EXTRA``; ``docs/architecture.md``).
"""

from __future__ import annotations

from pathlib import Path

from schemas.errors import UsageError

FORMATS = ("minari",)


def export(fmt: str, dataset: str | Path, observer: str | Path, out: str | Path, **options):
    """Write ``dataset`` in format ``fmt`` under ``out``; ``options`` go to the format's writer
    (``minari``: ``training.minari_io.export``). Returns the writer's result."""
    if fmt == "minari":
        from training.minari_io import export as export_minari

        return export_minari(dataset, observer, out, **options)
    raise UsageError(f"unknown export format {fmt!r}; known: {', '.join(FORMATS)}")
