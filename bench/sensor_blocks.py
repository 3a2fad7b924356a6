"""Closed loop on the twin: sensors' data every tick against 50 ms blocks (the default), side by side.

Run: ``python bench/sensor_blocks.py --policy DIR --observer DIR [--specimen skull-a --protocol spiral]
[--max-duration 40] [--repeat 2]``. Each repeat runs the same trial (learned policy, seed 0) twice, once
with the twin's sensors delivered every 10 ms tick and once in 50 ms blocks
(``acq.devices.twin.CLOSED_LOOP_SENSOR_BLOCK_S``), alternating which goes first, and prints the wall time of
each, their ratio, and the trial's max force, max true dT and duration under both (the block changes only
when the spindle's read-out and the camera frames reach the loop, so these should agree closely).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acq.devices.twin import CLOSED_LOOP_SENSOR_BLOCK_S, TwinRig  # noqa: E402
from acq.rig import TwinOptions  # noqa: E402
from runtime.config import TrialConfig  # noqa: E402
from runtime.trial import load_bundles, run_trial  # noqa: E402
from twin import TwinRig as TwinRigParams  # noqa: E402


def one(cfg: TrialConfig, bundles, block_s: float) -> tuple[float, dict]:
    rig = TwinRig(cfg.specimen, seed=0, protocol="closed_loop", options=TwinOptions(profile=cfg.twin_profile),
                  sensor_block_s=block_s)
    t0 = time.perf_counter()
    s = run_trial(cfg, bundles, 0, constant=False, rig=rig)
    return time.perf_counter() - t0, s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policy", required=True)
    ap.add_argument("--observer", required=True)
    ap.add_argument("--specimen", default="skull-a")
    ap.add_argument("--protocol", default="spiral", choices=("line", "spiral"))
    ap.add_argument("--max-duration", type=float, default=40.0)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    walls: dict[str, list[float]] = {"tick": [], "block": []}
    with tempfile.TemporaryDirectory() as tmp:
        base = TrialConfig(policy=a.policy, observer=a.observer, out=tmp, specimen=a.specimen, protocol=a.protocol)
        bundles = load_bundles(base)
        for i in range(a.repeat):
            order = (("tick", TwinRigParams().tick_s), ("block", CLOSED_LOOP_SENSOR_BLOCK_S))
            for name, block_s in (order if i % 2 == 0 else order[::-1]):
                cfg = TrialConfig(policy=a.policy, observer=a.observer, out=str(Path(tmp) / f"{name}{i}"),
                                  specimen=a.specimen, protocol=a.protocol, max_duration_s=a.max_duration)
                wall, s = one(cfg, bundles, block_s)
                walls[name].append(wall)
                print(f"run {i} {name:<5} ({block_s * 1e3:.0f} ms): {wall:6.2f} s wall for {s['duration_s']:.2f} s "
                      f"of trial; max F {s['max_force']:.2f} N, max dT {s['max_dT']:.2f} C, "
                      f"feed holds {s['feed_holds']}")
    t, b = min(walls["tick"]), min(walls["block"])
    print(f"best wall: every tick {t:.2f} s, 50 ms blocks {b:.2f} s; tick / block = {t / b:.2f}")


if __name__ == "__main__":
    main()
