"""dT_hi with the thermal bound as its second branch, on skulls and ribs (prints; not a test).

``train observer`` calibrates dT_hi = max(dT_hat + q w(OOD), bound - margin + q) by default
(``training.observer.uncertainty``, "the physics model as a second branch"); ``--no-bound-disagreement``
gives the network's branch alone, dT_hi = dT_hat + q w(OOD). The bench trains both bundles on the dataset of a
``macro demo --out DEMO`` run (same seed, so the same network: checked), then, with the demo's policy
behind the safety filter on the realistic twin (seed 0, one trial per specimen, the specimen the unit):

1. the skulls a-f and ``--unseen`` skulls skull-unseen2026000.. with each observer;
2. the same skulls with the physics branch and no filter (the cut-time reference of issue 14);
3. ``--ribs`` unseen ribs (rib-unseen2026000..) with each observer: what the wider bound costs on ribs.

About 1 minute per flap per worker on this machine's cores. Finished trials in --work are reused.

    python bench/physics_bound.py --demo data/demo --work /tmp/physics [--unseen 10] [--ribs 6] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flaps import ROWS, flap_table, learned_flaps, sh  # noqa: E402

RIB_ROWS = tuple(r for r in ROWS if r[0] in ("dT_hi_coverage", "dT_hi_width_c", "max_dT", "time_over_dT_s",
                                              "time_over_force_s", "feed_holds", "duration_s"))


def observers(demo: Path, work: Path, holdout: str) -> dict[str, Path]:
    """The two observer bundles (trained here once; reused after)."""
    out = {"physics": work / "observer-physics", "plain": work / "observer-plain"}
    for name, flag in (("physics", "--bound-disagreement"), ("plain", "--no-bound-disagreement")):
        if not (out[name] / "config.json").is_file():
            sh("train", "observer", str(demo / "dataset"), "--out", str(out[name]), "--holdout-specimen", holdout, flag)
    a, b = ((out[k] / "model.safetensors").read_bytes() for k in ("physics", "plain"))
    if a != b:
        sys.exit("the two observers' networks differ: the comparison would not be of the bound alone")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demo", type=Path, default=Path("data/demo"), help="macro demo's output folder")
    ap.add_argument("--work", type=Path, required=True, help="folder for the bundles and trials")
    ap.add_argument("--holdout", default="rib-03", help="the demo's held-out rib")
    ap.add_argument("--skulls", default="skull-a,skull-b,skull-c,skull-d,skull-e,skull-f")
    ap.add_argument("--unseen", type=int, default=10)
    ap.add_argument("--ribs", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    for need in ("models/policy", "dataset"):
        if not (a.demo / need).is_dir():
            sys.exit(f"{a.demo / need} is missing: run `macro demo --out {a.demo}` first")
    t0 = time.perf_counter()
    obs = observers(a.demo, a.work, a.holdout)
    for name, path in obs.items():
        ub = json.loads((path / "metrics.json").read_text())["upper_bound"]
        print(f"{name}: q {ub['q_c']:.2f} C, held-out coverage {ub['splits']['holdout']['coverage']:.3f}, "
              f"mean width {ub['splits']['holdout']['width_mean_c']:.2f} C", flush=True)
    policy = a.demo / "models/policy"
    skulls = [s for s in a.skulls.split(",") if s] + [f"skull-unseen2026{i:03d}" for i in range(a.unseen)]
    ribs = [f"rib-unseen2026{i:03d}" for i in range(a.ribs)]
    res = {}
    for name in ("plain", "physics"):
        res[name] = learned_flaps(policy, obs[name], a.work / f"skull-{name}", skulls, a.workers)
        print(f"{time.perf_counter() - t0:7.0f} s  skulls, {name}: {len(skulls)} flaps", flush=True)
    res["unfiltered"] = learned_flaps(policy, obs["physics"], a.work / "skull-unfiltered", skulls, a.workers,
                                      ("--no-filter",))
    print(f"{time.perf_counter() - t0:7.0f} s  skulls, unfiltered: {len(skulls)} flaps", flush=True)
    rib = {name: learned_flaps(policy, obs[name], a.work / f"rib-{name}", ribs, a.workers, protocol="line")
           for name in ("plain", "physics")}
    print(f"{time.perf_counter() - t0:7.0f} s  ribs: {len(ribs)} lines per observer", flush=True)

    print(f"\n{len(skulls)} skulls, realistic twin, learned policy behind the filter: dT_hi of the network "
          "alone against with the physics branch\n")
    print("\n".join(flap_table(res["plain"], res["physics"], "network branch alone", "with the physics branch")))
    print(f"\n{len(skulls)} skulls, with the physics branch: filtered against unfiltered\n")
    print("\n".join(flap_table(res["unfiltered"], res["physics"], "unfiltered", "filtered")))
    ratio = np.array([f["duration_s"] / u["duration_s"] for f, u in zip(res["physics"], res["unfiltered"])
                      if f["completed"] and u["completed"]])
    if len(ratio):
        print(f"\ncut time filtered / unfiltered, skulls both completed ({len(ratio)}): "
              f"{ratio.min():.2f} to {ratio.max():.2f} (mean {ratio.mean():.2f})")
    print(f"\n{len(ribs)} unseen ribs, behind the filter: dT_hi of the network alone against with the physics "
          "branch\n")
    print("\n".join(flap_table(rib["plain"], rib["physics"], "network branch alone", "with the physics branch",
                                RIB_ROWS)))
    for name, rows in (*res.items(), *(("rib " + k, v) for k, v in rib.items())):
        bad = [s["specimen"] for s in rows if not s["completed"] or s.get("dura_breach")]
        print(f"{name}: {len(rows) - len(bad)}/{len(rows)} complete without dura breach"
              f"{'; not: ' + ', '.join(bad) if bad else ''}")
        cov = np.array([s["dT_hi_coverage"] for s in rows if s.get("dT_hi_coverage") is not None])
        if len(cov):
            print(f"  dT_hi coverage >= 0.99 on {int((cov >= 0.99).sum())}/{len(cov)}; min {cov.min():.3f}")


if __name__ == "__main__":
    main()
