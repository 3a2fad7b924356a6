"""The IR clock's offset from the freshly cut surface at the robot's tool tip, where robot and camera are known.

The onset estimate (``acq.importer.align``) reads the hottest pixels of the whole frame. That point is
not always the fresh surface: after a drop in heating the trail behind the tool is hotter, a splash of
saline covers the spot, and at first the shank hides it. Where the recording has the robot's tool pose
and a pinhole calibration, this refinement reads what the labeller reads instead
(:func:`labeling.fresh_surface_rise`): the hottest pixels of a 3.5 mm region of the cut surface at the
tip, with the labeller's flags for splashes, jumps, frames before the fresh surface shows and frames
after the cut. Which pixels those are depends on the offset itself, so:

1. Candidates every ``CANDIDATE_STEP_S`` over the search window, which starts ``EARLIEST_S`` before the
   onsets' difference (heat is not seen before the burr touches the bone), and the onset estimate's own
   answer where that is inside: for each, the region's rise is read with the frames placed there, and the
   offset within half a step either side (on a ``LOCAL_STEP_S`` grid) that best fits the rise's
   frame-to-frame changes (a non-negative mix of the force envelope's ``TOOL_LAGS_S`` lags) is found.
   The region is read again at each offset found, and the one whose own reading the fit there explains
   best wins (scored on the reading at the candidate instead, a slow development rib chose an answer
   0.7 s off whose own reading the fit explained 3 % of); a candidate that leaves fewer than
   ``MIN_SHARE`` of the most usable frames is not compared (reading the region where the tool is not
   leaves few frames and little to explain).
2. Two finer passes on a 1 ms grid, the region read again at each new answer; a pass is kept only where
   the fit of the region read at its answer explains more (at slow feeds an unchecked pass drifted).
3. The answer's statistical uncertainty is at least half the range of the candidates whose fit leaves
   at most ``NEAR_FACTOR`` times the best one's share of the changes unexplained: where the changes are
   mostly noise, answers far apart fit about as well, and the profile around one of them does not see
   the others.

The envelope's blocks are timed at their last sample, as the onset estimate times them: a discrete lag's
output at a block takes in that block's whole power, whose heat has arrived by the block's end (timed at
their middle, 2.5 ms earlier at 51.2 kS/s, the answers on 17 development ribs of the corrected twin
leaned 2-3 ms earlier, -4 ms above 2 mm/s instead of -2).

Measured on the twin (``bench/align.py``, docs/import.md): it removes the onset estimate's gross
failures (hundreds of ms on some ribs), and at slow feeds (1.5-2 mm/s) the frame-to-frame changes are
mostly noise, so the estimate is weakest there (tens to hundreds of ms on a 12 s cut), and step 3 says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labeling import CameraModel, LabelConfig, fresh_surface_rise
from labeling.labels import FLAG_OK, lag_basis, saline_temp_c

from .align import SEARCH_S, _profile, _search

CANDIDATE_STEP_S = 0.25
#: the grid [s] on which each candidate's best offset within half a step is found (on a 10 ms grid the
#: answers stayed on it: a finer pass is kept only where its new reading is explained better, and a new
#: reading changes the fit by more than a few ms of offset do)
LOCAL_STEP_S = 0.001
#: first-order lags [s] of the envelope whose non-negative mix models the fresh surface's rise, an octave
#: apart up to the bulk's 4 s: its cutting-zone lag follows the tool's travel (0.3-1.2 s at 1.5-5 mm/s on
#: the twin), and three lags (0.3, 1, 4 s, the onset estimate's) fit it with an error of shape that trades
#: against the offset (on 17 development ribs the errors above 2 mm/s leaned -7 ms with them, -4 with these)
TOOL_LAGS_S = (0.2, 0.4, 0.8, 1.6, 4.0)
MIN_SHARE = 0.6
MIN_PAIRS = 20
#: the earliest answer [s], relative to the onsets' difference: heat is not seen before the burr touches
#: the bone, so the whole frame's hot spot rises no earlier than the force does; the margin is for a force
#: that passes its threshold late on a gentle entry. Reading the region a second behind the tool (its
#: warm trail) fits the lag model well at slow feeds: a 1.5 mm/s development rib chose it, 1 s early.
#: (On the twin's development ribs the hot spot rose 25 to 885 ms after the force.)
EARLIEST_S = -0.25
#: candidates whose fit leaves at most this many times the best one's share of the changes unexplained are
#: as good an answer: the reading itself moves the share by about a tenth to a fifth (the region and its
#: flags move with the offset; at slow feeds a few ms moved it from 0.67 to 0.74)
NEAR_FACTOR = 1.25
#: most frames held for the search (30 s at 25 Hz, 74 MB at 256 x 192), from 4 s before the cut's onset as
#: the latest candidate would place them (a baseline before the cut for every candidate)
FRAME_CAP = 750


@dataclass(frozen=True)
class ToolView:
    """What the refinement needs besides the frames: the camera and the robot, on the DAQ clock."""

    camera: CameraModel
    calibration: dict
    robot_t_ns: np.ndarray  # (r,)
    tip_m: np.ndarray  # (r, 3)
    quat_xyzw: np.ndarray  # (r, 4)
    action_t_ns: np.ndarray  # (k,) times the actions took effect
    v_f_mm_s: np.ndarray  # (k,)
    a_p_mm: np.ndarray  # (k,)
    saline_c: float | None = None

    @classmethod
    def of(cls, calibration: dict, width: int, height: int, robot, actions: list[tuple[int, dict]],
           rig: dict) -> "ToolView | None":
        """The view of a recording, or None where it has no pinhole calibration, robot pose or actions."""
        if calibration.get("kind", "pinhole") != "pinhole" or "world_to_camera" not in calibration:
            return None
        if robot is None or len(robot.t_ns) < 2 or not actions:
            return None
        acts = [(t, d) for t, d in actions if d.get("v_f") is not None and d.get("a_p") is not None]
        if not acts:
            return None
        return cls(CameraModel.from_calibration(calibration, width, height), calibration,
                   np.asarray(robot.t_ns), np.asarray(robot.tcp_pos, float), np.asarray(robot.tcp_quat, float),
                   np.array([t for t, _ in acts], np.int64), np.array([d["v_f"] for _, d in acts], float),
                   np.array([d["a_p"] for _, d in acts], float), saline_temp_c(rig or {}))

    def at(self, t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(self.action_t_ns, t_ns, side="right") - 1, 0, len(values) - 1)
        return values[i]


@dataclass(frozen=True)
class ToolFit:
    offset_s: float  # IR time on the DAQ clock = IR time on its own clock + offset
    statistical_s: float  # the profile's half width (delta chi^2 = 1, AR(1)-corrected) [s]
    frames_used: int
    explained: float  # share of the frame-to-frame changes the fit explains (R^2)
    #: half the range of the candidates that fit within ``NEAR_FACTOR`` of the best one, and the answer [s]
    near_s: float = 0.0


def _rise(t_f, frames, view: ToolView, env_t, env, cfg):
    rise, flag, _ = fresh_surface_rise(t_f, frames, view.camera, view.calibration, view.saline_c, view.robot_t_ns,
                                       view.tip_m, view.quat_xyzw, view.at(t_f, view.a_p_mm),
                                       view.at(t_f, view.v_f_mm_s), env_t, env, cfg)
    return rise, flag == FLAG_OK


def _changes(rise, ok):
    """The rise's frame-to-frame changes [K] and which of them join two usable frames."""
    return np.diff(np.where(ok, rise, 0.0)), ok[1:] & ok[:-1]


def refine_offset(env_t: np.ndarray, env: np.ndarray, t_own: np.ndarray, read_frame, view: ToolView,
                  onset_offset_s: float, first_offset_s: float, force_onset_ns: int,
                  search_s: tuple[float, float] = (EARLIEST_S, SEARCH_S[1]),
                  config: LabelConfig = LabelConfig()) -> ToolFit | None:
    """The offset [s] of the frames (own-clock times ``t_own``, ``read_frame(i)``) against the envelope
    (``env_t`` block ends, ``env`` F_rms [N]), searched over
    ``onset_offset_s`` (the onsets' difference) + ``search_s`` and at ``first_offset_s`` (the onset
    estimate's answer) where that is inside; None when no candidate leaves ``MIN_PAIRS`` usable frame
    pairs."""
    basis = lag_basis(env, float(np.median(np.diff(env_t))) / 1e9, TOOL_LAGS_S)
    start = force_onset_ns - int((4.0 + search_s[1]) * 1e9)
    i0 = int(np.searchsorted(t_own + int(first_offset_s * 1e9), start))
    i1 = min(len(t_own), i0 + FRAME_CAP)
    frames = [read_frame(i) for i in range(i0, i1)]
    t_own = t_own[i0:i1]
    earliest = onset_offset_s + search_s[0]

    def read(offset_s):
        t_f = t_own + int(round(offset_s * 1e9))
        return (t_f, *_changes(*_rise(t_f, frames, view, env_t, env, config)))

    half = CANDIDATE_STEP_S / 2 + 0.02
    local = np.arange(-half, half + 1e-9, LOCAL_STEP_S)
    cands = list(onset_offset_s + np.arange(search_s[0], search_s[1] + 1e-9, CANDIDATE_STEP_S))
    cands += [first_offset_s] if first_offset_s >= earliest else []
    found = []  # each candidate's best offset within half a step, for the region read at the candidate
    for c in cands:
        t_f, dy, pair = read(c)
        if pair.sum() < MIN_PAIRS:
            continue
        grid = local[c + local >= earliest]
        found.append(c + float(grid[int(np.argmin(_profile(grid, t_f, dy, pair, env_t, basis)))]))
    rows = []  # (unexplained share, offset [s], usable pairs, reading): the region read at the offset found
    for off in found:
        t_f, dy, pair = read(off)
        if pair.sum() >= MIN_PAIRS:
            rows.append((_unexplained(t_f, dy, pair, env_t, basis), off, int(pair.sum()), (t_f, dy, pair)))
    if not rows:
        return None
    most = max(r[2] for r in rows)
    rows = [r for r in rows if r[2] >= MIN_SHARE * most]
    best = min(rows, key=lambda r: r[0])
    share, offset, used, (t_f, dy, pair) = best
    unc = 0.0
    for _ in range(2):  # a pass is kept only where the region read at its answer is explained better
        if pair.sum() < MIN_PAIRS:
            break
        g, unc = _search(np.arange(-0.03, 0.03 + 1e-9, 0.005), 1e-3, t_f, dy, env_t, basis, pair)
        new = max(offset + g, earliest)
        t_n, dy_n, pair_n = read(new)
        share_n = _unexplained(t_n, dy_n, pair_n, env_t, basis) if pair_n.sum() >= MIN_PAIRS else np.inf
        if share_n > share:
            break
        offset, share, used, t_f, dy, pair = new, share_n, int(pair_n.sum()), t_n, dy_n, pair_n
    near = [r[1] for r in rows if r[0] <= best[0] * NEAR_FACTOR] + [offset]
    return ToolFit(offset, unc, used, 1.0 - share, (max(near) - min(near)) / 2)


def _unexplained(t_f, dy, pair, env_t, basis) -> float:
    """The share of the changes ``dy`` (on ``pair``) the fit at the frames' own times leaves unexplained."""
    return float(_profile(np.zeros(1), t_f, dy, pair, env_t, basis)[0]) / _spread(dy[pair])


def _spread(dy: np.ndarray) -> float:
    return float(np.sum((dy - dy.mean()) ** 2)) + 1e-18
