"""``macro``: the umbrella command; mounts every package's CLI (``macro acq record`` = ``acq record``).

Exit codes as every command of the suite (``schemas.cli``): 0 ok, 1 failure, 2 usage.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

import click

from schemas.cli import SuiteGroup, suite_group


class _Lazy(SuiteGroup):
    """Mounts sub-CLIs on first use so ``macro --help`` stays fast."""

    SUBS = {"acq": "acq.cli", "features": "features.cli", "train": "training.cli", "runtime": "runtime.cli"}

    def list_commands(self, ctx):
        names = []
        for name, mod in self.SUBS.items():
            if importlib.util.find_spec(mod.split(".")[0]) is not None:
                try:
                    importlib.import_module(mod)
                    names.append(name)
                except ImportError:
                    pass
        return names + sorted(super().list_commands(ctx))

    def get_command(self, ctx, name):
        if name in self.SUBS:
            try:
                return importlib.import_module(self.SUBS[name]).main
            except ImportError:
                return None
        return super().get_command(ctx, name)


@suite_group(cls=_Lazy)
def main() -> None:
    """RL-MACRO: record, build datasets, train and run closed-loop bone milling, on the twin or a rig.

    \b
    Example:
      macro acq record --specimen rib-01 --duration 10 --out data/sessions
    """


@main.command("demo")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("data/demo"), show_default=True)
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
              help="Parallel processes (recording, features, trials).")
@click.option("--no-skull", "--no-skulls", "no_skull", is_flag=True, help="Leave out the skull trials (a-f).")
# the twin's profiles (twin.PROFILES; named here, as importing twin costs most of a second at start-up)
@click.option("--twin-profile", type=click.Choice(["realistic", "ideal", "realistic-lap-heat"]), default="realistic",
              show_default=True,
              help="The twin's nuisances: 'realistic' (burr wear, irrigation, drift, noise), 'ideal', or 'realistic-lap-heat' (realistic, and the bone keeps an earlier pass's heat).")
def demo_cmd(out, workers, no_skull, twin_profile):
    """Run the whole suite on the twin and write a report (Markdown, PNG, HTML).

    A reduced campaign, features build, both trainings, a population evaluation on unseen ribs and on the
    skulls a-f (statistics over specimens). Stages
    whose results exist are kept, so a second run only rebuilds the report.

    \b
    Example:
      macro demo --out data/demo
    """
    import time

    from macro_demo import DemoConfig, run

    t0 = time.monotonic()
    cfg = DemoConfig(out=out, workers=workers, skulls=() if no_skull else DemoConfig.skulls, twin_profile=twin_profile)
    report = run(cfg, say=lambda s: click.echo(f"{time.monotonic() - t0:7.1f} s  {s}", err=True))
    click.echo(str(report))


if __name__ == "__main__":
    main()
