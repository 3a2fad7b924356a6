"""Error types of the training package.

``UsageError`` is a bad request by the caller (unknown holdout specimen, bundle already there);
``DataError`` is a fault in the data handed in (missing ``dataset.json``, missing columns, no usable
labels). The CLI maps the first to exit code 2 and the second to exit code 1.
"""

from __future__ import annotations


class TrainingError(Exception):
    """Base class of the errors this package raises on purpose."""


class UsageError(TrainingError, ValueError):
    """The request cannot be served as asked (exit code 2 on the command line)."""


class DataError(TrainingError, ValueError):
    """The dataset or bundle on disk is unusable (exit code 1 on the command line)."""


class SpecMismatchError(DataError):
    """A bundle was made for a different FeatureSpec than the one expected."""
