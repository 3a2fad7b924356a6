"""``runtime`` command line: thin click layer, options -> frozen config -> ``run(config)``.

Exit codes (``schemas.cli``): 0 ok, 1 failure (bundle refused or unreadable, trial data, a trial that
did not complete or ended in a fault), 2 usage (bad options).
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path

import click

from acq.live import live_options, live_view, parse_live
from acq.realtime import realtime_priority, rt_priority_option
from schemas.cli import (
    cache_option,
    error_message,
    executor_config,
    executor_options,
    suite_group,
    usage_errors,
)
from schemas.errors import DataError, UsageError
from training.observer.groove_heat import COOL_TAU_S as GROOVE_COOL_TAU_S
from training.observer.groove_heat import GrooveHeatConfig

from .config import TWIN_PROFILES, ServoConfig, TrialConfig
from .safety_filter import FilterConfig


def groove_options(f):
    """``--groove-heat/--no-groove-heat`` and ``--groove-cool-tau`` (``runtime run`` and ``runtime eval``)."""
    f = click.option("--groove-cool-tau", type=click.FloatRange(min=0, min_open=True), default=GROOVE_COOL_TAU_S,
                     show_default=True, help="With --groove-heat: the irrigated groove's cooling time [s], for a "
                                             "lab that measured its own.")(f)
    return click.option("--groove-heat/--no-groove-heat", default=True, show_default=True,
                        help="The thermal bound adds the heat earlier laps left where the tool cuts (a skull "
                             "spiral's revisits; training.observer.groove_heat); --no-groove-heat: the bound of "
                             "time alone.")(f)


@suite_group()
def main():
    """Closed-loop trials on a rig (paper sec. IV-C, Algorithm 2) and their paired comparison.

    \b
    Example:
      runtime run --specimen rib-02 --policy models/policy --observer models/observer --trials 3
      runtime compare data/trials
      runtime eval --population 8 --kind rib --prefix P --policy models/policy --observer models/observer \\
          --out data/eval-P
    """


@main.command()
@click.option("--rig", default="twin", show_default=True,
              help="'twin', or a rig file whose devices are real backends (runs on the wall clock).")
@click.option("--registration", type=click.Path(path_type=Path), default=None,
              help="Specimen registration file (geometry in the robot frame); needed with a rig file.")
@click.option("--specimen", default="rib-02", show_default=True)
@click.option("--policy", "policy_path", type=click.Path(path_type=Path), default=Path("models/policy"), show_default=True)
@click.option("--observer", "observer_path", type=click.Path(path_type=Path), default=Path("models/observer"),
              show_default=True)
@click.option("--trials", type=click.IntRange(min=1), default=3, show_default=True, help="Repeats per policy.")
@click.option("--out", type=click.Path(path_type=Path), default=Path("data/trials"), show_default=True)
@click.option("--constant", is_flag=True,
              help="Run the policy bundle's constant baseline (its temporal mean action) instead of the policy.")
@click.option("--constant-from", type=click.Path(path_type=Path), default=None,
              help="With --constant: hold the temporal mean action of the learned trials of this specimen in "
                   "this folder instead (the paper's baseline: the policy's own mean operating point).")
@click.option("--protocol", type=click.Choice(["line", "spiral"]), default="line", show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--servo-hz", type=float, default=100.0, show_default=True)
@click.option("--decision-hz", type=float, default=10.0, show_default=True,
              help="Decision rate; must be the one the policy was trained for (train policy --decision-period).")
@click.option("--max-duration", type=float, default=None, help="Time limit per trial [s].")
@click.option("--realtime", is_flag=True, help="Run on the wall clock instead of the virtual clock.")
@click.option("--overwrite", is_flag=True, help="Replace existing trial folders.")
@click.option("--twin-profile", type=click.Choice(TWIN_PROFILES), default="realistic", show_default=True,
              help="The twin's nuisances: 'realistic' (burr wear, irrigation, drift, noise), 'ideal', or 'realistic-lap-heat' (realistic, and the bone keeps an earlier pass's heat).")
@click.option("--tool-wear", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Twin: volume [mm^3] the burr removed before each trial (0: a new burr).")
@click.option("--filter/--no-filter", "safety_filter", default=True, show_default=True,
              help="The safety filter between the learned policy and the robot (runtime.safety_filter).")
@click.option("--specimen-file", type=click.Path(path_type=Path), default=None,
              help="Twin: a specimen file's constants (e.g. from acq twin-calibrate); it must name --specimen.")
@rt_priority_option
@groove_options
@live_options
def run(rig, registration, specimen, policy_path, observer_path, trials, out, constant, constant_from, protocol, seed,
        servo_hz, decision_hz, max_duration, realtime, overwrite, twin_profile, tool_wear, safety_filter,
        specimen_file, rt_priority, groove_heat, groove_cool_tau, live, live_allow_remote):
    """Run closed-loop trials; each is a session folder with summary.json. Repeat k cuts transect k of the
    specimen (another line across the rib, another flap position on the skull).

    \b
    Examples:
      runtime run --rig twin --specimen rib-02 --policy models/policy --observer models/observer \\
          --trials 3 --out data/trials
      runtime run --specimen rib-02 --policy models/policy --observer models/observer --trials 3 \\
          --out data/trials --constant
      runtime run --specimen rib-02 --trials 3 --constant --constant-from data/trials --out data/trials-paper
      runtime run --specimen skull-a --protocol spiral --trials 1 --out data/trials
      runtime run --rig data/rigs/paper.toml --registration rib-07.toml --specimen rib-07 --trials 1
      runtime run --specimen rib-02 --trials 1 --realtime --live 8765   # watch it in Foxglove (docs/live.md)
      sudo runtime run --specimen rib-02 --trials 1 --realtime --live 8765 --rt-priority 20   # the loop first
    """
    from . import trial

    with usage_errors():
        cfg = TrialConfig(policy=policy_path, observer=observer_path, out=out, specimen=specimen, rig=rig,
                          trials=trials, constant=constant, protocol=protocol, seed=seed, decision_hz=decision_hz,
                          servo=ServoConfig(rate_hz=servo_hz), max_duration_s=max_duration, realtime=realtime,
                          overwrite=overwrite, registration=registration, constant_from=constant_from,
                          twin_profile=twin_profile, tool_wear_mm3=tool_wear, specimen_file=specimen_file,
                          filter=FilterConfig(enabled=safety_filter),
                          groove_heat=GrooveHeatConfig(enabled=groove_heat, cool_tau_s=groove_cool_tau))
    for p, name in ((policy_path, "--policy"), (observer_path, "--observer")):
        if not Path(p).is_dir():
            raise UsageError(f"{name} {p} is not a bundle folder")
    address = parse_live(live, live_allow_remote) if live is not None else None
    with realtime_priority(rt_priority), live_view(address) as view:  # the view's publisher inherits the policy
        failed = trial_failures(trial.run(cfg, progress=_show_trial, live=view))
    for line in failed:
        click.echo(line, err=True)
    if failed:
        raise click.exceptions.Exit(1)


def _show_trial(s: dict) -> None:
    max_dT = s["max_dT"] if s["max_dT"] is None else round(s["max_dT"], 1)
    click.echo(f"{s['session']}: {'completed' if s['completed'] else s['end_reason']}, "
               f"max F {s['max_force']:.1f} N, max dT {max_dT} C, "
               f"return {s['return']:.1f}, {s['duration_s']:.1f} s, {len(s['interventions'])} interventions")


def trial_failures(summaries: list[dict]) -> list[str]:
    """One line ``trial <session>: <fault or status>`` per trial whose session is not complete or that
    ended in a fault (a summary without ``session_status`` / ``fault`` counts as complete, no fault).

    >>> trial_failures([{"session": "a"}, {"session": "b", "session_status": "incomplete", "fault": None},
    ...                 {"session": "c", "session_status": "complete", "fault": "retract: force_limit"}])
    ['trial b: incomplete', 'trial c: retract: force_limit']
    """
    lines = []
    for s in summaries:
        status, fault = s.get("session_status", "complete"), s.get("fault")
        if status != "complete" or fault is not None:
            lines.append(f"trial {s.get('session', '?')}: {fault if fault is not None else status}")
    return lines


@main.command()
@click.argument("trials_dir", type=click.Path(path_type=Path))
@click.option("--constant-dir", type=click.Path(path_type=Path), default=None,
              help="Take the constant trials from this folder (e.g. a --constant-from run) and the learned ones "
                   "from TRIALS_DIR; figures go here.")
@click.option("--protocol", type=click.Choice(["line", "spiral"]), default=None,
              help="Only pairs of this protocol (default: all; the statistics then pool ribs and skulls).")
@click.option("--json", "as_json", is_flag=True, help="Print the pair and per-specimen tests as JSON (pairs, per_specimen, warning).")
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write PNG figures into TRIALS_DIR.")
def compare(trials_dir, constant_dir, protocol, as_json, figures):
    """Pair learned and constant trials in TRIALS_DIR and print paired tests.

    Pairs share specimen, protocol and repeat. The pair table's unit is the trial pair; when a specimen
    contributes several pairs (repeats, not independent) a warning names the counts and a second table
    tests the per-specimen means (each specimen's pairs averaged first; t and Wilcoxon over specimens).
    --json prints {"pairs": {unit, n, metrics}, "per_specimen": {unit, n, metrics}, "warning"}.

    \b
    Examples:
      runtime compare data/trials --json
      runtime compare data/trials --constant-dir data/trials-paper   # learned here, constant there
      runtime compare data/trials --protocol line                     # the ribs only
    """
    from .compare import compare_result, load_summaries, pair_trials

    try:
        summaries = load_summaries(trials_dir)
        if constant_dir is not None:
            summaries = [s for s in summaries if s["policy"] == "learned"] + [
                s for s in load_summaries(constant_dir) if s["policy"] == "constant"]
        pairs = pair_trials(summaries)
        if protocol is not None:
            pairs = [p for p in pairs if p[0]["protocol"] == protocol]
    except (FileNotFoundError, json.JSONDecodeError, KeyError) as exc:
        raise DataError(f"cannot read trials: {exc}") from None
    if not pairs:
        where = f"{trials_dir}" + (f" (protocol {protocol})" if protocol else "")
        raise DataError(f"no learned/constant pairs under {where}")
    res = compare_result(pairs)
    if as_json:
        click.echo(json.dumps(res, indent=2))
    else:
        _show_compare(res)
        kinds = sorted({lp["protocol"] for lp, _ in pairs})
        if len(kinds) > 1:
            click.echo(f"note: these statistics pool {' and '.join(kinds)} pairs; --protocol keeps one")
        sources = sorted({c.get("constant_source", "bundle") for _, c in pairs})
        click.echo("constant: " + "; ".join("the policy bundle's" if s == "bundle" else s for s in sources))
    if figures:
        from .figures import write_figures

        fig_dir = write_figures(pairs, Path(constant_dir or trials_dir) / "figures")
        if not as_json:
            click.echo(f"figures in {fig_dir}")


@main.command("eval")
@click.option("--specimens", default=None, help="Comma-separated twin specimen ids (one kind), e.g. rib-a,rib-b.")
@click.option("--population", type=click.IntRange(min=1), default=None,
              help="Derive N specimen ids <kind>-<prefix>000, ... (a population nobody trained on).")
@click.option("--kind", type=click.Choice(["rib", "skull"]), default=None,
              help="Specimen kind (rib: line cuts, skull: spirals); with --population, default rib.")
@click.option("--prefix", default=None, help="With --population: the ids' prefix (one folder-name part).")
@click.option("--policy", "policy_path", type=click.Path(), required=True, help="Policy bundle folder or URL.")
@click.option("--observer", "observer_path", type=click.Path(), required=True, help="Observer bundle folder or URL.")
@click.option("--out", type=click.Path(), required=True, help="Evaluation folder or URL.")
@click.option("--baseline", default="paper", show_default=True,
              help="Comma-separated: paper (each specimen's learned trial's temporal mean action), bundle (the "
                   "bundle's constant), unfiltered (the learned policy without the safety filter); both = "
                   "bundle,paper.")
@click.option("--filter/--no-filter", "safety_filter", default=True, show_default=True,
              help="The safety filter between the learned policy and the robot (runtime.safety_filter).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes running specimens in parallel (the results do not depend on it).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Every trial's seed and the bootstrap's.")
@click.option("--twin-profile", type=click.Choice(TWIN_PROFILES), default="realistic", show_default=True)
@click.option("--max-duration", type=float, default=None, help="Time limit per trial [s].")
@click.option("--overwrite", is_flag=True, help="Run every trial again (finished trials are reused otherwise).")
@rt_priority_option
@groove_options
@executor_options
@live_options
@cache_option
def eval_(specimens, population, kind, prefix, policy_path, observer_path, out, baseline, safety_filter, workers,
          seed, twin_profile, max_duration, overwrite, rt_priority, groove_heat, groove_cool_tau, executor, ray_address,
          retries, live, live_allow_remote, cache):
    """Evaluate the learned policy against constant baselines over specimens (the unit of replication).

    One trial per specimen and policy; paired statistics over specimens (bootstrap 95 % CI of the mean
    difference, paired t, Wilcoxon signed-rank, wins, d_z) in OUT/eval.json, OUT/eval.md and
    OUT/figures. Finished trials in OUT are reused. Layout and definitions: docs/runtime.md.

    \b
    Examples:
      runtime eval --population 8 --kind rib --prefix P --policy models/policy --observer models/observer \\
          --out data/eval-P --workers 2
      runtime eval --specimens rib-04,rib-05,rib-06 --policy models/policy --observer models/observer \\
          --out data/eval --baseline both
      runtime eval --population 4 --kind skull --prefix S --policy models/policy --observer models/observer \\
          --out data/eval-skull
      runtime eval --population 8 --kind rib --prefix P --policy s3://lab/models/policy \\
          --observer s3://lab/models/observer --out s3://lab/eval-P
      runtime eval --population 64 --kind rib --prefix P --policy /shared/models/policy \\
          --observer /shared/models/observer --out /shared/eval-P --executor ray --ray-address head:6379 --workers 32
    """
    from schemas.executor import executor_session

    from . import evaluate

    ids = _eval_specimens(specimens, population, kind, prefix)
    with usage_errors():
        cfg = evaluate.EvalConfig(
            policy=policy_path, observer=observer_path, out=out, specimens=tuple(ids),
            kind=kind or ids[0].split("-", 1)[0], baselines=_baselines(baseline), safety_filter=safety_filter,
            workers=workers, seed=seed, twin_profile=twin_profile, max_duration_s=max_duration, overwrite=overwrite,
            prefix=prefix, groove_heat=groove_heat, groove_cool_tau_s=groove_cool_tau)
    ex = executor_config(executor, workers, ray_address, retries)
    address = parse_live(live, live_allow_remote) if live is not None else None
    if rt_priority is not None and address is None and not (ex.kind == "local" and ex.workers == 1):
        raise UsageError(f"--rt-priority {rt_priority}: the trials must run in this process, not in worker "
                         "processes that would inherit it (use --workers 1, or --live)")
    from schemas.storage import display

    with _staged_eval(cfg, cache) as cfg:  # URLs: local copies in the cache; the output uploaded at the end
        for p, given, name in ((cfg.policy, policy_path, "--policy"), (cfg.observer, observer_path, "--observer")):
            if not Path(p).is_dir():
                raise UsageError(f"{name} {display(given)} is not a bundle folder")
        with executor_session(ex), realtime_priority(rt_priority), live_view(address) as view:
            # with a view, every trial runs in this process; the view's publisher inherits the policy
            result = evaluate.run(cfg, progress=_show_eval_trial, live=view, executor=ex,
                                  on_tasks=lambda c: click.echo(c.describe(), err=True))
    failed = [f"trial {f['policy']}/{f['session']}: {f['fault'] if f['fault'] is not None else f['session_status']}"
              for f in result["failed"]] + [f"trial {e['policy']}/{e['session']}: {e['error']}" for e in result["errors"]]
    for line in failed:
        click.echo(line, err=True)
    click.echo(f"evaluation of {result['n']} specimens in {display(out)} (eval.json, eval.md, figures/)")
    if failed:
        raise click.exceptions.Exit(1)


@contextmanager
def _staged_eval(cfg, cache):
    """``cfg`` with its bundles and output folder as local folders (``schemas.storage``)."""
    from dataclasses import replace

    from schemas.storage import staged_input, staged_output

    def log(line: str) -> None:
        click.echo(line, err=True)

    with staged_input(cfg.policy, cache, log=log) as pol, staged_input(cfg.observer, cache, log=log) as obs, \
            staged_output(cfg.out, cache, log=log) as out:
        yield replace(cfg, policy=Path(pol), observer=Path(obs), out=Path(out))


def _baselines(text: str) -> tuple[str, ...]:
    """``--baseline`` as a tuple: comma-separated names, ``both`` meaning paper and bundle."""
    from .evaluate import BASELINES

    names = [b.strip() for b in text.split(",") if b.strip()]
    out = tuple(x for b in names for x in (("bundle", "paper") if b == "both" else (b,)))
    bad = [b for b in out if b not in BASELINES]
    if bad or not out:
        raise UsageError(f"--baseline {text!r}: each must be one of {', '.join(BASELINES)} or both")
    return out


def _eval_specimens(specimens, population, kind, prefix) -> list[str]:
    """The specimen ids of ``runtime eval``: exactly one of --specimens and --population."""
    from .evaluate import population_ids

    if (specimens is None) == (population is None):
        raise UsageError("give exactly one of --specimens and --population")
    if population is not None:
        if prefix is None:
            raise UsageError("--population needs --prefix (the ids are <kind>-<prefix>000, ...)")
        with usage_errors():
            return population_ids(population, kind or "rib", prefix)
    if prefix is not None:
        raise UsageError("--prefix goes with --population, not --specimens")
    ids = [s.strip() for s in specimens.split(",") if s.strip()]
    if not ids:
        raise UsageError("--specimens names no specimen")
    return ids


def _show_eval_trial(rec: dict) -> None:
    where = f"{rec['policy']}/{rec['session']}"
    if "error" in rec:
        click.echo(f"{where}: did not run: {rec['error']}")
        return
    s = rec["summary"]
    max_dT = "-" if s.get("max_dT") is None else f"{s['max_dT']:.1f}"
    state = "completed" if s.get("completed") else s.get("end_reason")
    click.echo(f"{where}: {'reused, ' if rec['reused'] else ''}{state}, max F {s['max_force']:.1f} N, "
               f"max dT {max_dT} C, return {s['return']:.1f}, {s['duration_s']:.1f} s")


def _show_compare(res: dict) -> None:
    from .compare import format_specimen_table, format_table

    pairs, spec = res["pairs"], res["per_specimen"]
    if res["warning"] is None:
        click.echo(f"unit: specimen ({pairs['n']} pairs, one per specimen)")
        click.echo(format_specimen_table(spec["metrics"]))
        return
    click.echo(f"unit: trial pair ({pairs['n']} pairs from {spec['n']} specimens)")
    click.echo(format_table(pairs["metrics"]))
    click.echo(f"warning: {res['warning']}", err=True)
    click.echo(f"unit: specimen (per-specimen means, n = {spec['n']})")
    click.echo(format_specimen_table(spec["metrics"]))


@main.command()
@click.argument("specimen", required=False)
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Write the twin specimen's registration here.")
@click.option("--check", "check_path", type=click.Path(path_type=Path), default=None,
              help="Validate a registration file and print what the planner will use.")
@click.option("--overwrite", is_flag=True, help="Replace an existing --out file.")
@click.option("--transect", type=click.IntRange(min=0), default=0, show_default=True,
              help="Which transect of the twin specimen (a trial's repeat k cuts transect k).")
def register(specimen, out, check_path, overwrite, transect):
    """Write a twin specimen's registration file, or check a lab's registration file.

    A registration is the specimen's geometry in the robot base frame (rib width, or the skull's outer
    and inner contours); `runtime run --rig FILE` needs one (format: docs/runtime.md).

    \b
    Examples:
      runtime register rib-04 --out rib-04.registration.toml
      runtime register --check rib-04.registration.toml
    """
    from .registration import RegistrationError, SpecimenRegistration, load_registration

    if (check_path is None) == (specimen is None):
        raise UsageError("give either SPECIMEN (with --out) or --check FILE")
    if check_path is not None:
        try:
            reg = load_registration(check_path)
        except RegistrationError as exc:
            raise UsageError(str(exc)) from None
        shape = (f"width {reg.width_mm:g} mm" if reg.kind == "rib" else
                 f"{reg.contour_samples.shape[1]} contour samples, clearance up to {reg.max_clearance_mm():.2f} mm")
        click.echo(f"{check_path}: ok: {reg.kind} {reg.specimen}, origin {list(reg.origin_mm)} mm, {shape}, "
                   f"nominal path {reg.nominal_path_mm():.0f} mm")
        return
    if out is None:
        raise UsageError("--out FILE is needed to write a registration")
    from acq.devices.twin import TwinRig
    from acq.rig import TwinOptions

    try:
        with usage_errors():
            rig = TwinRig(specimen, protocol="closed_loop", options=TwinOptions(transect=transect))
            reg = SpecimenRegistration.from_twin(rig.plant, specimen)
            reg.save(out, overwrite=overwrite)
    except FileExistsError:
        raise UsageError(f"{out} exists (use --overwrite to replace it)") from None
    except OSError as exc:
        raise DataError(f"cannot write {out}: {error_message(exc)}") from None
    click.echo(f"wrote {out} ({reg.kind} {specimen})")


if __name__ == "__main__":
    sys.exit(main())
