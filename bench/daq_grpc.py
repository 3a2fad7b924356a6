"""Sustained DAQ rate through the stock nidaqmx gRPC client against the twin NI-9220 server on loopback.

Prints (not a test): the rate kept for the paper's 7 channels at 51.2 kS/s, then the largest
channels x rate that runs without an overflow, and each as a ratio to the paper rig's 7 x 51.2 kS/s.

    python bench/daq_grpc.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("GRPC_VERBOSITY", "NONE")

from acq.clock import WallClock  # noqa: E402
from acq.devices.daq_nidaqmx import NidaqmxDaq  # noqa: E402
from acq.devices.twins.daq_server import TwinDaqServer  # noqa: E402

PAPER_S_PER_S = 7 * 51_200


def run(n_ch: int, fs_hz: float, seconds: float, source: str) -> dict:
    chans = [dict(name="p" if i == 6 else ("fx", "fy", "fz", "mx", "my", "mz")[i % 6], physical=f"ai{i}",
                  unit="V", volts_per_unit=1.0) for i in range(n_ch)]
    with TwinDaqServer(source=source, lifetime_s=seconds + 20) as srv:
        daq = NidaqmxDaq(chans, fs_hz=fs_hz, address=srv.address, block_s=0.1, buffer_s=2.0)
        daq.connect()
        daq.start(WallClock())
        t0, n = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds:
            time.sleep(0.02)
            n += sum(len(b.codes) for b in daq.read())
        elapsed = time.perf_counter() - t0
        daq.stop()
        daq.read()
        daq.close()
    kept = n / elapsed
    lag_s = elapsed - n / fs_hz  # how far the client fell behind the sample clock (one block is normal)
    return {"channels": n_ch, "fs_hz": fs_hz, "kept_per_ch": kept, "ok": daq.counters.gaps == 0 and lag_s < 0.3,
            "lag_s": lag_s, "gaps": daq.counters.gaps, "aggregate": kept * n_ch}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    r = run(7, 51_200, args.seconds, "twin")
    print(f"paper rig, 7 ch x 51.2 kS/s (twin plant source): kept {r['kept_per_ch']:,.0f} S/s per channel, "
          f"gaps {r['gaps']}, ratio to the paper rig {r['aggregate'] / PAPER_S_PER_S:.3f}")
    best = None
    for n_ch in (7, 16):
        for fs in (51_200, 100_000):
            r = run(n_ch, fs, args.seconds, "sine")
            print(f"  {n_ch:2d} ch x {fs / 1e3:5.1f} kS/s: kept {r['kept_per_ch']:9,.0f} S/s per ch, gaps {r['gaps']}, "
                  f"behind {r['lag_s']:.2f} s -> {'ok' if r['ok'] else 'NOT KEPT'}")
            if r["ok"] and (best is None or r["aggregate"] > best["aggregate"]):
                best = r
    if best:
        print(f"maximum kept without overflow: {best['channels']} ch x {best['fs_hz'] / 1e3:g} kS/s = "
              f"{best['aggregate'] / 1e6:.2f} MS/s, {best['aggregate'] / PAPER_S_PER_S:.2f} x the paper rig")


if __name__ == "__main__":
    main()
