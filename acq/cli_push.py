"""``acq push SESSION DEST``: upload finished sessions to a folder or URL (a command the main ``acq``
group mounts). Options -> ``acq.push.PushConfig`` -> ``push(config)``."""

from __future__ import annotations

from pathlib import Path

import click
from rich.console import Console
from rich.progress import DownloadColumn, TextColumn, TimeElapsedColumn, TransferSpeedColumn

from schemas.cli import LazyProgress


@click.command("push")
@click.argument("session", type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.argument("dest")
def push_cmd(session, dest):
    """Upload SESSION (or each session in a folder of sessions) to DEST/<session id>/, verified by SHA-256.

    DEST is a folder or a URL (s3://, gs://, abfs://, file://; docs/scale.md, "Object storage").
    session.json goes last, so a session appears at DEST only when whole. An interrupted push, run
    again, uploads only what is missing or differs. A session that is not finished, or whose files
    differ from their SHA-256 in session.json, is refused (in a folder of sessions: skipped, exit 1).

    \b
    Examples:
      acq push data/sessions/rib-01_line_vf3_n20000_ap1_s0_20261215T101500 s3://lab/sessions
      AWS_ENDPOINT_URL=http://minio.lab:9000 acq push data/sessions s3://lab/sessions
    """
    from schemas.storage import display

    from .push import PushConfig, push

    err = Console(stderr=True, soft_wrap=True)
    with LazyProgress(TextColumn("[bold]push"), DownloadColumn(), TransferSpeedColumn(), TimeElapsedColumn(),
                      TextColumn("{task.description}"), console=err, total=None) as bar:
        report = push(PushConfig(source=session, dest=dest), on_bytes=lambda n: bar.update(advance=n),
                      on_file=lambda name, what: bar.update(description=f"{what} {name}"))
    n = len(report.sessions)
    err.print(f"pushed {n} session{'' if n == 1 else 's'} to {display(dest)}: {len(report.uploaded)} files uploaded "
              f"({report.bytes_up / 1e6:.1f} MB), {len(report.verified)} already there "
              f"({report.bytes_checked / 1e6:.1f} MB), {report.seconds:.1f} s "
              f"({report.rate_mb_s():.1f} MB/s sent and read back)", highlight=False)
    for name, why in report.skipped.items():
        err.print(f"[yellow]skipped[/] {name}: {why}", highlight=False)
    if report.skipped:
        raise click.exceptions.Exit(1)
