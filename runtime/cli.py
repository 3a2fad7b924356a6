"""``runtime`` command line: thin click layer, options -> frozen config -> ``run(config)``.

Exit codes: 0 ok, 1 data fault (bundle refused or unreadable, trial data), 2 usage (bad options).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from .config import ServoConfig, TrialConfig


class _Fail(click.ClickException):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.exit_code = code

    def show(self, file=None):
        click.echo(f"error: {self.message}", err=True)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main():
    """Closed-loop trials on a rig (paper sec. IV-C, Algorithm 2) and their paired comparison."""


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
def run(rig, registration, specimen, policy_path, observer_path, trials, out, constant, constant_from, protocol, seed,
        servo_hz, decision_hz, max_duration, realtime, overwrite):
    """Run closed-loop trials; each is a session folder with summary.json.

    \b
    Examples:
      runtime run --rig twin --specimen rib-02 --policy models/policy --observer models/observer \\
          --trials 3 --out data/trials
      runtime run --specimen rib-02 --policy models/policy --observer models/observer --trials 3 \\
          --out data/trials --constant
      runtime run --specimen rib-02 --trials 3 --constant --constant-from data/trials --out data/trials-paper
      runtime run --specimen skull-a --protocol spiral --trials 1 --out data/trials
      runtime run --rig data/rigs/paper.toml --registration rib-07.toml --specimen rib-07 --trials 1
    """
    from .trial import RuntimeDataError, RuntimeUsageError
    from .trial import run as run_trials

    try:
        cfg = TrialConfig(policy=policy_path, observer=observer_path, out=out, specimen=specimen, rig=rig,
                          trials=trials, constant=constant, protocol=protocol, seed=seed, decision_hz=decision_hz,
                          servo=ServoConfig(rate_hz=servo_hz), max_duration_s=max_duration, realtime=realtime,
                          overwrite=overwrite, registration=registration, constant_from=constant_from)
    except ValueError as exc:
        raise _Fail(str(exc), 2) from None
    for p, name in ((policy_path, "--policy"), (observer_path, "--observer")):
        if not Path(p).is_dir():
            raise _Fail(f"{name} {p} is not a bundle folder", 2)

    def show(s):
        click.echo(f"{s['session']}: {'completed' if s['completed'] else s['end_reason']}, "
                   f"max F {s['max_force']:.1f} N, max dT {s['max_dT'] if s['max_dT'] is None else round(s['max_dT'], 1)} C, "
                   f"return {s['return']:.1f}, {s['duration_s']:.1f} s, {len(s['interventions'])} interventions")

    try:
        run_trials(cfg, progress=show)
    except RuntimeUsageError as exc:
        raise _Fail(str(exc), 2) from None
    except (RuntimeDataError, OSError) as exc:
        raise _Fail(str(exc), 1) from None


@main.command()
@click.argument("trials_dir", type=click.Path(path_type=Path))
@click.option("--constant-dir", type=click.Path(path_type=Path), default=None,
              help="Take the constant trials from this folder (e.g. a --constant-from run) and the learned ones "
                   "from TRIALS_DIR; figures go here.")
@click.option("--protocol", type=click.Choice(["line", "spiral"]), default=None,
              help="Only pairs of this protocol (default: all; the statistics then pool ribs and skulls).")
@click.option("--json", "as_json", is_flag=True, help="Print {metric: {learned, constant, p, n}} as JSON.")
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write PNG figures into TRIALS_DIR.")
def compare(trials_dir, constant_dir, protocol, as_json, figures):
    """Pair learned and constant trials in TRIALS_DIR and print paired t-tests.

    \b
    Examples:
      runtime compare data/trials --json
      runtime compare data/trials --constant-dir data/trials-paper   # learned here, constant there
      runtime compare data/trials --protocol line                     # the ribs only
    """
    from .compare import format_table, load_summaries, pair_trials, paired_stats

    try:
        summaries = load_summaries(trials_dir)
        if constant_dir is not None:
            summaries = [s for s in summaries if s["policy"] == "learned"] + [
                s for s in load_summaries(constant_dir) if s["policy"] == "constant"]
        pairs = pair_trials(summaries)
        if protocol is not None:
            pairs = [p for p in pairs if p[0]["protocol"] == protocol]
    except (FileNotFoundError, json.JSONDecodeError, KeyError) as exc:
        raise _Fail(f"cannot read trials: {exc}", 1) from None
    if not pairs:
        where = f"{trials_dir}" + (f" (protocol {protocol})" if protocol else "")
        raise _Fail(f"no learned/constant pairs under {where}", 1)
    res = paired_stats(pairs)
    click.echo(json.dumps(res, indent=2) if as_json else format_table(res))
    if not as_json:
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


@main.command()
@click.argument("specimen", required=False)
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Write the twin specimen's registration here.")
@click.option("--check", "check_path", type=click.Path(path_type=Path), default=None,
              help="Validate a registration file and print what the planner will use.")
@click.option("--overwrite", is_flag=True, help="Replace an existing --out file.")
def register(specimen, out, check_path, overwrite):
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
        raise _Fail("give either SPECIMEN (with --out) or --check FILE", 2)
    if check_path is not None:
        try:
            reg = load_registration(check_path)
        except RegistrationError as exc:
            raise _Fail(str(exc), 2) from None
        shape = (f"width {reg.width_mm:g} mm" if reg.kind == "rib" else
                 f"{reg.contour_samples.shape[1]} contour samples, clearance up to {reg.max_clearance_mm():.2f} mm")
        click.echo(f"{check_path}: ok: {reg.kind} {reg.specimen}, origin {list(reg.origin_mm)} mm, {shape}, "
                   f"nominal path {reg.nominal_path_mm():.0f} mm")
        return
    if out is None:
        raise _Fail("--out FILE is needed to write a registration", 2)
    from acq.devices.twin import TwinRig

    try:
        reg = SpecimenRegistration.from_twin(TwinRig(specimen, protocol="closed_loop").plant, specimen)
        reg.save(out, overwrite=overwrite)
    except ValueError as exc:
        raise _Fail(str(exc), 2) from None
    except FileExistsError:
        raise _Fail(f"{out} exists (use --overwrite to replace it)", 2) from None
    except OSError as exc:
        raise _Fail(f"cannot write {out}: {exc}", 1) from None
    click.echo(f"wrote {out} ({reg.kind} {specimen})")


if __name__ == "__main__":
    sys.exit(main())
