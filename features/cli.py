"""``features``: build training datasets from sessions, look at them, export them (Minari). Exit 0 ok, 1 failure,
2 usage."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from schemas.cli import (
    LazyProgress,
    cache_option,
    error_message,
    executor_config,
    executor_options,
    suite_group,
    usage_errors,
)
from schemas.errors import DataError, UsageError

err = Console(stderr=True, soft_wrap=True)
out = Console()


def _log(line: str) -> None:
    err.print(line, highlight=False)


@suite_group()
def main() -> None:
    """Feature windows (F_rms, spectral entropy, descriptors) and IR labels as training datasets.

    \b
    Examples:
      features build data/sessions --out data/datasets/ribs --workers 2
      features export data/datasets/ribs --format minari --observer models/observer --out data/minari
    """


@main.command("build")
@click.argument("sessions", type=click.Path())
@click.option("--out", type=click.Path(), required=True, help="Dataset folder or URL.")
@click.option("--spec", "spec_file", type=click.Path(path_type=Path), default=None,
              help="FeatureSpec JSON [default: 100 ms windows, 50 ms hop, all descriptors].")
@click.option("--workers", type=int, default=1, show_default=True, help="Parallel processes.")
@executor_options
@cache_option
def build_cmd(sessions, out, spec_file, workers, executor, ray_address, retries, cache):
    """Turn a folder of sessions into one dataset (incremental: unchanged sessions are kept).

    SESSIONS and --out may be URLs (s3://, gs://, abfs://, file://): the sessions' tables are copied
    into the cache and the dataset is built there, then uploaded (docs/scale.md, "Object storage").

    \b
    Examples:
      features build data/sessions --out data/datasets/ribs
      features build data/sessions --out data/datasets/ribs-hann --spec hann.json --workers 2
      features build s3://lab/sessions --out s3://lab/datasets/ribs
      features build /shared/sessions --out /shared/datasets/ribs --executor ray --ray-address head:6379 --workers 32
    """
    from schemas import MANIFEST_NAME
    from schemas.executor import executor_session
    from schemas.storage import display, is_remote, staged_input, staged_output

    from .build import BuildConfig, build_dataset, find_sessions
    from .spec import FeatureSpec

    if not is_remote(sessions) and not Path(sessions).exists():
        raise UsageError(f"sessions folder {sessions} does not exist")
    try:
        spec = FeatureSpec.load(spec_file) if spec_file else FeatureSpec()
    except (OSError, ValueError) as exc:
        raise UsageError(f"spec {spec_file}: {error_message(exc)}") from None
    ex = executor_config(executor, workers, ray_address, retries)
    with staged_input(sessions, cache, include=(MANIFEST_NAME, "*.parquet"), sessions=True, log=_log) as local, \
            staged_output(out, cache, log=_log) as local_out:
        total = len(find_sessions(local))
        if total == 0:
            raise UsageError(f"no sessions (folders with session.json) under {display(sessions)}")
        with usage_errors():
            cfg = BuildConfig(sessions=Path(local), out=Path(local_out), spec=spec, workers=max(1, workers),
                              source=str(sessions) if is_remote(sessions) else None)
        with executor_session(ex), usage_errors(), LazyProgress(
                TextColumn("[bold]features"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
                TextColumn("{task.fields[tasks]}"), TimeElapsedColumn(), console=err, total=total, tasks="") as bar:
            report = build_dataset(cfg, lambda name, st: bar.update(advance=1, description=f"{st} {name}"),
                                   executor=ex, on_tasks=lambda c: bar.update(tasks=c.describe()))
    err.print(f"{len(report.built)} built, {len(report.kept)} unchanged, {len(report.skipped)} skipped; "
              f"{report.rows:,} rows in {display(out)}", highlight=False)
    if report.latency_s:
        lat = np.array(list(report.latency_s.values()))
        err.print(f"camera latency residual (IR vs force onset): median {np.median(lat) * 1e3:.0f} ms "
                  f"over {len(lat)} sessions", highlight=False)
    for name, why in report.skipped.items():
        err.print(f"[yellow]skipped[/] {name}: {why}", highlight=False)
    click.echo(display(out))
    if report.skipped:
        raise click.exceptions.Exit(1)


@main.command("info")
@click.argument("dataset", type=click.Path())
@cache_option
def info_cmd(dataset, cache):
    """Rows, specimens, label coverage and per-column statistics of a dataset (a folder or URL).

    \b
    Example:
      features info data/datasets/ribs
    """
    from schemas.storage import display, staged_input

    from .build import load_dataset

    try:
        with staged_input(dataset, cache, log=_log) as local:
            manifest, df = load_dataset(local)
    except FileNotFoundError as exc:
        raise DataError(error_message(exc)) from None
    out.print(f"[bold]{display(dataset)}[/]  {df.height:,} rows, {df['session_id'].n_unique()} sessions, "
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


@main.command("export")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(["minari"]), required=True,
              help="minari: the offline transitions of train policy as a Minari dataset.")
@click.option("--observer", type=click.Path(path_type=Path), required=True,
              help="Observer bundle that supplies dT_hat (trained on DATASET's FeatureSpec).")
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="Minari root: the dataset goes to OUT/<id>/ (load it with MINARI_DATASETS_PATH=OUT).")
@click.option("--id", "dataset_id", default=None,
              help="Minari dataset id [default: rlmacro/ribline/<DATASET folder name>-v0].")
@click.option("--decision-period", type=float, default=0.1, show_default=True,
              help="Seconds per transition, as train policy --decision-period.")
@click.option("--w-safe", type=float, default=1.0, show_default=True,
              help="Weight of the force and temperature penalty of the reward, as train policy --w-safe.")
@click.option("--author", default=None, help="Author recorded in the dataset's metadata.")
@click.option("--author-email", default=None, help="Contact recorded in the dataset's metadata.")
@click.option("--overwrite", is_flag=True, help="Replace a dataset of the same id under OUT.")
def export_cmd(dataset, fmt, observer, out, dataset_id, decision_period, w_safe, author, author_email, overwrite):
    """Write DATASET's offline transitions (those train policy uses) in another format.

    With --format minari: observations [dT_hat, F_rms, S_ent], actions (v_f, n, a_p), eq. 9 rewards,
    terminations, truncations and the safety cost in infos, one Minari episode per chain of decision
    periods; the metadata carries the FeatureSpec hash, the source dataset's hash, the observer bundle's and
    the environment spec (rlmacro/RibLine-v0 with this observer), so dataset.recover_environment() builds
    the matching env. train policy OUT/<id> --observer OBSERVER trains on it.

    \b
    Examples:
      features export data/datasets/ribs --format minari --observer models/observer --out data/minari
      MINARI_DATASETS_PATH=data/minari python -c "import minari; print(minari.load_dataset('rlmacro/ribline/ribs-v0'))"
      train policy data/minari/rlmacro/ribline/ribs-v0 --observer models/observer --out models/policy-minari
    """
    from .export import export

    res = export(fmt, dataset, observer, out, dataset_id=dataset_id, w_safe=w_safe,
                 decision_period_s=decision_period, author=author, author_email=author_email, overwrite=overwrite)
    err.print(f"{res.dataset_id}: {res.episodes} episodes, {res.steps:,} steps", highlight=False)
    click.echo(str(res.path))


if __name__ == "__main__":
    main()
