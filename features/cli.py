"""``features``: build training datasets from sessions and look at them. Exit 0 ok, 1 failure, 2 usage."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from schemas.cli import (
    LazyProgress,
    error_message,
    executor_config,
    executor_options,
    suite_group,
    usage_errors,
)
from schemas.errors import DataError, UsageError

err = Console(stderr=True, soft_wrap=True)
out = Console()


@suite_group()
def main() -> None:
    """Feature windows (F_rms, spectral entropy, descriptors) and IR labels as training datasets.

    \b
    Example:
      features build data/sessions --out data/datasets/ribs --workers 2
    """


@main.command("build")
@click.argument("sessions", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Dataset folder.")
@click.option("--spec", "spec_file", type=click.Path(path_type=Path), default=None,
              help="FeatureSpec JSON [default: 100 ms windows, 50 ms hop, all descriptors].")
@click.option("--workers", type=int, default=1, show_default=True, help="Parallel processes.")
@executor_options
def build_cmd(sessions, out, spec_file, workers, executor, ray_address, retries):
    """Turn a folder of sessions into one dataset (incremental: unchanged sessions are kept).

    \b
    Examples:
      features build data/sessions --out data/datasets/ribs
      features build data/sessions --out data/datasets/ribs-hann --spec hann.json --workers 2
      features build /shared/sessions --out /shared/datasets/ribs --executor ray --ray-address head:6379 --workers 32
    """
    from schemas.executor import executor_session

    from .build import BuildConfig, build_dataset, find_sessions
    from .spec import FeatureSpec

    if not Path(sessions).exists():
        raise UsageError(f"sessions folder {sessions} does not exist")
    try:
        spec = FeatureSpec.load(spec_file) if spec_file else FeatureSpec()
    except (OSError, ValueError) as exc:
        raise UsageError(f"spec {spec_file}: {error_message(exc)}") from None
    total = len(find_sessions(sessions))
    if total == 0:
        raise UsageError(f"no sessions (folders with session.json) under {sessions}")
    with usage_errors():
        cfg = BuildConfig(sessions=Path(sessions), out=Path(out), spec=spec, workers=max(1, workers))
    ex = executor_config(executor, workers, ray_address, retries)
    with executor_session(ex), usage_errors(), LazyProgress(
            TextColumn("[bold]features"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
            TextColumn("{task.fields[tasks]}"), TimeElapsedColumn(), console=err, total=total, tasks="") as bar:
        report = build_dataset(cfg, lambda name, st: bar.update(advance=1, description=f"{st} {name}"), executor=ex,
                               on_tasks=lambda c: bar.update(tasks=c.describe()))
    err.print(f"{len(report.built)} built, {len(report.kept)} unchanged, {len(report.skipped)} skipped; "
              f"{report.rows:,} rows in {out}", highlight=False)
    if report.latency_s:
        lat = np.array(list(report.latency_s.values()))
        err.print(f"camera latency residual (IR vs force onset): median {np.median(lat) * 1e3:.0f} ms "
                  f"over {len(lat)} sessions", highlight=False)
    for name, why in report.skipped.items():
        err.print(f"[yellow]skipped[/] {name}: {why}", highlight=False)
    click.echo(str(out))
    if report.skipped:
        raise click.exceptions.Exit(1)


@main.command("info")
@click.argument("dataset", type=click.Path(path_type=Path))
def info_cmd(dataset):
    """Rows, specimens, label coverage and per-column statistics of a dataset.

    \b
    Example:
      features info data/datasets/ribs
    """
    from .build import load_dataset

    try:
        manifest, df = load_dataset(dataset)
    except FileNotFoundError as exc:
        raise DataError(error_message(exc)) from None
    out.print(f"[bold]{dataset}[/]  {df.height:,} rows, {df['session_id'].n_unique()} sessions, "
              f"FeatureSpec {manifest['feature_spec_hash']}")
    t = Table("specimen", "sessions", "rows", "label coverage")
    for spec_id in sorted(df["specimen"].unique().to_list()):
        d = df.filter(df["specimen"] == spec_id)
        t.add_row(spec_id, str(d["session_id"].n_unique()), f"{d.height:,}", f"{d['label_ok'].mean():.1%}")
    out.print(t)
    flags = df.group_by("label_flag").len().sort("len", descending=True)
    out.print("label flags: " + ", ".join(f"{f} {n:,}" for f, n in flags.iter_rows()))
    s = Table("column", "mean", "std", "min", "max")
    for c in ["v_f", "n", "a_p"] + manifest["observer_columns"] + ["dT_label"]:
        col = df[c] if c != "dT_label" else df.filter(df["label_ok"])[c]
        s.add_row(c, f"{col.mean():.4g}", f"{col.std():.4g}", f"{col.min():.4g}", f"{col.max():.4g}")
    out.print(s)


if __name__ == "__main__":
    main()
