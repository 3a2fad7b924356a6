"""Open every stream a mapping names, and put each on the session clock (the DAQ's)."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from schemas.errors import DataError
from schemas.rig import FORCE_CHANNELS, IR_KELVIN_SCALE

from ..devices.base import RobotBlock, SpindleBlock
from .actions import action_events
from .align import estimate_offset, force_envelope, hot_spot, judged
from .align_tool import ToolView, refine_offset
from .daq import DaqSource
from .mapping import Mapping, ThermalMap
from .state import state_blocks
from .table import open_table_daq, read_columns, to_ns
from .tdms import open_tdms
from .thermal import FrameSource, open_frames

SCAN_BLOCK = 1 << 16  # DAQ samples per read while scanning (trigger edges, the force envelope)


@dataclass
class Sources:
    """The opened streams: DAQ blocks, IR frames with session times, robot and spindle state."""

    daq: DaqSource
    frames: FrameSource | None
    frame_t_ns: np.ndarray
    robot: RobotBlock
    spindle: SpindleBlock
    alignment: dict = field(default_factory=dict)


@contextmanager
def open_sources(m: Mapping) -> Iterator[Sources]:
    """Every stream of the mapping, checked (channels, topics, frame sizes, monotonic times) before
    anything is written. Raises DataError naming the file and the fault."""
    daq = open_tdms(m.daq) if m.daq.reader == "tdms" else open_table_daq(m.daq)
    frames = None
    try:
        robot, spindle = state_blocks(m.robot, m.spindle)
        if m.thermal.reader == "none":
            yield Sources(daq, None, np.empty(0, np.int64), robot, spindle, {"thermal": {"method": "none"}})
            return
        frames = open_frames(m.thermal)
        view = lambda: ToolView.of(m.thermal.calibration, frames.width, frames.height, robot,  # noqa: E731
                                   action_events(m, daq.t_first_ns), m.rig)
        t, alignment = frame_times(m.thermal, daq, frames, view)
        yield Sources(daq, frames, t, robot, spindle, {"thermal": alignment})
    finally:
        daq.close()
        if frames is not None:
            frames.close()


def frame_times(tm: ThermalMap, daq: DaqSource, frames: FrameSource, view=lambda: None) -> tuple[np.ndarray, dict]:
    """Capture times [ns] of every frame on the DAQ clock, and how they were found (``view()``: the
    recording's ``ToolView`` or None, asked for only when the offset is estimated)."""
    tb = tm.time
    if tb.kind == "trigger":
        t = trigger_times(daq, tb.channel, tb.threshold)
        record = {"method": "trigger", "channel": tb.channel, "offset_s": 0.0,
                  "uncertainty_s": 1.0 / daq.fs_hz}
    else:
        if tb.kind == "rate":
            t = tb.start_ns + np.round(np.arange(frames.n_frames) * (1e9 / tb.rate_hz)).astype(np.int64)
        else:
            src = tb.file or tm.file
            t = to_ns(read_columns(src, [tb.column])[tb.column], tb.unit)
        if tb.arrival:
            t = t - int(round(float(tm.calibration.get("latency_s", 0.0)) * 1e9))
        t = t + int(round(tb.offset_s * 1e9))
        record = {"method": "declared", "offset_s": tb.offset_s, "uncertainty_s": None}
    what = f"{tb.file or tm.file}: IR frame times"
    if len(t) != frames.n_frames:
        raise DataError(f"{what}: {len(t)} times for {frames.n_frames} frames (one time per frame is needed)")
    d = np.diff(t)
    if len(d) and d.min() <= 0:
        k = int(np.argmin(d))
        raise DataError(f"{what}: timestamps not increasing at frame {k + 1}")
    if tb.kind != "trigger" and tb.clock == "own":
        est = estimate_alignment(daq, frames, t, view())
        t = t + est.offset_ns
        record = est.to_dict() | {"declared_offset_s": tb.offset_s}
    return t.astype(np.int64), record


def trigger_times(daq: DaqSource, channel: str, threshold: float) -> np.ndarray:
    """DAQ-clock times of the rising edges of ``channel`` through ``threshold`` (one per frame)."""
    edges, prev = [], None
    for first in range(0, daq.n_samples, SCAN_BLOCK):
        v = daq.read_values(channel, first, min(SCAN_BLOCK, daq.n_samples - first))
        high = v >= threshold
        before = np.r_[prev if prev is not None else high[0], high[:-1]]
        edges.append(first + np.flatnonzero(high & ~before))
        prev = high[-1] if len(high) else prev
    idx = np.concatenate(edges) if edges else np.empty(0, np.int64)
    return daq.sample_t_ns(idx)


def estimate_alignment(daq: DaqSource, frames: FrameSource, t_own: np.ndarray, view: ToolView | None = None):
    """The onset-of-cutting estimate of the IR clock's offset (``acq.importer.align``), refined at the tool
    tip where ``view`` is given (``acq.importer.align_tool``)."""
    names = [c.name for c in daq.channels]
    idx = np.array([names.index(c) for c in FORCE_CHANNELS[:3]])
    scale = np.array([daq.channels[i].scale for i in idx])
    env_t, env = force_envelope(daq.blocks(SCAN_BLOCK), idx, scale, daq.sample_t_ns, 0.2, daq.fs_hz)
    est = estimate_offset(env_t, env, t_own, hot_spot(frames.frames(), IR_KELVIN_SCALE))
    fit = None if view is None else refine_offset(
        env_t, env, t_own, frames.read, view, (est.force_onset_ns - est.ir_onset_ns) / 1e9,
        est.offset_ns / 1e9, est.force_onset_ns)
    if fit is None:
        return est
    # not judged by the hot spot's physical window: its onset and peak are the whole frame's, which at a
    # cut's start reads warm pixels before the force passes its threshold (a right answer broke it); the
    # uncertainty covers the candidates that fit about as well (at slow feeds they are far apart)
    return judged(est, int(round(fit.offset_s * 1e9)), max(fit.statistical_s, fit.near_s),
                  1e9 / float(np.median(np.diff(t_own))), frames_used=fit.frames_used, source="tool tip",
                  hot_spot_offset_s=est.offset_ns / 1e9, explained=round(fit.explained, 4), near_s=fit.near_s)
