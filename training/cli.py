"""``train`` command line: thin click layer, options -> frozen config -> ``run(config)``.

Exit codes (``schemas.cli``): 0 success, 1 data fault (missing dataset.json, missing columns, no label_ok rows,
mismatched FeatureSpec), 2 usage error (unknown holdout specimen, existing bundle without
``--overwrite``, bad option values, a Minari dataset with another observer or other reward settings).
"""

from __future__ import annotations

from contextlib import contextmanager

import click
from rich.console import Console
from rich.progress import BarColumn, TextColumn

from schemas.cli import LazyProgress, cache_option, suite_group
from schemas.storage import display, staged_input, staged_output

console = Console(stderr=True)


def _log(line: str) -> None:
    console.print(line, highlight=False)


@contextmanager
def _progress(label: str, total: int, fmt):
    """A progress callback for ``run``; the bar appears with the first epoch or step (not for a refused run)."""
    with LazyProgress(TextColumn(label), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TextColumn("{task.fields[info]}"), console=console, total=total, info="") as bar:
        yield lambda ev: bar.update(completed=ev.get("epoch", ev.get("step")), info=fmt(ev))


_DEVICE = click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True,
                       help="Where the networks are fitted: auto picks CUDA when PyTorch sees a GPU. CPU runs are "
                            "bit-reproducible; CUDA runs agree to a tolerance (docs/scale.md).")


@suite_group()
def main():
    """Train the RL-MACRO temperature observer and IQL policy from a features dataset.

    \b
    Example:
      train observer data/datasets/ribs --out models/observer --holdout-specimen rib-03
      train policy data/datasets/ribs --observer models/observer --out models/policy
    """


@main.command()
@click.argument("dataset", type=click.Path())
@click.option("--out", type=click.Path(), default="models/observer", show_default=True,
              help="Bundle folder or URL (with --ablation: parent folder of one bundle per modality).")
@click.option("--holdout-specimen", default=None,
              help="Leave this specimen (or several, comma-separated: one per domain, e.g. a rib and a skull) "
                   "out of training entirely; the upper bound is calibrated on each of them.")
@click.option("--modality", type=click.Choice(["both", "force", "sound"]), default="both", show_default=True)
@click.option("--ablation", is_flag=True, help="Train both, force and sound and print a comparison table.")
@click.option("--epochs", type=click.IntRange(min=1), default=30, show_default=True)
@click.option("--history", type=click.IntRange(min=1), default=40, show_default=True,
              help="History H in windows (40 x 50 ms = 2 s).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--bound-disagreement/--no-bound-disagreement", default=True, show_default=True,
              help="Widen dT_hi where the thermal bound (less its margin) reads hotter than the network "
                   "(docs/runtime.md, \"The observer's upper bound\").")
@_DEVICE
@click.option("--overwrite", is_flag=True, help="Replace an existing bundle.")
@cache_option
def observer(dataset, out, holdout_specimen, modality, ablation, epochs, history, seed, bound_disagreement, device,
             overwrite, cache):
    """Fit the CNN-LSTM observer on DATASET and write a bundle with report.

    DATASET and --out may be URLs (s3://, gs://, abfs://, file://; docs/scale.md, "Object storage").

    \b
    Examples:
      train observer data/datasets/ribs --out models/observer --holdout-specimen rib-03
      train observer data/datasets/ribs --ablation --out models/ablation --epochs 10
      train observer data/datasets/ribs-skulls --out models/observer-cranial --holdout-specimen rib-03,skull-s05
      train observer s3://lab/datasets/ribs --out s3://lab/models/observer
    """
    from training.observer.train import ObserverConfig, run
    from training.report import ablation_table

    modalities = ["both", "force", "sound"] if ablation else [modality]
    results = {}
    with staged_input(dataset, cache, log=_log) as local_ds, staged_output(out, cache, log=_log) as local_out:
        for mod in modalities:
            target = local_out / mod if ablation else local_out
            cfg = ObserverConfig(dataset=str(local_ds), out=str(target), modality=mod,
                                 holdout_specimen=holdout_specimen, epochs=epochs, history=history,
                                 seed=seed, device=device, overwrite=overwrite,
                                 bound_disagreement=bound_disagreement)
            with _progress(f"observer ({mod}) epoch", epochs,
                           lambda e: f"train {e['train_loss']:.4f} val {e['val_loss']:.4f}") as upd:
                results[mod] = run(cfg, progress=upd)
            t = results[mod]["test"]
            shown = f"{display(out)}/{mod}" if ablation else display(out)
            click.echo(f"{mod}: wrote {shown} (test R^2 {t['r2']:.3f}, MAE {t['mae']:.3f} C)" if t
                       else f"{mod}: wrote {shown}")
    if ablation:
        Console().print(ablation_table(results))


@main.command()
@click.argument("dataset", type=click.Path())
@click.option("--observer", "observer_path", type=click.Path(), default="models/observer",
              show_default=True, help="Observer bundle (folder or URL) that supplies dT_hat.")
@click.option("--out", type=click.Path(), default="models/policy", show_default=True,
              help="Bundle folder or URL.")
@click.option("--steps", type=click.IntRange(min=1), default=20000, show_default=True)
@click.option("--clusters", type=click.IntRange(min=2), default=3, show_default=True)
@click.option("--gamma", type=float, default=0.9, show_default=True,
              help="Discount per transition (one decision period): 0.9 looks about 1 s ahead.")
@click.option("--beta", type=float, default=0.3, show_default=True,
              help="Advantage temperature: w = clip(exp(A / beta), 0, w_max); smaller follows Q more sharply.")
@click.option("--expectile", type=float, default=0.7, show_default=True, help="Expectile tau of the value loss.")
@click.option("--decision-period", type=float, default=0.1, show_default=True,
              help="Seconds per transition, the runtime's decision period (a whole number of feature hops).")
@click.option("--w-safe", type=float, default=1.0, show_default=True,
              help="Weight of the force and temperature penalty in the reward (eq. 9).")
@click.option("--diversity-margin", type=float, default=0.3, show_default=True,
              help="Margin m of the depth-diversity loss (eq. 12), in the depth head's [-1, 1] units.")
@click.option("--diversity-weight", type=float, default=1.0, show_default=True,
              help="Weight lambda of the depth-diversity loss; 0 leaves the depths to the advantage-weighted fit.")
@click.option("--diversity", type=click.Choice(["ordered", "symmetric"]), default="ordered", show_default=True,
              help="ordered: a harder regime (higher mean F_rms) cuts at least the margin shallower than a softer "
                   "one; symmetric: eq. 12 as published, which only keeps the depths apart.")
@click.option("--seed", type=int, default=0, show_default=True)
@_DEVICE
@click.option("--overwrite", is_flag=True, help="Replace an existing bundle.")
@cache_option
def policy(dataset, observer_path, out, steps, clusters, gamma, beta, expectile, decision_period, w_safe,
           diversity_margin, diversity_weight, diversity, seed, device, overwrite, cache):
    """Fit the classifier-guided dual-head IQL policy on DATASET and write a bundle with report.

    DATASET is a features dataset, or a Minari dataset of its transitions (features export --format
    minari): its folder, or its id in the local Minari root ($MINARI_DATASETS_PATH, else
    ~/.minari/datasets). A Minari dataset already holds the observer's dT_hat and eq. 9's rewards: --observer
    must be the bundle it was exported with, --w-safe and --decision-period its settings.
    DATASET, --observer and --out may also be URLs (docs/scale.md, "Object storage").

    \b
    Examples:
      train policy data/datasets/ribs --observer models/observer --out models/policy --steps 6000
      train policy s3://lab/datasets/ribs --observer s3://lab/models/observer --out s3://lab/models/policy
      train policy data/minari/rlmacro/ribline/ribs-v0 --observer models/observer --out models/policy-minari
      MINARI_DATASETS_PATH=data/minari train policy rlmacro/ribline/ribs-v0 --out models/policy-minari
    """
    from training.policy.train import PolicyConfig, run

    with staged_input(dataset, cache, log=_log) as local_ds, staged_input(observer_path, cache, log=_log) as obs, \
            staged_output(out, cache, log=_log) as local_out:
        cfg = PolicyConfig(dataset=str(local_ds), observer=str(obs), out=str(local_out), steps=steps,
                           clusters=clusters, gamma=gamma, beta=beta, expectile_tau=expectile,
                           decision_period_s=decision_period, w_safe=w_safe, margin=diversity_margin,
                           lambda_ap=diversity_weight, diversity=diversity, seed=seed, device=device,
                           overwrite=overwrite)
        with _progress("IQL update", steps,
                       lambda e: f"V {e['value_loss']:.4f} Q {e['critic_loss']:.4f} pi {e['actor_loss']:.4f}") as upd:
            m = run(cfg, progress=upd)
    c = m["constant_action"]
    click.echo(f"wrote {display(out)}: q_improvement_fraction {m['q_improvement_fraction']:.3f}; constant baseline "
               f"v_f {c['v_f']:.2f} mm/s, n {c['n']:.0f} rpm, a_p {c['a_p']:.2f} mm; depth per regime "
               + ", ".join(f"{d:.2f}" for d in m["depth_per_cluster_mm"]) + " mm")


if __name__ == "__main__":
    main()
