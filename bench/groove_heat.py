"""The thermal bound's groove-heat term on skulls whose bone keeps an earlier lap's heat (prints; not a
test).

A skull spiral comes back over its contour one pitch deeper every 20-40 s. The grey-box thermal bound
knows the cutting history in time only; ``runtime run --groove-heat`` adds the heat earlier laps left
where the tool cuts (``training.observer.groove_heat``). The twin's ``realistic`` profile has no such
memory, so the term is measured on ``realistic-lap-heat`` (``twin.lap_heat``: the same twin plus the
groove's residual field, with an assumed cooling time), and its cost on ``realistic``, where the bone
keeps nothing and the term can only slow the cut.

Conditions, each one learned flap behind the safety filter per skull (``runtime run``, the bundles of
``macro demo --out DEMO``, seed 0):

1. lap-heat twin, the bound without the term;
2. lap-heat twin, with the term (the runtime's cooling time 30 s, the twin's);
3. lap-heat twin, with the term but a cooling time half the twin's (``--groove-cool-tau 15``): the term
   under-estimates the memory, as a lab's wrong constant would;
4. and 5. realistic twin, without and with the term.

Tables: 2 against 1 (what the term buys), 3 against 1 (what a wrong constant keeps) and 5 against 4
(what the term costs where there is nothing to find), over the skulls (the unit of replication), with
ratios and the paired Wilcoxon p. About 1 minute per flap per worker on this machine's cores.

Finished flaps in --work are reused: delete it to measure anew.

    python bench/groove_heat.py --demo data/demo --work /tmp/groove [--skulls skull-a,...] [--unseen 10]
        [--workers 2] [--no-cost]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flaps import ROWS, flap_table, learned_flaps  # noqa: E402

GROOVE_ROWS = (
    ("bound_coverage", "thermal bound coverage", "{:.3f}", False),
    ("max_dT_groove", "max groove term [C]", "{:.2f}", None),
    ("max_dT_bound", "max thermal bound [C]", "{:.1f}", None),
    *(r for r in ROWS if r[0] not in ("observer_bias_c", "dT_hi_width_c")),
)
LAP, REAL = "realistic-lap-heat", "realistic"
CONDITIONS = {  # folder under --work -> (twin profile, runtime run options)
    "lap-off": (LAP, ("--no-groove-heat",)),
    "lap-on": (LAP, ("--groove-heat",)),
    "lap-on-cool15": (LAP, ("--groove-heat", "--groove-cool-tau", "15")),
    "real-off": (REAL, ("--no-groove-heat",)),
    "real-on": (REAL, ("--groove-heat",)),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demo", type=Path, default=Path("data/demo"), help="macro demo's output folder")
    ap.add_argument("--work", type=Path, required=True, help="folder for the flaps")
    ap.add_argument("--skulls", default="skull-a,skull-b,skull-c,skull-d,skull-e,skull-f")
    ap.add_argument("--unseen", type=int, default=10, help="add this many skulls skull-unseen2026000.. (lap twin)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-cost", action="store_true", help="leave out the realistic-twin conditions 4 and 5")
    a = ap.parse_args()
    for need in ("models/policy", "models/observer"):
        if not (a.demo / need).is_dir():
            sys.exit(f"{a.demo / need} is missing: run `macro demo --out {a.demo}` first")
    presets = [s for s in a.skulls.split(",") if s]
    skulls = presets + [f"skull-unseen2026{i:03d}" for i in range(a.unseen)]
    t0 = time.perf_counter()
    res = {}
    for name, (profile, extra) in CONDITIONS.items():
        if name.startswith("real") and a.no_cost:
            continue
        specs = presets if name.startswith("real") or name.endswith("cool15") else skulls
        res[name] = learned_flaps(a.demo / "models/policy", a.demo / "models/observer", a.work / name, specs,
                                  a.workers, ("--twin-profile", profile, *extra))
        print(f"{time.perf_counter() - t0:7.0f} s  {name}: {len(specs)} flaps", flush=True)
    n = len(skulls)
    print(f"\n{n} skulls ({', '.join(presets)} and {a.unseen} unseen), twin {LAP}: what the groove term buys\n")
    print("\n".join(flap_table(res["lap-off"], res["lap-on"], "bound without", "with the groove term", GROOVE_ROWS)))
    k = len(presets)
    print(f"\n{k} skulls, twin {LAP}: the term with half the twin's cooling time (15 s) against none\n")
    print("\n".join(flap_table(res["lap-off"][:k], res["lap-on-cool15"], "bound without", "term, cool 15 s",
                               GROOVE_ROWS)))
    if not a.no_cost:
        print(f"\n{k} skulls, twin {REAL} (no lap memory): what the term costs\n")
        print("\n".join(flap_table(res["real-off"], res["real-on"], "bound without", "with the groove term",
                                   GROOVE_ROWS)))
    for name, rows in res.items():
        bad = [s["specimen"] for s in rows if not s["completed"] or s.get("dura_breach")]
        print(f"{name}: {len(rows) - len(bad)}/{len(rows)} complete without dura breach{'; not: ' + ', '.join(bad) if bad else ''}")


if __name__ == "__main__":
    main()
