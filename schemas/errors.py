"""The error types every command of the suite maps to an exit code.

One convention for ``acq``, ``features``, ``train``, ``runtime`` and ``macro``:

- exit 0: the work was done;
- exit 1 (:class:`DataError`, or an outcome that is not a success such as an incomplete session or a
  trial that ended in a fault): the input data, a device or the run itself failed;
- exit 2 (:class:`UsageError`): the request was wrong (an option, a path, an existing output).

Library code raises these (or subclasses); only the command-line layer turns them into exit codes.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


class SuiteError(Exception):
    """Base of the errors the suite raises on purpose; ``exit_code`` is what a command exits with."""

    exit_code = EXIT_FAILED


class UsageError(SuiteError, ValueError):
    """The request cannot be served as asked: a bad option, path or existing output (exit 2)."""

    exit_code = EXIT_USAGE


class DataError(SuiteError, ValueError):
    """The data, bundle or device handed in is unusable, or the run failed (exit 1)."""

    exit_code = EXIT_FAILED


def check_path_component(value: str, what: str = "session id") -> str:
    """Return ``value`` if it is one path component; raise :class:`UsageError` naming the fault.

    >>> check_path_component("rib-01_line_s0")
    'rib-01_line_s0'
    >>> check_path_component("../escape")
    Traceback (most recent call last):
    ...
    schemas.errors.UsageError: session id '../escape' must be one folder name (no '/', '\\\\' or '..')
    """
    if not value or not value.strip():
        raise UsageError(f"{what} must not be empty")
    if "/" in value or "\\" in value or value in (".", "..") or ".." in value.split("/") or value.startswith(".."):
        raise UsageError(f"{what} {value!r} must be one folder name (no '/', '\\\\' or '..')")
    if "\x00" in value:
        raise UsageError(f"{what} {value!r} contains a NUL character")
    return value
