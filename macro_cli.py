"""``macro``: the umbrella command; mounts every package's CLI (``macro acq record`` = ``acq record``)."""

from __future__ import annotations

import importlib

import click


class _Lazy(click.Group):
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


@click.group(cls=_Lazy, context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """RL-MACRO: record, build datasets, train and run closed-loop bone milling, on the twin or a rig.

    \b
    Example:
      macro acq record --specimen rib-01 --duration 10 --out data/sessions
    """


if __name__ == "__main__":
    main()
