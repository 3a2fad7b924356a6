"""Error types of the training package, subclasses of the suite's (``schemas.errors``).

``UsageError`` is a bad request by the caller (unknown holdout specimen, bundle already there);
``DataError`` is a fault in the data handed in (missing ``dataset.json``, missing columns, no usable
labels). Each carries the suite's ``exit_code``: 2 for the first, 1 for the second.
"""

from __future__ import annotations

from schemas import errors as suite


class TrainingError(suite.SuiteError):
    """Base class of the errors this package raises on purpose."""


class UsageError(TrainingError, suite.UsageError):
    """The request cannot be served as asked (exit code 2 on the command line)."""


class DataError(TrainingError, suite.DataError):
    """The dataset or bundle on disk is unusable (exit code 1 on the command line)."""


class SpecMismatchError(DataError):
    """A bundle was made for a different FeatureSpec than the one expected."""
