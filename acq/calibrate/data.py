"""What the calibration reads from one session: the path and actions it ran, and its measured traces.

Measured: F_rms per feature window (``features.force.f_rms`` on the tared force table, the windows of
``features.FeatureSpec``) and the temperature-rise labels of the IR frames (``labeling.label_session``).
Recorded kinematics: the tip path (robot table) and the spindle speed, resampled onto the twin's 10 ms tick
grid from the DAQ's first sample. The removal map is replayed once per session on that path
(``twin.response.replay_path``): it depends on the specimen's geometry, not on the fitted constants.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas import open_session
from schemas.errors import DataError
from twin.response import PathKinematics, replay_path
from twin.specimen import Specimen
from twin.thermal import irrigation_attenuation

#: the twin's tick [s]: the model runs on this grid
TICK_S = 0.01
#: tip travel per tick below which the tool is held, not fed [mm] (0.1 mm/s), and the longest exit [s]
MOVING_MM_PER_TICK = 0.001
MAX_LEAVING_S = 2.0
#: default origin of the bone frame in the robot base frame [m] (the twin rig's)
DEFAULT_ORIGIN_M = (0.62, 0.0, 0.25)


@dataclass(frozen=True)
class SessionTrace:
    """One session, ready for the model.

    Attributes
    ----------
    session_id, specimen_id : str
    transect : int or None
        The twin transect the session cut (None: not a twin session; the specimen mean is used).
    tip_mm : array (m, 3)
        Tip path per tick in the bone frame [mm].
    n_rpm : array (m,)
        Measured spindle speed per tick [rpm].
    win_ticks : array (k, 2) int
        First and end (exclusive) tick of each feature window.
    f_rms : array (k,)
        Measured F_rms per window [N].
    label_tick : array (j,)
        Recorded time of each good IR label in ticks (fractional): the camera's configured latency is taken
        off, the rest of its latency is fitted (``ir_latency_s``) for all sessions at once. The labels
        taken while the burr leaves the bone are left out (:func:`_leaving`).
    dT : array (j,)
        The labels' temperature rise [K].
    irrigation_scale : float
        c_irr of the rig at its set flow (1 dry).
    tool_wear_mm3 : float
        Volume the burr had removed before the session [mm^3].
    burr_wear : bool
        Whether the burr wears (the twin's profile says; True for a real rig).
    air_noise_var : array (3,) or None
        Per-channel variance [N^2] of the force with the tool in air before the cut (window means removed).
    cutter_radius_mm, flutes : float, int
    """

    session_id: str
    specimen_id: str
    transect: int | None
    tip_mm: np.ndarray
    n_rpm: np.ndarray
    win_ticks: np.ndarray
    f_rms: np.ndarray
    label_tick: np.ndarray
    dT: np.ndarray
    irrigation_scale: float
    tool_wear_mm3: float
    burr_wear: bool
    air_noise_var: np.ndarray | None
    cutter_radius_mm: float = 2.0
    flutes: int = 2
    labels_left_out: int = 0  # good labels taken while the burr left the bone (:func:`_leaving`)

    def replay(self, spec: Specimen) -> PathKinematics:
        """The removal map of ``spec`` replayed along this session's path."""
        return replay_path(spec, self.tip_mm, self.n_rpm, TICK_S, self.cutter_radius_mm)


def load_trace(folder: str | Path) -> SessionTrace:
    """Read one session folder into a :class:`SessionTrace`; ``DataError`` names what is missing."""
    from features import FeatureSpec
    from features.force import f_rms
    from labeling import LabelConfig, label_session

    try:
        s = open_session(folder)
    except Exception as exc:  # the reader raises its own format errors; all mean "not a session"
        raise DataError(f"{folder}: not a readable session ({exc})") from None
    m = s.manifest
    rig = m.rig or {}
    twin = rig.get("twin") or {}
    fs = float(m.devices["daq"]["fs_hz"])
    t0 = int(m.devices["daq"].get("t_first_ns") or s.force["t_ns"][0])
    force = s.force.select(["fx", "fy", "fz"]).to_numpy().astype(np.float64)
    spec = FeatureSpec(fs_daq=int(round(fs)))
    n_win = spec.n_windows(len(force))
    if n_win < 2 or s.robot.height < 2:
        raise DataError(f"{folder}: too short for a calibration ({n_win} feature windows)")
    starts = np.arange(n_win) * spec.hop_samples
    idx = starts[:, None] + np.arange(spec.window_samples)[None, :]
    f_win = f_rms(force[idx])
    spt = fs * TICK_S
    win_ticks = np.stack([np.round(starts / spt), np.round((starts + spec.window_samples) / spt)], 1).astype(int)
    m_ticks = int(np.ceil(len(force) / spt))
    tip, n = _kinematics(s, t0, m_ticks, twin)
    lab = label_session(s).frames.filter(label_ok=True)
    label_tick = (lab["t_ns_recorded"].to_numpy() - t0) / (TICK_S * 1e9)
    radius = float(twin.get("cutter_radius_mm", 2.0))
    keep = ~_leaving(label_tick, f_win, win_ticks, tip, radius, LabelConfig().cutting_force_n)
    lab, label_tick = lab.filter(keep), label_tick[keep]
    return SessionTrace(
        session_id=m.session_id, specimen_id=m.specimen["id"],
        transect=m.specimen.get("transect") if rig.get("name") == "twin" else None,
        tip_mm=tip, n_rpm=n, win_ticks=win_ticks, f_rms=f_win, label_tick=label_tick,
        dT=lab["dT_label"].to_numpy().astype(float), irrigation_scale=_irrigation(twin),
        tool_wear_mm3=float((m.protocol.get("tool") or {}).get("removed_mm3_at_start") or 0.0),
        burr_wear=bool((rig.get("profile") or {}).get("burr_wear", rig.get("name") != "twin")),
        air_noise_var=_air_noise(force, f_win, spec.window_samples, spec.hop_samples),
        cutter_radius_mm=radius, flutes=int(twin.get("flutes", 2)), labels_left_out=int((~keep).sum()))


def _kinematics(s, t0: int, m_ticks: int, twin: dict) -> tuple[np.ndarray, np.ndarray]:
    """Tip [mm, bone frame] and spindle speed [rpm] on the tick grid t0 + i dt."""
    robot = s.robot.sort("t_ns")
    rt = robot["t_ns"].to_numpy()
    dt_ns = TICK_S * 1e9
    delay = float(np.median((rt - t0) % dt_ns))  # the robot's stamp within its tick (receive delay)
    grid = t0 + np.arange(m_ticks) * dt_ns + delay
    pos = robot.select(["x", "y", "z"]).to_numpy()
    origin = np.asarray(twin.get("workpiece_origin_m", DEFAULT_ORIGIN_M), dtype=float)
    tip = np.stack([np.interp(grid, rt, pos[:, j]) for j in range(3)], 1)
    tip = (tip - origin) * 1e3
    sp = s.spindle.sort("t_ns")
    n = np.interp(grid, sp["t_ns"].to_numpy(), sp["n_meas"].to_numpy())
    return tip, n


def _irrigation(twin: dict) -> float:
    if not twin.get("irrigation", True):
        return 1.0
    return float(irrigation_attenuation(float(twin.get("irrigation_flow_ml_min", 20.0)),
                                        float(twin.get("irrigation_attenuation", 0.35))))


def _leaving(label_tick: np.ndarray, f_win: np.ndarray, win_ticks: np.ndarray, tip_mm: np.ndarray,
             radius_mm: float, cutting_force_n: float) -> np.ndarray:
    """The labels taken while the burr leaves the bone: within ``radius_mm`` of travel of each cut's end
    (the last F_rms window above the labeller's cutting level ``cutting_force_n`` [N] and 5x the air level;
    either side, as a window blurs where the end is). The heat
    input then falls faster than the surface just cut cools, so the hottest visible point is that trail,
    not the fresh surface whose rise the model gives.
    """
    level = max(cutting_force_n, _air_level(f_win))
    cutting = f_win > level
    edge = np.flatnonzero(np.diff(cutting.astype(int)))
    out = np.zeros(len(label_tick), bool)
    step = np.linalg.norm(np.diff(tip_mm, axis=0), axis=1)
    for i in edge[~cutting[edge + 1]]:  # the last window above the air level
        start = edge[(edge < i) & cutting[edge + 1]]
        lo, end = int(win_ticks[start[-1] + 1, 0]) if len(start) else 0, int(win_ticks[i, 1])
        moving = step[lo:end][step[lo:end] > MOVING_MM_PER_TICK]  # the feed over the cut, holds left out
        if not len(moving):
            continue
        span = min(radius_mm / (float(np.median(moving)) / TICK_S), MAX_LEAVING_S) / TICK_S
        out |= (label_tick >= end - span) & (label_tick <= end + span)
    return out


def _air_level(f_win: np.ndarray) -> float:
    """Five times the median F_rms [N] of the first tenth of the windows (the tool in air)."""
    return 5 * float(np.median(f_win[: max(1, len(f_win) // 10)]))


def _air_noise(force: np.ndarray, f_win: np.ndarray, win: int, hop: int) -> np.ndarray | None:
    """Per-channel force variance [N^2] over the quiet windows before the cut (each window's mean removed)."""
    quiet = f_win < max(0.5, _air_level(f_win))
    first_cut = int(np.argmin(quiet)) if not quiet.all() else len(quiet)
    k = np.arange(first_cut)
    if k.size < 3:
        return None
    seg = np.stack([force[i * hop:i * hop + win] for i in k])
    return (seg - seg.mean(axis=1, keepdims=True)).var(axis=1).mean(axis=0)
