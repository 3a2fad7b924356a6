"""Recorder benchmark (prints figures; not a test).

1. The recorder at the NI-9220's full capacity (16 channels x 100 kS/s, int16) plus IR 256x192 at
   25 fps, paced by the wall clock for ``--seconds``: sustained MB/s, drops, CPU share of one core,
   and the ratio of its data rate to the paper rig's (7 channels x 51.2 kS/s + IR 25 fps).
2. The twin plant alone producing the paper rig's streams: multiple of real time on one core.
3. The whole ``acq record`` job on the twin (MCAP, Parquet, manifest): multiple of real time.

Run: ``python bench/record.py [--seconds 20]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from acq.clock import WallClock  # noqa: E402
from acq.devices.base import (  # noqa: E402
    AnalogBlock,
    AnalogChannel,
    DaqDevice,
    RobotBlock,
    RobotState,
    Spindle,
    SpindleBlock,
    ThermalCamera,
    ThermalFrame,
)
from acq.recorder import RecordConfig, record  # noqa: E402
from acq.rig import Rig  # noqa: E402

PAPER_BYTES_PER_S = 7 * 51_200 * 2 + 256 * 192 * 2 * 25


class FullRateDaq(DaqDevice):
    """16 channels at ``fs`` from a precomputed noisy signal, produced as wall time passes."""

    def __init__(self, fs_hz=100_000.0, n_channels=16):
        super().__init__()
        self.fs_hz = fs_hz
        names = ["fx", "fy", "fz", "mx", "my", "mz", "p"] + [f"ai{i}" for i in range(7, n_channels)]
        self.channels = tuple(AnalogChannel(n, f"cDAQ1Mod1/ai{i}", "V", 10 / 32768, 1.0)
                              for i, n in enumerate(names))
        rng = np.random.default_rng(0)
        self._pattern = (rng.normal(0, 3000, (int(fs_hz), n_channels))).astype(np.int16)
        self._next = 0

    def start(self, clock):
        super().start(clock)
        self.t_first_ns = clock.now_ns()

    def describe(self):
        return {"backend": "bench", "fs_hz": self.fs_hz, "channels": [c.to_dict() for c in self.channels]}

    def read(self):
        due = int((self.clock.now_ns() - self.t_first_ns) * self.fs_hz / 1e9)
        if due <= self._next:
            return []
        i0 = self._next % len(self._pattern)
        n = due - self._next
        idx = (i0 + np.arange(n)) % len(self._pattern)
        blk = AnalogBlock(self._next, self._pattern[idx])
        self._next = due
        return [blk]


class FrameCamera(ThermalCamera):
    width, height, fps = 256, 192, 25.0

    def __init__(self):
        super().__init__()
        rng = np.random.default_rng(1)
        self._frames = [(rng.normal(300 * 64, 200, (192, 256))).astype(np.uint16) for _ in range(8)]
        self._k = 0

    def start(self, clock):
        super().start(clock)
        self._t0 = clock.now_ns()

    def describe(self):
        return {"backend": "bench", "width": 256, "height": 192, "fps": 25.0, "calibration": {}}

    def read(self):
        due = int((self.clock.now_ns() - self._t0) * self.fps / 1e9)
        out = []
        while self._k < due:
            out.append(ThermalFrame(self._t0 + int(self._k * 1e9 / self.fps), self._k, self._frames[self._k % 8]))
            self._k += 1
        return out


class _Ticker:
    """Emits 100 Hz state rows as wall time passes."""

    rate_hz = 100.0

    def start(self, clock):
        super().start(clock)
        self._t0, self._k = clock.now_ns(), 0

    def describe(self):
        return {"backend": "bench", "rate_hz": self.rate_hz}

    def _due(self) -> np.ndarray:
        due = int((self.clock.now_ns() - self._t0) * self.rate_hz / 1e9)
        t = self._t0 + ((self._k + np.arange(max(0, due - self._k))) * 1e7).astype(np.int64)
        self._k = max(self._k, due)
        return t


class StateRobot(_Ticker, RobotState):
    def command_joints(self, q_rad):
        pass

    def latest_q(self):
        return np.zeros(7)

    def read(self):
        t = self._due()
        if not len(t):
            return []
        z7, z3 = np.zeros((len(t), 7)), np.zeros((len(t), 3))
        return [RobotBlock(t, z7, z7, z3, np.tile([0, 0, 0, 1.0], (len(t), 1)), z3)]


class StateSpindle(_Ticker, Spindle):
    def set_speed(self, n_rpm):
        pass

    def read(self):
        t = self._due()
        m = len(t)
        return [SpindleBlock(t, np.full(m, 2e4), np.full(m, 2e4), np.zeros(m, bool))] if m else []


class FullRateRig(Rig):
    name = "bench-ni9220-full"

    def __init__(self):
        self.daq, self.camera, self.robot, self.spindle = FullRateDaq(), FrameCamera(), StateRobot(), StateSpindle()

    def apply_action(self, v_f, n, a_p):
        pass

    def protocol_duration_s(self):
        return 10.0

    def describe(self):
        return {"name": self.name}


def bench_full_rate(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        ru0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        cfg = RecordConfig(out=Path(tmp), specimen="rib-01", duration_s=seconds, realtime=True, session_id="bench")
        rig = FullRateRig()
        # time only the acquisition loop: stop before Parquet derivation by measuring at the writer
        res = record(cfg, rig=rig)
        ru1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        mcap_bytes = (res.path / "raw.mcap").stat().st_size
        samples = res.manifest.counters["samples"]["force"]
        raw_rate = 16 * 100_000 * 2 + 256 * 192 * 2 * 25
        drops = sum(d.counters.drops for d in rig.devices)
        print("recorder at NI-9220 full capacity (16 ch x 100 kS/s) + IR 256x192 @ 25 fps")
        print(f"  raw data rate            {raw_rate / 1e6:.2f} MB/s  ({raw_rate / PAPER_BYTES_PER_S:.2f}x the paper rig)")
        print(f"  samples recorded         {samples:,} of {int(seconds * 1e5):,} expected, drops {drops}")
        print(f"  MCAP written (zstd)      {mcap_bytes / 1e6 / seconds:.2f} MB/s")
        print(f"  whole job incl. Parquet  {w1 - w0:.1f} s wall, {cpu:.1f} s CPU")


def bench_acquisition_cpu(seconds: float) -> None:
    """CPU share of the live loop and writer only: the session pipeline's routing, no Parquet derivation."""
    from acq.session import SessionRun
    from schemas import Manifest

    with tempfile.TemporaryDirectory() as tmp:
        rig, clock = FullRateRig(), WallClock()
        manifest = Manifest(session_id="cpu", specimen={"id": "rib-01", "kind": "rib"}, rig=rig.describe(),
                            devices={d.family: d.describe() for d in rig.devices}, protocol={"name": "bench"},
                            clock=clock.describe(), software={}, start_ns=clock.now_ns())
        with SessionRun(Path(tmp) / "cpu", rig, clock, manifest) as session:
            session.start_devices()
            t0 = clock.now_ns()
            ru0 = resource.getrusage(resource.RUSAGE_SELF)
            t = t0
            while t < t0 + seconds * 1e9:
                t += 100_000_000
                clock.sleep_until(t)
                session.route(t)
            session.writer.finish()  # the writer's backlog counts; the Parquet derivation after it does not
            ru1 = resource.getrusage(resource.RUSAGE_SELF)
            size = (Path(tmp) / "cpu" / "raw.mcap").stat().st_size
        cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        print("live acquisition loop + writer thread only")
        print(f"  CPU share of one core    {cpu / seconds:.3f}  (target < 0.5)")
        print(f"  sustained MCAP rate      {size / 1e6 / seconds:.2f} MB/s, drops {sum(d.counters.drops for d in rig.devices)}")


def bench_twin(seconds: float) -> None:
    """The plant alone, in the recorder's block sizes; the first run also fills the IK knot cache."""
    from twin import LineProtocol, TwinPlant, TwinRig, specimen_from_id

    for label, block in (("first run, 0.5 s blocks", 0.5), ("0.5 s blocks (virtual clock)", 0.5),
                         ("0.1 s blocks (wall clock)", 0.1)):
        plant = TwinPlant(specimen_from_id("rib-01"), seed=0, rig=TwinRig())
        driver = LineProtocol(v_f=3.0, n=20000, a_p=1.0)
        c0 = time.process_time()
        t = 0.0
        while t < seconds - 1e-9:
            t += block
            plant.advance_to(t, controller=driver)
        cpu = time.process_time() - c0
        print(f"twin plant, paper rig streams, {label}: {seconds / cpu:.1f}x real time on one core (target >= 50x)")


def bench_record_job(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        w0 = time.monotonic()
        record(RecordConfig(out=Path(tmp), specimen="rib-01", duration_s=seconds, session_id="job"))
        wall = time.monotonic() - w0
        print(f"acq record on the twin (MCAP + Parquet + manifest): {seconds / wall:.1f}x real time")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    a = ap.parse_args()
    bench_acquisition_cpu(a.seconds)
    bench_full_rate(min(a.seconds, 10.0))
    bench_twin(a.seconds)
    bench_record_job(a.seconds)
