"""The IR clock's offset estimated from the onset of cutting, against a known injected offset (not a test).

For each specimen and feed: a twin line cut is recorded, exported as a lab would bring it (TDMS, a TIFF
stack whose times are on a camera clock shifted by a random known offset, a ROS 2 bag) and imported with
``clock = "own"``. Two estimates of the offset are compared, side by side, on the same files:

* the onset difference alone (the force envelope's rise against the hot spot's rise), which carries the
  hot spot's delay behind the force (the cut surface is in the shank's shadow at first);
* the hot spot's fit: that difference refined by the fit of the frames after the cut settles (what
  ``acq import`` gives without a robot pose or a pinhole calibration);
* ``acq import``'s estimate with both: refined at the robot's tool tip (``acq.importer.align_tool``).

The error is the imported frame times minus the times each frame was exposed (the twin's
``truth_ir.parquet``): what an alignment is for, the frames' content on the force's clock. The twin's
realistic rig declares 50 ms of its camera's 70 ms latency, so the recorded session stamps its frames
20 ms after exposure, and an estimate of the injected clock offset alone would read 20 ms higher than
this error; the error against the injected offset is printed as well. The unit is the session, one per
specimen (no repeats of one specimen). ``uncertainty_s`` is checked as well: the share of sessions whose
error is within twice it.

    PYTHONPATH=. python bench/align.py [--specimens rib-17,rib-18,...] [--feeds 2.5,3.5,...] [--seconds 12 | 0]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import polars as pl

from acq.importer import ImportConfig, run_import
from acq.importer.export_fixture import ExportOptions, export_session
from acq.recorder import RecordConfig, record

SPECIMENS = "rib-89,rib-90,rib-91,rib-92,rib-93,rib-94,rib-95,rib-96"  # fresh when docs/import.md was measured
FEEDS = "2.5,3.5,3.0,2.0,4.5,1.5,5.0,3.0"


def measure(specimen: str, v_f: float, seed: int, seconds: float, work: Path) -> dict:
    offset = float(np.random.default_rng(seed).uniform(-1.0, 1.0))
    rec = record(RecordConfig(out=work / "rec", specimen=specimen, v_f=v_f, duration_s=seconds or None, seed=seed,
                              session_id=f"{specimen}-{seed}"))
    mapping = export_session(rec.path, work / f"x-{specimen}-{seed}", ExportOptions(ir_offset_s=offset))
    imp = run_import(ImportConfig(mapping=mapping, out=work / "imp", overwrite=True))
    al = imp.manifest.provenance["alignment"]["thermal"]
    exposed = pl.read_parquet(rec.path / "truth_ir.parquet")["exposure_t_ns"].to_numpy()
    err = float(np.median(pl.read_parquet(imp.path / "ir.parquet")["t_ns"].to_numpy() - exposed)) / 1e9
    onset_only = (al["force_onset_ns"] - al["ir_onset_own_clock_ns"]) / 1e9
    to_exposure = err - (al["offset_s"] - onset_only)  # the onset difference alone, against the exposures
    hot = err - (al["offset_s"] - al.get("hot_spot_offset_s", al["offset_s"]))
    return {"specimen": specimen, "v_f": v_f, "seconds": rec.manifest.duration_s, "injected_s": offset, "onset_err_s": to_exposure, "hot_err_s": hot,
            "fit_err_s": err, "offset_err_s": -al["offset_s"] - offset, "unc_s": al["uncertainty_s"],
            "consistent": al["consistent"], "source": al.get("source", "hot spot"), "weak": al.get("weak", False),
            "unwidened_unc_s": al.get("unwidened_uncertainty_s", al["uncertainty_s"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--specimens", default=SPECIMENS)
    ap.add_argument("--feeds", default=FEEDS, help="feed [mm/s] per specimen, in the same order")
    ap.add_argument("--seconds", type=float, default=12.0,
                    help="recorded length [s] of each cut; 0: the whole cut, through the bone and out (the protocol's length)")
    ap.add_argument("--seed", type=int, default=100)
    args = ap.parse_args()
    specimens, feeds = args.specimens.split(","), [float(v) for v in args.feeds.split(",")]
    if len(feeds) != len(specimens):
        raise SystemExit("bench/align.py: --feeds needs one feed per specimen")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (sp, vf) in enumerate(zip(specimens, feeds)):
            rows.append(measure(sp, vf, args.seed + i, args.seconds, Path(tmp)))
            r = rows[-1]
            print(f"{sp:10s} v_f {vf:3.1f} mm/s  {r['seconds']:4.1f} s  injected {r['injected_s']:+.3f} s  errors: onset difference "
                  f"{r['onset_err_s'] * 1e3:+8.1f} ms, hot spot fit {r['hot_err_s'] * 1e3:+7.1f} ms, acq import "
                  f"({r['source']}) {r['fit_err_s'] * 1e3:+7.1f} ms (uncertainty {r['unc_s'] * 1e3:.1f} ms; "
                  f"against the injected offset {r['offset_err_s'] * 1e3:+.1f} ms)" + ("" if r["consistent"] else
                  f"  FLAGGED: broke the physical window (uncertainty {r['unwidened_unc_s'] * 1e3:.1f} ms before "
                  "the window widened it)"), flush=True)
    on, hot, fit = (np.abs([r[k] for r in rows]) * 1e3 for k in ("onset_err_s", "hot_err_s", "fit_err_s"))
    weak = [f"{r['fit_err_s'] * 1e3:+.0f}" for r in rows if r["weak"]]
    cover = lambda u: int(sum(abs(r["fit_err_s"]) <= 2 * r[u] for r in rows))  # noqa: E731
    print(f"\n{len(rows)} specimens, error against the exposures | onset difference | hot spot fit | acq import | "
          "ratio hot spot / acq import")
    print(f"median |error| | {np.median(on):.1f} ms | {np.median(hot):.1f} ms | {np.median(fit):.1f} ms | "
          f"{np.median(hot) / np.median(fit):.1f}x")
    print(f"max |error| | {on.max():.1f} ms | {hot.max():.1f} ms | {fit.max():.1f} ms | {hot.max() / fit.max():.1f}x")
    for lim in (10, 30):
        print(f"within {lim} ms | {int(np.sum(on <= lim))} | {int(np.sum(hot <= lim))} | {int(np.sum(fit <= lim))} |")
    print(f"error within 2 x its uncertainty: {cover('unc_s')} of {len(rows)} ({cover('unwidened_unc_s')} without "
          f"the physical window's widening); flagged as breaking the window: "
          f"{sum(not r['consistent'] for r in rows)}; weak (uncertain by more than one feature hop): "
          f"{len(weak)}, their errors {', '.join(weak) or '-'} ms")


if __name__ == "__main__":
    main()
