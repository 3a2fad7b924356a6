"""``acq``: record, inspect and repair sessions. Exit codes (``schemas.cli``): 0 ok, 1 failure, 2 usage."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from schemas.cli import LazyProgress, executor_config, executor_options, suite_group, usage_errors
from schemas.errors import DataError, UsageError
from twin.profile import PROFILES as TWIN_PROFILES

from .live import live_options, live_view, parse_live
from .realtime import realtime_priority, rt_priority_option
from .recorder import RecordConfig, ScheduleStep, record, validate_config

err = Console(stderr=True, soft_wrap=True)
out = Console()


def read_schedule(path: Path) -> tuple[ScheduleStep, ...]:
    """A schedule file: CSV with header ``t_s,v_f,n,a_p`` or a JSON list of such objects."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UsageError(f"schedule {path}: {exc.strerror}") from None
    try:
        rows = json.loads(text) if text.lstrip().startswith("[") else list(csv.DictReader(text.splitlines()))
        return tuple(ScheduleStep(float(r["t_s"]), float(r["v_f"]), float(r["n"]), float(r["a_p"])) for r in rows)
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
        raise UsageError(f"schedule {path}: each row needs numeric t_s, v_f, n, a_p ({exc})") from None


@suite_group()
def main() -> None:
    """Record synchronized force, sound, IR, robot and spindle streams into sessions.

    \b
    Example:
      acq record --specimen rib-01 --vf 3 --n 20000 --ap 1.0 --duration 20 --out data/sessions
    """


@main.command("record")
@click.option("--rig", default="twin", show_default=True,
              help="'twin' (the digital twin) or a rig file, e.g. data/rigs/paper.toml.")
@click.option("--specimen", default="rib-01", show_default=True, help="Specimen id (rib-* or skull-*).")
@click.option("--protocol", default="line", show_default=True, help="Cutting protocol.")
@click.option("--vf", "v_f", type=float, default=3.0, show_default=True, help="Feed rate [mm/s].")
@click.option("--n", "n", type=float, default=20000.0, show_default=True, help="Spindle speed [rpm].")
@click.option("--ap", "a_p", type=float, default=1.0, show_default=True, help="Depth of cut [mm].")
@click.option("--duration", type=float, default=None, help="Seconds to record [default: the protocol's length].")
@click.option("--seed", type=int, default=0, show_default=True, help="Twin seed (sensor noise, micro-variation).")
@click.option("--transect", type=click.IntRange(min=0), default=0, show_default=True,
              help="Twin: which line across the specimen to cut (each has its own thickness, pores, surface).")
@click.option("--twin-profile", type=click.Choice(TWIN_PROFILES), default="realistic", show_default=True,
              help="Twin: 'realistic' adds a lab's nuisances (burr wear, irrigation, drift, noise); see docs/twin.md.")
@click.option("--tool-wear", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Twin: volume [mm^3] the burr removed before this session (0: a new burr).")
@click.option("--realtime", is_flag=True, help="Pace by the wall clock instead of running as fast as possible.")
@click.option("--schedule", type=click.Path(path_type=Path), default=None,
              help="CSV/JSON of action steps (t_s, v_f, n, a_p) applied during the run.")
@click.option("--session-id", default=None, help="Folder name [default: from the settings and the time].")
@click.option("--out", type=click.Path(path_type=Path), default=Path("data/sessions"), show_default=True)
@click.option("--overwrite", is_flag=True, help="Replace an existing session folder of the same id.")
@click.option("--quiet", is_flag=True, help="No progress display.")
@click.option("--specimen-file", type=click.Path(path_type=Path), default=None,
              help="Twin: a specimen file's constants (e.g. from acq twin-calibrate); it must name --specimen.")
@rt_priority_option
@live_options
def record_cmd(rig, specimen, protocol, v_f, n, a_p, duration, seed, transect, twin_profile, tool_wear, realtime,
               schedule, session_id, out, overwrite, quiet, specimen_file, rt_priority, live, live_allow_remote):
    """Record one session and print its folder.

    \b
    Examples:
      acq record --specimen rib-01 --vf 3 --n 20000 --ap 1.0 --duration 20 --out data/sessions
      acq record --specimen rib-02 --schedule steps.csv --realtime --out data/sessions
      acq record --specimen rib-02 --transect 3 --twin-profile ideal --out data/sessions
      acq record --specimen rib-01 --realtime --live 8765 --out data/sessions   # watch it in Foxglove
    """
    steps = read_schedule(schedule) if schedule else ()
    with usage_errors():
        cfg = RecordConfig(out=out, specimen=specimen, rig=rig, protocol=protocol, v_f=v_f, n=n, a_p=a_p,
                           duration_s=duration, seed=seed, realtime=realtime, schedule=steps,
                           session_id=session_id, overwrite=overwrite, transect=transect, twin_profile=twin_profile,
                           tool_wear_mm3=tool_wear, specimen_file=specimen_file)
        validate_config(cfg)
    address = parse_live(live, live_allow_remote) if live is not None else None
    with realtime_priority(rt_priority), live_view(address) as view:  # the view's publisher inherits the policy
        result = record(cfg, live=view) if quiet else _record_with_progress(cfg, view)
    m = result.manifest
    if result.error:
        raise DataError(f"{result.error} (session kept at {result.path}; run `acq recover {result.path}`)")
    c = m.counters["samples"]
    err.print(f"{m.status}: {m.duration_s:.2f} s, force {c.get('force', 0):,} samples, IR {c.get('ir', 0)} frames, "
              f"robot {c.get('robot', 0)} states, drops {sum(m.counters['drops'].values())}", highlight=False)
    click.echo(str(result.path))
    if result.stopped_early:
        raise click.exceptions.Exit(1)


def _record_with_progress(cfg: RecordConfig, view=None):
    with Progress(TextColumn("[bold]recording"), BarColumn(), TextColumn("{task.description}"),
                  TimeElapsedColumn(), console=err, transient=True) as bar:
        task = bar.add_task("", total=1.0)

        def show(p):
            bar.update(task, completed=p.elapsed_s / max(p.duration_s, 1e-9),
                       description=f"{p.elapsed_s:6.1f}/{p.duration_s:.1f} s  {p.samples:,} samples  "
                                   f"{p.drops} drops  {p.mb_written:.1f} MB")

        return record(cfg, progress=show, live=view)


@main.command("campaign")
@click.option("--grid", type=click.Choice(["paper", "random"]), default="paper", show_default=True,
              help="'paper': the 60 constant settings; 'random': a new random setting every --hold seconds.")
@click.option("--specimens", default="rib-01,rib-02,rib-03", show_default=True, help="Comma-separated ids.")
@click.option("--out", type=click.Path(path_type=Path), required=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--workers", type=int, default=1, show_default=True, help="Parallel recorder processes.")
@click.option("--duration", type=float, default=None, help="Seconds per run [default: each protocol's length].")
@click.option("--limit", type=int, default=None, help="Only the first N settings per specimen (a pilot).")
@click.option("--every", type=int, default=1, show_default=True,
              help="Every k-th setting of the paper grid (a reduced grid spanning the whole range).")
@click.option("--hold", default="0.2,0.8", show_default=True, metavar="LO,HI",
              help="Random grid: each setting is held for a uniform random LO..HI seconds.")
@click.option("--first-transect", type=click.IntRange(min=0), default=0, show_default=True,
              help="Session i on a specimen cuts line first+i across it (give another campaign other lines).")
@click.option("--tool-life", type=click.IntRange(min=1), default=10, show_default=True,
              help="Sessions per burr; a new burr is a tool_change event.")
@click.option("--twin-profile", type=click.Choice(TWIN_PROFILES), default="realistic", show_default=True)
@executor_options
def campaign_cmd(grid, specimens, out, seed, workers, duration, limit, every, hold, first_transect, tool_life,
                 twin_profile, executor, ray_address, retries):
    """Record a grid of runs on every specimen; already complete sessions are kept (resumable).

    \b
    Examples:
      acq campaign --grid paper --specimens rib-01,rib-02,rib-03 --out data/sessions --workers 2
      acq campaign --grid random --limit 30 --specimens rib-01,rib-02 --out data/sessions-random
      acq campaign --grid paper --out /shared/sessions --executor ray --ray-address head:6379 --workers 32
    """
    from schemas.executor import executor_session

    from .campaign import CampaignConfig, plan, run_campaign

    try:
        hold_s = tuple(float(x) for x in hold.split(","))
    except ValueError:
        raise UsageError(f"--hold must be LO,HI in seconds, got {hold!r}") from None
    with usage_errors():
        cfg = CampaignConfig(out=out, specimens=tuple(s.strip() for s in specimens.split(",") if s.strip()),
                             grid=grid, seed=seed, workers=max(1, workers), duration_s=duration, limit=limit,
                             every=every, hold_s=hold_s, first_transect=first_transect, tool_life=tool_life,
                             twin_profile=twin_profile)
        total = len(plan(cfg))
    ex = executor_config(executor, workers, ray_address, retries)
    with executor_session(ex), LazyProgress(
            TextColumn("[bold]campaign"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
            TextColumn("{task.description}"), TextColumn("{task.fields[tasks]}"), TimeElapsedColumn(), console=err,
            total=total, tasks="") as bar:
        results = run_campaign(cfg, lambda sid, st: bar.update(advance=1, description=sid), executor=ex,
                               on_tasks=lambda c: bar.update(tasks=c.describe()))
    failed = {k: v for k, v in results.items() if not v.startswith("complete")}
    err.print(f"{len(results) - len(failed)} of {len(results)} sessions complete in {out}")
    for k, v in failed.items():
        err.print(f"  {k}: {v}", highlight=False)
    if failed:
        raise click.exceptions.Exit(1)


@main.command("info")
@click.argument("session", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def info_cmd(session, as_json):
    """Streams, rates, duration, drops and gaps of a session.

    \b
    Example:
      acq info data/sessions/rib-01_line_vf3_n20000_ap1_s0_20261215T101500
    """
    from .inspect import format_json, ir_clock_line, session_info

    info = session_info(session)
    if as_json:
        click.echo(format_json(info))
        return
    out.print(f"[bold]{info['session_id']}[/]  status {info['status']}  specimen {info['specimen']}  "
              f"{info['duration_s']} s  raw.mcap {info['mcap_mb']} MB")
    p = info["protocol"]
    out.print(f"protocol {p['name']}: v_f {p['v_f']} mm/s, n {p['n']:g} rpm, a_p {p['a_p']} mm, "
              f"{len(p.get('schedule', []))} scheduled steps")
    if "imported" in info:
        imp = info["imported"]
        out.print(f"imported by acq import from {imp['sources']} files (mapping {imp['mapping']})", highlight=False)
        out.print(ir_clock_line(imp["ir_clock"]), highlight=False)
    t = Table("stream", "rows", "rate [Hz]", "span [s]", "MB", "drops", "gaps")
    fam = {"force": "daq", "audio": "daq", "ir": "thermal_camera", "robot": "robot", "spindle": "spindle"}
    for name, s in info["streams"].items():
        t.add_row(name, f"{s['rows']:,}", f"{s['rate_hz']:g}", f"{s['span_s']:g}", f"{s['mb']:g}",
                  str(info["drops"].get(fam.get(name, ""), "")), str(info["gaps"].get(fam.get(name, ""), "")))
    out.print(t)


@main.command("check")
@click.argument("session", type=click.Path(path_type=Path))
def check_cmd(session):
    """Validate a session; exit 1 naming the first fault.

    \b
    Example:
      acq check data/sessions/rib-01_line_vf3_n20000_ap1_s0_20261215T101500
    """
    from .inspect import check_session

    rep = check_session(session)
    for c in rep.checks:
        err.print(f"[green]ok[/] {c}", highlight=False)
    if not rep.ok:
        for f in rep.faults[1:]:
            err.print(f"[red]fault[/] {f}", highlight=False)
        raise DataError(rep.faults[0])
    click.echo(f"{session}: ok")


@main.command("recover")
@click.argument("session", type=click.Path(path_type=Path))
def recover_cmd(session):
    """Rebuild a session whose recorder was killed or hit an I/O error (from what raw.mcap holds).

    \b
    Example:
      acq recover data/sessions/rib-01_line_vf3_n20000_ap1_s0_20261215T101500
    """
    from .inspect import recover_session

    res = recover_session(session)
    m = res.manifest
    err.print(f"recovered {m.session_id}: {m.duration_s:.2f} s, {res.derived_counts}", highlight=False)
    click.echo(str(res.path))


@main.command("import")
@click.argument("mapping", type=click.Path(path_type=Path), required=False)
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Folder of sessions to import into; with --template, the template file [default: stdout].")
@click.option("--session-id", default=None, help="Folder name [default: the mapping's import.session_id].")
@click.option("--overwrite", is_flag=True, help="Replace an existing session folder of the same id.")
@click.option("--template", "template_kind", default=None,
              type=click.Choice(["lab", "tdms", "csv", "hdf5", "tiff", "y16", "rosbag"]),
              help="Write a commented mapping template of this kind instead of importing.")
def import_cmd(mapping, out, session_id, overwrite, template_kind):
    """Turn one recording made elsewhere (TDMS, CSV, HDF5, TIFF, Y16, ROS 2 bag) into a session.

    \b
    Examples:
      acq import --template lab --out mapping.toml
      acq import mapping.toml --out data/sessions
    """
    if template_kind is not None:
        from .importer.templates import template

        text = template(template_kind)
        if out is None:
            click.echo(text, nl=False)
        else:
            Path(out).write_text(text)
            click.echo(str(out))
        return
    if mapping is None or out is None:
        raise UsageError("acq import needs MAPPING and --out (or --template KIND)")
    from .importer import ImportConfig, run_import

    res = run_import(ImportConfig(mapping=mapping, out=out, session_id=session_id, overwrite=overwrite))
    c = res.manifest.counters["samples"]
    err.print(f"imported: {res.recording_s:.2f} s in {res.seconds:.2f} s ({res.recording_s / res.seconds:.0f}x real "
              f"time), force {c.get('force', 0):,} samples, IR {c.get('ir', 0)} frames, robot {c.get('robot', 0)} "
              f"states", highlight=False)
    al = res.manifest.provenance.get("alignment", {}).get("thermal", {})
    if str(al.get("method", "")).startswith("onset"):
        where = "at the robot's tool tip" if al.get("source") == "tool tip" else "whole-frame hot spot"
        err.print(f"IR clock offset estimated from the cut ({where}): {al['offset_s']:+.3f} s +/- "
                  f"{al['uncertainty_s']:.3f} s "
                  "(statistical; where the absolute offset matters, declare a trigger channel, or "
                  "clock = 'shared' with offset_s)",
                  highlight=False)
        if al.get("weak") and al.get("consistent", True):
            err.print(f"warning: the IR clock is uncertain by more than one feature hop ({al['uncertainty_s']:.3f} s): "
                      "the frames' changes say little about the offset (a slow feed, a short cut), so the labels may "
                      "sit a window off the features; declare a trigger channel or the offset", style="yellow",
                      highlight=False)
        if not al.get("consistent", True):
            err.print("warning: the fit broke the physics (the hot spot before the force, or its peak after the cut "
                      "ended), so its uncertainty spans what the physics allows and the offset is not to be "
                      "trusted: declare a trigger channel or the offset", style="yellow", highlight=False)
    click.echo(str(res.path))


@main.command("twin-report")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/twin_grid.png"), show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--profile", type=click.Choice(TWIN_PROFILES), default="realistic", show_default=True,
              help="Twin profile of the trend cuts: lab nuisances on (realistic) or off (ideal).")
def twin_report_cmd(out, seed, profile):
    """Steady F_rms and temperature rise of the twin over the paper's 60-setting grid, with a plot, and
    the trend checks against the literature (plant line cuts; exit 1 if a trend fails).

    \b
    Example:
      acq twin-report --out reports/twin_grid.png --profile realistic
    """
    from .twin_report import trend_report, twin_report

    Path(out).parent.mkdir(parents=True, exist_ok=True)
    with usage_errors():
        twin_report(Path(out), seed=seed)
        rows = trend_report(seed=seed, profile=profile)
    click.echo(str(out))
    if not all(r.passed for r in rows):
        raise click.exceptions.Exit(1)


from .cli_rig import rig_group, twin_daq_server_cmd, twin_serve_cmd  # noqa: E402  (real-rig commands)

main.add_command(rig_group)
main.add_command(twin_daq_server_cmd)
main.add_command(twin_serve_cmd)

from .cli_calibrate import twin_calibrate_cmd  # noqa: E402  (acq twin-calibrate)

main.add_command(twin_calibrate_cmd)

from .cli_push import push_cmd  # noqa: E402  (acq push)

main.add_command(push_cmd)

if __name__ == "__main__":
    main()
