"""Cranial data for the observer: the rib-trained observer against one that also saw a few skulls, on
skulls neither saw (prints; not a test).

The paper trains on ribs only and calls the rib -> skull step a zero-shot transfer, with "expanding
cranial-domain offline datasets" its future work (sec. VI). On the twin the rib-trained observer reads
6-9 C low on skulls and its own upper bound dT_hi covers the truth on 78-94 % of the cutting decisions.
This script measures the remedy a lab has: record a few skull flaps with the camera running (on a skull
about 10 % of the frames are unoccluded and give labels), add them to the dataset, retrain, and calibrate
dT_hi on one held-out specimen per domain (``train observer --holdout-specimen RIB,SKULL``: each its own
conformal quantile, the larger kept).

Steps, each the command a lab would run (all with the bundles of ``macro demo --out DEMO``):

1. ``runtime eval --population T --kind skull --prefix P --baseline unfiltered,paper``: T
   training skulls, each cut by the learned policy with and without the safety filter and by the
   paper's constant;
2. ``features build`` of the unfiltered and the constant flaps (the hotter two, so the labels reach both
   sides of the 30 C limit; the filtered flap has the same session name as the unfiltered one) into a
   copy of the demo's rib dataset;
3. ``train observer`` on it, holding out the demo's rib and the last training skull;
4. ``runtime run`` of the learned policy behind the filter on E skulls of another prefix, once with each
   observer (the same policy bundle: only the observer differs).

The table gives, per observer over the E evaluation skulls (the unit): dT_hi's coverage of the true rise
and its mean width, the observer's MAE, the cue coverage, max true dT, time over 30 C and 27 N, feed
holds and cut time; the cranial observer's values against the rib one's as ratios, with the paired
Wilcoxon p over skulls. About 25 minutes on 2 cores for T = 6, E = 10.

Finished flaps and a trained bundle in --work are reused: delete it to measure anew.

    python bench/cranial_observer.py --demo data/demo --work /tmp/cranial [--train-skulls 6]
        [--eval-skulls 10] [--train-prefix cranialtrain] [--eval-prefix cranialeval] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flaps import flap_table, learned_flaps, sh  # noqa: E402


def stage(name: str, t0: float) -> None:
    print(f"{time.perf_counter() - t0:7.0f} s  {name}", flush=True)


def train_cranial_observer(demo: Path, work: Path, n_train: int, prefix: str, workers: int, t0: float) -> Path:
    """Steps 1-3: the training flaps, the combined dataset and the cranial observer bundle."""
    flaps, dataset, bundle = work / "train-flaps", work / "dataset", work / "observer-cranial"
    if bundle.is_dir():
        stage(f"reusing {bundle}", t0)
        return bundle
    sh("runtime", "eval", "--population", str(n_train), "--kind", "skull", "--prefix", prefix,
       "--policy", str(demo / "models/policy"), "--observer", str(demo / "models/observer"), "--out", str(flaps),
       "--baseline", "unfiltered,paper", "--workers", str(workers))
    stage(f"{3 * n_train} training flaps on {n_train} skulls ({2 * n_train} go into the dataset)", t0)
    if not dataset.is_dir():
        shutil.copytree(demo / "dataset", dataset.with_name("dataset.part"), dirs_exist_ok=True)
        dataset.with_name("dataset.part").rename(dataset)
    for sub in ("unfiltered", "paper"):
        sh("features", "build", str(flaps / sub), "--out", str(dataset), "--workers", str(workers))
    stage("features of the flaps added to the rib dataset", t0)
    rib_holdout = json.loads((demo / "models/observer/config.json").read_text())["holdout_specimen"]
    skull_holdout = f"skull-{prefix}{n_train - 1:03d}"
    sh("train", "observer", str(dataset), "--out", str(bundle), "--holdout-specimen", f"{rib_holdout},{skull_holdout}")
    stage(f"cranial observer trained (held out: {rib_holdout}, {skull_holdout})", t0)
    return bundle


def evaluate(demo: Path, observer: Path, out: Path, specimens: list[str], workers: int) -> list[dict]:
    """Step 4: one learned flap behind the filter per skull; the summaries in specimen order."""
    return learned_flaps(demo / "models/policy", observer, out, specimens, workers)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demo", type=Path, default=Path("data/demo"), help="macro demo's output folder")
    ap.add_argument("--work", type=Path, required=True, help="folder for the flaps, dataset and bundle")
    ap.add_argument("--train-skulls", type=int, default=6)
    ap.add_argument("--eval-skulls", type=int, default=10)
    ap.add_argument("--train-prefix", default="cranialtrain", help="id prefix of the training skulls")
    ap.add_argument("--eval-prefix", default="cranialeval", help="id prefix of the evaluation skulls")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    if a.eval_prefix == a.train_prefix:
        sys.exit(f"--eval-prefix must differ from --train-prefix ({a.train_prefix!r})")
    for need in ("models/policy", "models/observer", "dataset"):
        if not (a.demo / need).is_dir():
            sys.exit(f"{a.demo / need} is missing: run `macro demo --out {a.demo}` first")
    t0 = time.perf_counter()
    a.work.mkdir(parents=True, exist_ok=True)
    cranial_obs = train_cranial_observer(a.demo, a.work, a.train_skulls, a.train_prefix, a.workers, t0)
    specimens = [f"skull-{a.eval_prefix}{i:03d}" for i in range(a.eval_skulls)]
    rib = evaluate(a.demo, a.demo / "models/observer", a.work / "eval-rib-observer", specimens, a.workers)
    stage(f"{len(specimens)} evaluation flaps with the rib-trained observer", t0)
    cranial = evaluate(a.demo, cranial_obs, a.work / "eval-cranial-observer", specimens, a.workers)
    stage(f"{len(specimens)} evaluation flaps with the cranial observer", t0)
    metrics = json.loads((cranial_obs / "metrics.json").read_text())["upper_bound"]
    print(f"\ncranial observer's bound: q = {metrics['q_c']:.2f} C calibrated on the {metrics['calibration']}")
    for spec, m in metrics.get("holdout_specimens", {}).items():
        print(f"  {spec}: coverage {m['coverage']:.3f}, mean width {m['width_mean_c']:.1f} C, n {m['n']}")
    print(f"\n{len(specimens)} skulls {specimens[0]}..{specimens[-1]}, learned policy behind the safety filter, "
          f"realistic twin, seed 0; completed {sum(s['completed'] for s in rib)}/{len(rib)} (rib observer), "
          f"{sum(s['completed'] for s in cranial)}/{len(cranial)} (cranial); dura breaches "
          f"{sum(bool(s['dura_breach']) for s in rib)} / {sum(bool(s['dura_breach']) for s in cranial)}\n")
    print("\n".join(flap_table(rib, cranial, "rib-trained observer", "+ cranial data")))


if __name__ == "__main__":
    main()
