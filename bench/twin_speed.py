"""Real-time factor of the twin: LineProtocol on the paper rig, all streams incl. IR, one core.

Run: ``python bench/twin_speed.py [--plant-s 20] [--repeat 3]``. Prints plant seconds per wall second
(the target is >= 60x real time on one core).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from twin import LineProtocol, TwinPlant, TwinRig, specimen_from_id


def run_once(plant_s: float, seed: int) -> tuple[float, int, int]:
    """Wall seconds to advance ``plant_s`` of plant time in one call; DAQ samples and IR frames made."""
    plant = TwinPlant(specimen_from_id("rib-01"), seed=seed, rig=TwinRig())
    proto = LineProtocol(v_f=1.5, n=20_000, a_p=1.0)
    t0 = time.perf_counter()
    block = plant.advance_to(plant_s, controller=proto)
    wall = time.perf_counter() - t0
    return wall, block.daq_volts.shape[0], block.ir_raw.shape[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--plant-s", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    walls = []
    for i in range(args.repeat):
        wall, n_daq, n_ir = run_once(args.plant_s, seed=i)
        walls.append(wall)
        print(f"run {i}: {args.plant_s:.1f} s plant in {wall:.3f} s wall = {args.plant_s / wall:.1f}x real time "
              f"({n_daq} DAQ samples x 7, {n_ir} IR frames)")
    best = min(walls)
    print(f"best real-time factor: {args.plant_s / best:.1f}x (target >= 60x)")


if __name__ == "__main__":
    main()
