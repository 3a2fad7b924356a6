"""Click glue: one error convention for ``acq``, ``features``, ``train``, ``runtime`` and ``macro``.

Every command group of the suite is a :class:`SuiteGroup` (``@suite_group()``). An error that a command
lets escape becomes ONE line ``error: <message>`` on stderr and the command's exit code:

- a :class:`schemas.errors.SuiteError` exits with its ``exit_code`` (``UsageError`` 2, ``DataError`` 1);
- the suite's well-known library errors: ``schemas.SessionFormatError`` 1, ``acq.rigfile.RigFileError`` 2
  and ``acq.devices.base.DeviceError`` 1 (the last two looked up in ``sys.modules``: an error of a module
  that was never imported cannot have been raised, so schemas imports no acq), and whatever a CLI adds
  with :func:`register_error`;
- ``OSError`` 1, naming the path;
- click's own usage errors (a bad option value, an unknown command) 2, on one line as well;
- ``KeyboardInterrupt`` 130.

Anything else is a bug and keeps its traceback. Library code raises; only this layer picks exit codes.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager

import click

from .errors import EXIT_FAILED, EXIT_OK, EXIT_USAGE, SuiteError, UsageError
from .manifest import SessionFormatError

EXIT_INTERRUPTED = 130

EXIT_CODES_HELP = (f"Exit codes: {EXIT_OK} ok; {EXIT_FAILED} failure (data, device, or an outcome that is "
                   f"not a success); {EXIT_USAGE} usage (a bad option, path or existing output).")
"""The line every group's ``--help`` ends with (see docs/interfaces.md, "Exit codes")."""

_REGISTERED: list[tuple[type[BaseException] | str, int]] = [
    ("acq.rigfile:RigFileError", EXIT_USAGE),
    ("acq.devices.base:DeviceError", EXIT_FAILED),
]
"""(error type or ``"module:Class"``, exit code) of library errors that are not ``SuiteError`` subclasses."""


def register_error(exc_type: type[BaseException] | str, exit_code: int) -> None:
    """Map a library's own error type (not a ``SuiteError``) to an exit code for every command.

    ``exc_type`` may be ``"module:Class"``: it is looked up in ``sys.modules`` when an error escapes, so
    a CLI can register the errors of a module it imports only inside a command.
    """
    if exit_code not in (EXIT_FAILED, EXIT_USAGE):
        raise ValueError(f"exit_code must be {EXIT_FAILED} or {EXIT_USAGE}, got {exit_code}")
    if (exc_type, exit_code) not in _REGISTERED:
        _REGISTERED.append((exc_type, exit_code))


def _resolve(exc_type: type[BaseException] | str) -> type[BaseException] | None:
    if not isinstance(exc_type, str):
        return exc_type
    module, name = exc_type.split(":")
    return getattr(sys.modules.get(module), name, None)


def exit_code_for(exc: BaseException) -> int | None:
    """The exit code an escaped ``exc`` maps to, or None when it is not one the suite raises on purpose.

    >>> exit_code_for(UsageError("x")), exit_code_for(FileNotFoundError(2, "No such file", "a.csv"))
    (2, 1)
    >>> exit_code_for(ZeroDivisionError()) is None
    True
    """
    if isinstance(exc, SuiteError):
        return int(exc.exit_code)
    if isinstance(exc, SessionFormatError):
        return EXIT_FAILED
    for exc_type, code in _REGISTERED:
        cls = _resolve(exc_type)
        if cls is not None and isinstance(exc, cls):
            return code
    if isinstance(exc, OSError):
        return EXIT_FAILED
    return None


def error_message(exc: BaseException) -> str:
    """One line for ``exc``; an ``OSError`` names its path.

    >>> error_message(FileNotFoundError(2, "No such file or directory", "data/x.csv"))
    'data/x.csv: No such file or directory'
    >>> error_message(ValueError("two\\nlines"))
    'two; lines'
    """
    if isinstance(exc, OSError) and exc.strerror and exc.filename is not None:
        where = f"{exc.filename} -> {exc.filename2}" if exc.filename2 is not None else f"{exc.filename}"
        text = f"{where}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return _one_line(text)


def _one_line(text: str) -> str:
    return "; ".join(part.strip() for part in text.splitlines() if part.strip())


class CommandFailed(click.ClickException):
    """What an escaped error becomes: shown as one ``error:`` line, exits with ``exit_code``."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code

    def show(self, file=None) -> None:
        click.echo(f"error: {self.message}", err=True)


class SuiteGroup(click.Group):
    """A click group whose commands follow the suite's error convention (see the module docstring).

    Its ``--help`` ends with the exit codes. Nested groups (``macro acq record``) translate once, at the
    innermost group.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("epilog", EXIT_CODES_HELP)
        kwargs.setdefault("context_settings", {"help_option_names": ["-h", "--help"]})
        super().__init__(*args, **kwargs)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.Abort, CommandFailed):
            raise
        except click.UsageError as exc:
            hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
            raise CommandFailed(_one_line(exc.format_message()) + hint, EXIT_USAGE) from exc
        except click.ClickException as exc:
            raise CommandFailed(_one_line(exc.format_message()), exc.exit_code) from exc
        except KeyboardInterrupt:
            raise CommandFailed("interrupted", EXIT_INTERRUPTED) from None
        except Exception as exc:
            code = exit_code_for(exc)
            if code is None:
                raise
            raise CommandFailed(error_message(exc), code) from exc


def suite_group(name: str | None = None, **kwargs):
    """``@click.group`` with the suite's error convention, ``-h`` and the exit codes in ``--help``."""
    return click.group(name, cls=kwargs.pop("cls", SuiteGroup), **kwargs)


@contextmanager
def usage_errors(*types: type[BaseException]):
    """Inside: a ``ValueError`` (or one of ``types``) is the request's fault and becomes a ``UsageError``.

    For building a frozen config from options, whose ``__post_init__`` validates with ``ValueError``.
    """
    try:
        yield
    except SuiteError:
        raise
    except (types or (ValueError,)) as exc:
        raise UsageError(error_message(exc)) from exc


class LazyProgress:
    """A ``rich.progress.Progress`` bar that appears on its first ``update``: a command that fails before
    any work was done shows its one error line and nothing else.

    ``with LazyProgress(*columns, console=err, total=n) as bar: bar.update(advance=1, description=...)``
    """

    def __init__(self, *columns, console, total: float | None, description: str = "", **fields):
        self.columns, self.console, self.total = columns, console, total
        self.description, self.fields = description, fields
        self._bar = self._task = None

    def update(self, **kwargs) -> None:
        if self._bar is None:
            from rich.progress import Progress

            self._bar = Progress(*self.columns, console=self.console)
            self._bar.start()
            self._task = self._bar.add_task(self.description, total=self.total, **self.fields)
        self._bar.update(self._task, **kwargs)

    def __enter__(self) -> "LazyProgress":
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()


def cache_option(command):
    """``--cache DIR`` (env ``RLMACRO_CACHE``): where a command keeps its local copies of URL inputs and
    outputs (``schemas.storage``; default ``~/.cache/rl-macro``)."""
    from .storage import CACHE_ENV, DEFAULT_CACHE

    return click.option("--cache", type=click.Path(file_okay=False), default=None, envvar=CACHE_ENV,
                        help=f"Folder for local copies of URL inputs and outputs [env {CACHE_ENV}; default "
                             f"{DEFAULT_CACHE}].")(command)


def executor_options(command):
    """``--executor local|ray``, ``--ray-address ADDR`` and ``--retries N`` (``schemas.executor``) on a
    command that also has ``--workers``; :func:`executor_config` turns them into an ``ExecutorConfig``."""
    command = click.option("--retries", type=click.IntRange(min=0), default=2, show_default=True,
                           help="Extra attempts of a task whose worker died or that crashed (bad data is "
                                "reported, never retried).")(command)
    command = click.option("--ray-address", default=None, metavar="ADDR",
                           help="With --executor ray: the cluster to join (HOST:PORT of `ray start --head`, or "
                                "auto) [default: start a local Ray of --workers CPUs].")(command)
    return click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
                        help="Run the tasks in local processes or on Ray (pip install -e '.[ray]'); with ray, "
                             "--workers is the tasks running at once.")(command)


def executor_config(executor: str, workers: int, ray_address: str | None, retries: int):
    """The ``ExecutorConfig`` of :func:`executor_options`' values (``UsageError`` on a bad combination)."""
    from .executor import ExecutorConfig

    return ExecutorConfig(kind=executor, workers=max(1, workers), ray_address=ray_address, retries=retries)
