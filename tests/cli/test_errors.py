"""One error convention for every command (``schemas.cli``): one ``error:`` line on stderr, exit 0/1/2."""

import importlib

import click
import pytest
from click.testing import CliRunner

from schemas.cli import EXIT_CODES_HELP, SuiteGroup, exit_code_for, register_error, suite_group
from schemas.errors import DataError, UsageError

CLIS = {"acq": "acq.cli", "features": "features.cli", "train": "training.cli", "runtime": "runtime.cli",
        "macro": "macro_cli"}


def _main(name: str) -> click.Group:
    return importlib.import_module(CLIS[name]).main


def _bad_inputs(tmp):
    (tmp / "a_file").write_text("x")
    return [
        ("acq", ["info", tmp / "no_session"], 1),
        ("acq", ["record", "--schedule", tmp / "no_steps.csv", "--out", tmp / "s"], 2),
        ("acq", ["rig", "check", tmp / "no_rig.toml"], 2),
        ("acq", ["record", "--rt-priority", "100", "--out", tmp / "s"], 2),
        ("features", ["build", tmp / "no_sessions", "--out", tmp / "ds"], 2),
        ("features", ["info", tmp], 1),
        ("train", ["observer", tmp, "--out", tmp / "o"], 1),
        ("runtime", ["compare", tmp / "no_trials"], 1),
        ("runtime", ["run", "--policy", tmp / "no_policy", "--observer", tmp, "--out", tmp / "t"], 2),
        ("runtime", ["run", "--policy", tmp, "--observer", tmp, "--out", tmp / "t", "--rt-priority", "0"], 2),
        ("runtime", ["eval", "--specimens", "rib-04,rib-05", "--policy", tmp, "--observer", tmp, "--out", tmp / "e",
                     "--workers", "2", "--rt-priority", "20"], 2),
        ("macro", ["demo", "--out", tmp / "a_file"], 2),
        ("macro", ["acq", "info", tmp / "no_session"], 1),
        ("macro", ["runtime", "run", "--trials", "0"], 2),
    ]


@pytest.mark.parametrize("case", range(14))
def test_bad_input_is_one_error_line_on_stderr_and_its_exit_code(tmp_path, case):
    name, args, code = _bad_inputs(tmp_path)[case]
    r = CliRunner().invoke(_main(name), [str(a) for a in args])
    assert r.exit_code == code, (name, args, r.output, r.exception)
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), (name, args, r.stderr)
    assert r.stdout == "", r.stdout
    assert not (tmp_path / "s").exists() and not (tmp_path / "ds").exists() and not (tmp_path / "o").exists()


def _toy(exc: BaseException | None) -> click.Group:
    @suite_group()
    def toy():
        """A toy group."""

    @toy.command()
    def go():
        if exc is not None:
            raise exc
        click.echo("done")

    return toy


@pytest.mark.parametrize("exc, code, message", [
    (UsageError("--x must be > 0"), 2, "error: --x must be > 0"),
    (DataError("no dataset.json in d"), 1, "error: no dataset.json in d"),
    (FileNotFoundError(2, "No such file or directory", "data/x.parquet"), 1,
     "error: data/x.parquet: No such file or directory"),
    (KeyboardInterrupt(), 130, "error: interrupted"),
    (DataError("a message\nover two lines"), 1, "error: a message; over two lines"),
])
def test_an_escaped_error_becomes_one_line_and_its_code(exc, code, message):
    r = CliRunner().invoke(_toy(exc), ["go"])
    assert (r.exit_code, r.stderr) == (code, message + "\n")


def test_the_well_known_library_errors_map_to_their_codes():
    from acq.devices.base import DeviceError
    from acq.rigfile import RigFileError
    from schemas import SessionFormatError

    assert exit_code_for(SessionFormatError("s")) == 1
    assert exit_code_for(RigFileError("r")) == 2
    assert exit_code_for(DeviceError("d")) == 1


class LabError(RuntimeError):
    """A library's own error type that is not a SuiteError."""


def test_a_registered_error_by_name_and_a_bug_keeps_its_traceback():
    r = CliRunner().invoke(_toy(ZeroDivisionError("a bug")), ["go"])
    assert r.exit_code == 1 and isinstance(r.exception, ZeroDivisionError)  # not ours: keeps its traceback
    r = CliRunner().invoke(_toy(LabError("the lab is closed")), ["go"])
    assert isinstance(r.exception, LabError)
    register_error(f"{LabError.__module__}:LabError", 2)
    r = CliRunner().invoke(_toy(LabError("the lab is closed")), ["go"])
    assert (r.exit_code, r.stderr) == (2, "error: the lab is closed\n")


def test_click_usage_errors_are_one_line_too_and_success_is_0():
    r = CliRunner().invoke(_toy(None), ["go", "--nope"])
    assert r.exit_code == 2 and len(r.stderr.splitlines()) == 1 and r.stderr.startswith("error: No such option")
    r = CliRunner().invoke(_toy(None), ["go"])
    assert (r.exit_code, r.stdout, r.stderr) == (0, "done\n", "")


def test_a_nested_group_translates_once():
    outer = SuiteGroup("outer")
    outer.add_command(_toy(UsageError("inner")), "toy")
    r = CliRunner().invoke(outer, ["toy", "go"])
    assert (r.exit_code, r.stderr) == (2, "error: inner\n")


def _commands(group: click.Group, ctx: click.Context, path: str):
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        yield f"{path} {name}", cmd
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, click.Context(cmd, info_name=name, parent=ctx), f"{path} {name}")


@pytest.mark.parametrize("name", sorted(CLIS))
def test_every_command_has_an_example_and_every_group_the_exit_codes(name):
    main = _main(name)
    assert isinstance(main, SuiteGroup)
    runner = CliRunner()
    top = runner.invoke(main, ["--help"])
    assert top.exit_code == 0 and "Example" in top.output and "Exit codes: 0 ok" in top.output
    assert " ".join(EXIT_CODES_HELP.split()) in " ".join(top.output.split())
    ctx = click.Context(main, info_name=name)
    for path, cmd in _commands(main, ctx, name):
        args = path.split()[1:] + ["--help"]
        r = runner.invoke(main, args)
        assert r.exit_code == 0 and "Example" in r.output, path
        if isinstance(cmd, click.Group):
            assert isinstance(cmd, SuiteGroup) and "Exit codes" in r.output, path
