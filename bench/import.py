"""``acq import`` speed and peak memory (not a test).

1. the paper rig's streams: a twin session (7 ch x 51.2 kS/s, IR at 25 Hz, robot and spindle at 100 Hz)
   exported to TDMS + TIFF + ROS 2 bag, imported; speed as x real time;
2. a 10-minute, 7-channel, 51.2 kS/s TDMS file written with TdmsWriter in blocks (DAQmx raw layout), with
   the robot/spindle bag of a short session and no IR, imported in a subprocess; peak RSS
   (``resource.getrusage`` maxrss) of that process and tracemalloc's peak of the reading pass alone.

    PYTHONPATH=. python bench/import.py [--seconds 20] [--long-min 10] [--repeats 3]

The first import in a process also pays what a process pays once (the readers' code, ROS type stores);
the repeats give the per-recording cost, which is what a long recording's import time grows with.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHILD = r"""
import json, resource, sys, time, tracemalloc
from pathlib import Path
from acq.importer import ImportConfig, run_import
from acq.importer.mapping import load_mapping
from acq.importer.tdms import open_tdms
m = load_mapping(Path(sys.argv[1]))
tracemalloc.start()
src = open_tdms(m.daq)
n = 0
for first, codes in src.blocks(51200):
    n += len(codes)
src.close()
read_peak = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
t = time.perf_counter()
res = run_import(ImportConfig(mapping=Path(sys.argv[1]), out=Path(sys.argv[2])))
print(json.dumps({"samples": n, "read_peak_mb": read_peak / 1e6, "import_s": time.perf_counter() - t,
                  "recording_s": res.recording_s, "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3}))
"""


def rig_streams(tmp: Path, seconds: float, repeats: int = 3) -> dict:
    from acq.importer import ImportConfig, run_import
    from acq.importer.export_fixture import export_session
    from acq.recorder import RecordConfig, record

    rec = record(RecordConfig(out=tmp / "orig", duration_s=seconds, seed=0, session_id="orig"))
    mapping = export_session(rec.path, tmp / "foreign")
    walls = []
    for k in range(1 + repeats):  # the first pays what a process pays once (readers' code, type stores)
        t = time.perf_counter()
        res = run_import(ImportConfig(mapping=mapping, out=tmp / f"imported{k}"))
        walls.append(time.perf_counter() - t)
        shutil.rmtree(tmp / f"imported{k}")
    warm = float(np.median(walls[1:])) if repeats else walls[0]
    return {"recording_s": res.recording_s, "import_s": walls[0], "x_real_time": res.recording_s / walls[0],
            "warm_s": warm, "x_warm": res.recording_s / warm}


def long_tdms(tmp: Path, minutes: float) -> dict:
    """A ``minutes``-long DAQmx-layout TDMS (written in 1 s segments) plus a short bag -> subprocess import."""
    from acq.importer.export_fixture import ExportOptions, export_session, write_tdms
    from acq.recorder import RecordConfig, record

    rec = record(RecordConfig(out=tmp / "short", duration_s=1.0, seed=0, session_id="short"))
    mapping = export_session(rec.path, tmp / "long")
    fs, n = 51_200, int(minutes * 60 * 51_200)
    m = json.loads((rec.path / "session.json").read_text())
    rng = np.random.default_rng(0)
    block = rng.integers(-2000, 2000, size=(fs, 7)).astype(np.int16)

    class Tiled:  # n samples of the 1 s block, sliced like an array, so the writer never holds it all
        shape = (n, 7)

        def __len__(self):
            return n

        def __getitem__(self, sl):
            a, b = sl.start, min(sl.stop, n)
            return np.tile(block, ((b - a) // fs + 1, 1))[: b - a]

    t = time.perf_counter()
    write_tdms(tmp / "long" / "daq.tdms", m["devices"]["daq"]["channels"], Tiled(), int(m["devices"]["daq"]["t_first_ns"]),
               fs, ExportOptions())
    write_s = time.perf_counter() - t
    text = (tmp / "long" / "mapping.toml").read_text()
    head, rest = text.split("[thermal]", 1)
    mapping.write_text(head + '[thermal]\nreader = "none"\n\n[robot]' + rest.split("[robot]", 1)[1])
    out = subprocess.run([sys.executable, "-c", CHILD, str(mapping), str(tmp / "long-imported")], capture_output=True,
                         text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return r | {"tdms_mb": (tmp / "long" / "daq.tdms").stat().st_size / 1e6, "write_s": write_s,
                "x_real_time": r["recording_s"] / r["import_s"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--long-min", type=float, default=10.0, help="minutes of the long TDMS (0: leave it out)")
    ap.add_argument("--repeats", type=int, default=3, help="imports of the same recording after the first")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        a = rig_streams(tmp, args.seconds, args.repeats)
        print(f"rig streams: {a['recording_s']:.1f} s recording imported in {a['import_s']:.2f} s = "
              f"{a['x_real_time']:.1f}x real time (the process's first import); again: {a['warm_s']:.2f} s = "
              f"{a['x_warm']:.1f}x real time (median of {args.repeats})")
        if args.long_min <= 0:
            return
        b = long_tdms(tmp, args.long_min)
        print(f"long TDMS: {b['recording_s']:.0f} s, {b['tdms_mb']:.0f} MB (written in {b['write_s']:.1f} s), imported in "
              f"{b['import_s']:.1f} s = {b['x_real_time']:.1f}x real time; peak RSS {b['maxrss_mb']:.0f} MB; "
              f"reading pass alone: tracemalloc peak {b['read_peak_mb']:.1f} MB")


if __name__ == "__main__":
    main()
