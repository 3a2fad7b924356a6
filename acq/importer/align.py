"""Offset between the force and the IR clocks when they share none: from the onset of cutting.

This module reads the whole frame's hot spot; where the recording has the robot's tool pose and a pinhole
calibration, ``acq.importer.align_tool`` then refines its answer at the tool tip, with the labeller's
region of the fresh surface.

In the spirit of the labeller's latency estimate (``labeling.labels.estimate_latency``): the IR hot spot
(mean of the hottest pixels of each frame, minus its pre-cut level) is modelled as a combination with
non-negative weights of first-order lags (0.3, 1 and 4 s: bone's fast and slow heating) of the force
envelope (RMS of the force magnitude over 256-sample blocks) at ``t + offset``. The weights are kept
non-negative because heat is a sum of positive responses to the cutting; free signs let a fast lag minus
a slow one mimic a shift in time (on 17 development ribs, the tool tip's errors above 2 mm/s leaned
+9 ms with free signs and +5 ms without; with six lags and free signs, +22 ms).

1. A coarse offset lines up the two onsets: the force rises above its noise; the hot spot rises above
   its noise and stays up for most of a second (a warm shank crossing the view is not a cut).
2. That difference carries the hot spot's delay behind the force: at first the cut surface is in the
   shank's shadow and the hottest visible point is not yet the fresh surface (the labeller leaves out
   the first 4 mm of travel for the same reason). Measured on the twin, 0.1-0.8 s at 1.5-5 mm/s.
3. The fit of the frame-to-frame differences from ``settle_s`` after the force onset to the end, where
   the fresh surface is in view, corrects it: the offset on a 5 ms grid over ``search_s``, refined on a
   1 ms grid, twice (the second pass without the frame pairs the first could not explain).

4. Two facts of physics bound the answer: heat is not seen before the burr touches the bone (the hot
   spot rises no earlier than one frame before the force), and once the burr has left it nothing heats
   (the hot spot's peak comes no later than one frame after the force has ended, for a cut that ends
   with cooling in the recording). A fit outside that window has most likely fitted the wrong thing (on
   the twin, a ragged exit or a splash covering the spot); it is kept, but flagged (``consistent`` False)
   and its uncertainty widened to reach the far edge of the window. It is not moved into the window: on a
   rig, a retract that uncovers the contact zone can put the hot spot's peak after the force's end, and a
   right fit must not be pushed off by that rule.

The uncertainty is the half width of the offsets whose residual is within one noise variance of the
best (a profile likelihood, delta chi^2 = 1; the variance scaled up by (1 + rho) / (1 - rho) for
residuals with lag-one correlation rho > 0), on both grids, at least the 1 ms step. It is statistical:
inside the window it does not see a model that fits a wrong offset well (tens of ms on some ribs of
``bench/align.py``, docs/import.md); on a slow feed (1.5 mm/s), where the hot spot lags the truth for
seconds, it grows to hundreds of ms. The reported ``uncertainty_s`` adds half a frame period to it in
quadrature (20 ms at 25 Hz): the frames sample the hot spot once each, and the lag model's shape is only
approximate, so on the twin's ribs estimates that fit well still miss by a few ms up to tens of ms
(``statistical_s`` keeps the profile's part alone).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Iterable, Iterator

import numpy as np
from scipy.optimize import nnls

from labeling.labels import HEAT_LAGS_S, lag_basis
from schemas.errors import DataError

HOP = 256
TOP_K = 5
#: offsets searched [s] (relative to the onsets' difference; positive: the IR later)
SEARCH_S = (-0.5, 3.0)
#: an estimate less certain than this [s] is weak: one hop of the features' windows (``FeatureSpec.hop_s``),
#: so its labels may sit a window off the features they are paired with
WEAK_S = 0.05


@dataclass(frozen=True)
class Alignment:
    """IR time on the DAQ clock = IR time on its own clock + ``offset_ns``; ``uncertainty_s`` one sigma."""

    offset_ns: int
    uncertainty_s: float
    force_onset_ns: int
    ir_onset_ns: int
    frames_used: int
    statistical_s: float = 0.0  # the profile likelihood's part of the uncertainty [s]
    consistent: bool = True  # False: the best fit broke the physical window (module doc)
    window_s: tuple[float, float] = (float("-inf"), float("inf"))  # offsets the physics allows [s]
    unwidened_s: float | None = None  # the uncertainty before the window widened it (when it did) [s]
    #: where it came from: the hot spot of the whole frame, or the fresh surface at the tool tip
    #: (``acq.importer.align_tool``), which then keeps the hot spot's answer in ``hot_spot_offset_s``
    source: str = "hot spot"
    hot_spot_offset_s: float | None = None
    explained: float | None = None  # the tool fit's share of the rise's frame-to-frame changes (R^2)
    #: half the range of the tool fit's candidates that fit about as well as the best (``statistical_s`` is
    #: at least this) [s]
    near_s: float | None = None

    def to_dict(self) -> dict:
        how = ("refined by a fit after the cut settles" if self.source == "hot spot" else
               "refined by the fresh surface at the robot's tool tip, the labeller's region")
        out = {"method": f"onset of cutting (force rise vs IR hot spot, {how})", "source": self.source,
               "offset_s": self.offset_ns / 1e9, "uncertainty_s": self.uncertainty_s,
               "force_onset_ns": self.force_onset_ns, "ir_onset_own_clock_ns": self.ir_onset_ns,
               "frames_used": self.frames_used, "statistical_uncertainty_s": self.statistical_s,
               "consistent": self.consistent, "weak": bool(self.uncertainty_s > WEAK_S),
               "window_s": [v if np.isfinite(v) else None for v in self.window_s]}
        if self.source != "hot spot":
            out["hot_spot_offset_s"], out["explained"] = self.hot_spot_offset_s, self.explained
            out["near_candidates_s"] = self.near_s
        if not self.consistent:
            out["unwidened_uncertainty_s"] = self.unwidened_s
            out["note"] = ("the best fit put the hot spot before the force or its peak after the cut; its "
                           "uncertainty is widened to the far edge of the window the physics allows")
        return out


def force_envelope(blocks: Iterable[tuple[int, np.ndarray]], fxyz_idx: np.ndarray, scale: np.ndarray, t_of,
                   zero_s: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns of each block end, F_rms [N]) over ``HOP`` samples of the force magnitude, the mean of the
    first ``zero_s`` seconds taken out (the tool in air), from DAQ ``(first_index, codes)`` blocks;
    ``fxyz_idx`` are the columns of fx, fy, fz and ``scale`` their N per code."""
    t_out, e_out, zero, rest = [], [], None, np.empty((0, 3))
    n_zero = max(HOP, int(zero_s * fs))
    for first, codes in blocks:
        f = np.concatenate([rest, codes[:, fxyz_idx].astype(np.float64) * scale])
        start = first - len(rest)
        if zero is None:
            zero = f[:n_zero].mean(axis=0)
        n = (len(f) // HOP) * HOP
        g = f[:n] - zero
        e_out.append(np.sqrt(np.einsum("ij,ij->i", g, g).reshape(-1, HOP).mean(axis=1)))
        t_out.append(t_of(start + np.arange(HOP - 1, n, HOP)))
        rest = f[n:]
    if not t_out:
        raise DataError("no DAQ samples to align with")
    return np.concatenate(t_out), np.concatenate(e_out)


def hot_spot(frames: Iterator[np.ndarray], raw_per_kelvin: float) -> np.ndarray:
    """Mean of the ``TOP_K`` hottest pixels of each frame [K]."""
    out = []
    for fr in frames:
        flat = fr.ravel()
        out.append(np.partition(flat, flat.size - TOP_K)[-TOP_K:].astype(np.float64).mean() / raw_per_kelvin)
    return np.asarray(out)


def _above(values: np.ndarray, floor: float, n_pre: int) -> tuple[np.ndarray, float]:
    """(where ``values`` are above their pre-cut level by ``floor`` and 6 noise sigmas, that threshold)."""
    base = np.median(values[:n_pre])
    noise = 1.4826 * np.median(np.abs(values[:n_pre] - base)) + 1e-12
    thr = max(floor, 6 * noise)
    return values - base > thr, thr


def _onset(values: np.ndarray, floor: float, n_pre: int, hold_samples: int = 1) -> int | None:
    """First index above the pre-cut level by ``floor`` and 6 noise sigmas that stays above on at least
    80 % of the ``hold_samples`` from it and is still rising by as much ``hold_samples`` later (a cut's
    hot spot grows; a warm shank crossing the view gives a step that does not)."""
    above, thr = _above(values, floor, n_pre)
    hold = min(hold_samples, len(values))
    if hold > 1:
        share = np.convolve(above.astype(float), np.ones(hold), "full")[hold - 1:] / hold
        ahead = np.r_[values[hold:], np.full(hold, values[-1])]
        above &= (share >= 0.8) & (ahead - values > thr)
    return int(np.argmax(above)) if above.any() else None


def physical_window(env_t: np.ndarray, env_above: np.ndarray, ir_t: np.ndarray, hot: np.ndarray, i_force: int,
                    i_hot: int, fps: float) -> tuple[float, float]:
    """Offsets [s] (added to the IR times ``ir_t`` already on the DAQ clock by the onset difference) that
    the physics allows: the hot spot's onset no earlier than one frame before the force's; its peak no
    later than one frame after the force's last sample above the cutting level, when the cut ended at
    least a second before the envelope does and the peak is followed by a second of frames (else the
    upper side is open)."""
    frame = 1.0 / fps
    lo = (float(env_t[i_force]) - float(ir_t[i_hot])) / 1e9 - frame
    i_end = int(np.flatnonzero(env_above)[-1])
    block_s = float(np.median(np.diff(env_t))) / 1e9
    i_peak = int(np.argmax(hot))
    ended = (env_t[-1] - env_t[i_end]) / 1e9 >= 1.0 and len(hot) - 1 - i_peak >= fps
    hi = (float(env_t[i_end]) - float(ir_t[i_peak])) / 1e9 + frame + block_s if ended else float("inf")
    return lo, hi


def _design(t_ns: np.ndarray, env_t: np.ndarray, basis: list[np.ndarray]) -> np.ndarray:
    x0 = env_t[0]
    X = np.stack([np.interp((t_ns - x0) / 1e9, (env_t - x0) / 1e9, b) for b in basis], axis=1)
    return np.diff(X, axis=0)


def _fit(t_ns, dy, keep, env_t, basis) -> np.ndarray:
    """The model's frame-to-frame differences at ``t_ns``, fitted to ``dy`` on ``keep`` with weights >= 0:
    heat is a sum of lagged responses to the cutting, none of them negative (with free signs, a difference
    of a fast and a slow lag mimics a shift in time, and the offset and the lags' shape trade off)."""
    X = _design(t_ns, env_t, basis)
    coef, _ = nnls(X[keep], dy[keep])
    return X @ coef


def _profile(grid, t_ns, dy, keep, env_t, basis) -> np.ndarray:
    """Residual sum of squares of the fit for each offset on ``grid`` [s]."""
    out = np.empty(len(grid))
    for j, g in enumerate(grid):
        out[j] = float(np.sum((_fit(t_ns + g * 1e9, dy, keep, env_t, basis) - dy)[keep] ** 2))
    return out


def _search(coarse_grid, step_s, t_ns, dy, env_t, basis, usable=None) -> tuple[float, float]:
    """(best offset [s], its profile half width [s]) on ``coarse_grid``, refined on a ``step_s`` grid around
    its minimum, over the frame pairs ``usable`` (all when None); a second pass drops the pairs the first
    could not explain (splashes)."""
    coarse_step = float(coarse_grid[1] - coarse_grid[0]) if len(coarse_grid) > 1 else step_s
    usable = np.ones(len(dy), bool) if usable is None else usable
    keep = usable
    for last in (False, True):
        res_c = _profile(coarse_grid, t_ns, dy, keep, env_t, basis)
        centre = coarse_grid[int(np.argmin(res_c))]
        grid = np.arange(centre - 2 * coarse_step, centre + 2 * coarse_step + step_s / 2, step_s)
        res = _profile(grid, t_ns, dy, keep, env_t, basis)
        best = int(np.argmin(res))
        r = dy - _fit(t_ns + grid[best] * 1e9, dy, keep, env_t, basis)
        if not last:
            keep = usable & (np.abs(r) <= 4 * 1.4826 * np.median(np.abs(r[usable])) + 1e-9)
    sigma2 = res[best] / max(1, int(keep.sum()) - len(basis))  # on the pairs the profile was made of
    r = r[keep]
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if len(r) > 2 and np.std(r) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.9) if np.isfinite(rho) else 0.0
    sigma2 = max(sigma2, 1e-18) * (1 + rho) / (1 - rho)  # fewer independent pairs (AR(1) residuals)
    inside = np.r_[grid[res <= res[best] + sigma2], coarse_grid[res_c <= res[best] + sigma2], grid[best]]
    return float(grid[best]), max(step_s, float(inside.max() - inside.min()) / 2)


def estimate_offset(env_t: np.ndarray, env: np.ndarray, ir_t_own: np.ndarray, hot: np.ndarray, *,
                    search_s: tuple[float, float] = SEARCH_S, settle_s: float = 2.5, step_s: float = 1e-3,
                    coarse_step_s: float = 5e-3, force_floor_n: float = 1.0,
                    hot_floor_k: float = 0.5) -> Alignment:
    """The offset [ns] that puts IR frames (own clock ``ir_t_own``) on the DAQ clock of the envelope.

    Onsets: the envelope above ``force_floor_n`` [N] and 6 noise sigmas; the hot spot above
    ``hot_floor_k`` [K] and 6 sigmas for most of a second. The onset difference is then corrected by
    the offset in ``search_s`` [s] (positive: the IR later; the hot spot appears after the force rises,
    once the cut surface is out of the shank's shadow) that best fits the frames from ``settle_s`` after
    the force onset to the end, where the hottest visible point is the fresh cut surface. Raises
    DataError when either stream shows no onset of cutting or too few frames follow it.
    """
    if not search_s[0] < search_s[1]:
        raise ValueError(f"search_s must be (low, high) with low < high, got {search_s}")
    fps = 1e9 / float(np.median(np.diff(ir_t_own))) if len(ir_t_own) > 1 else 1.0
    n_pre = max(4, len(env) // 20)
    i_f = _onset(env, force_floor_n, n_pre)
    i_h = _onset(hot, hot_floor_k, max(3, min(len(hot) // 10, 25)), hold_samples=max(1, int(round(fps))))
    if i_f is None or i_h is None:
        which = "force" if i_f is None else "IR hot spot"
        raise DataError(f"cannot align force and IR: no onset of cutting in the {which}; declare the offset "
                        "([thermal.time] clock = 'shared', offset_s) or a trigger channel")
    coarse = int(env_t[i_f]) - int(ir_t_own[i_h])
    basis = lag_basis(env, float(np.median(np.diff(env_t))) / 1e9, HEAT_LAGS_S)
    use = (ir_t_own + coarse - env_t[i_f]) / 1e9 >= settle_s
    t_use, dy = ir_t_own[use], np.diff(hot[use])
    if len(dy) < 10:
        raise DataError(f"cannot align force and IR: fewer than 10 frames from {settle_s:g} s after the onset "
                        "of cutting (a longer recording, or declare the offset or a trigger channel)")
    coarse_grid = np.arange(search_s[0], search_s[1] + coarse_step_s / 2, coarse_step_s)
    best, unc = _search(coarse_grid, step_s, t_use + coarse, dy, env_t, basis)
    lo, hi = physical_window(env_t, _above(env, force_floor_n, n_pre)[0], ir_t_own + coarse, hot, i_f, i_h, fps)
    c = coarse / 1e9
    return judged(Alignment(0, 0.0, int(env_t[i_f]), int(ir_t_own[i_h]), int(use.sum())),
                  coarse + int(round(best * 1e9)), unc, fps, window=(lo + c, hi + c),
                  search=(c + search_s[0], c + search_s[1]))


def judged(base: Alignment, offset_ns: int, statistical_s: float, fps: float,
           window: tuple[float, float] | None = None, search: tuple[float, float] | None = None,
           **fields) -> Alignment:
    """``base`` with the offset [ns] and its uncertainty (``statistical_s`` and half a frame period in
    quadrature), judged by the physical ``window`` (module doc, step 4; None: not judged) within the
    offsets ``search`` searched, both [s] on the DAQ clock."""
    best = offset_ns / 1e9
    window = window or (float("-inf"), float("inf"))
    consistent = window[0] <= best <= window[1]
    total = float(np.hypot(statistical_s, 0.5 / fps))  # the frames' resolution (module doc)
    unwidened = None
    if not consistent:  # the whole window (within the search) inside one uncertainty of the estimate
        far = max(abs(best - max(window[0], search[0])), abs(min(window[1], search[1]) - best))
        unwidened, total = total, max(total, far)
    return replace(base, offset_ns=int(offset_ns), uncertainty_s=total, statistical_s=float(statistical_s),
                   consistent=consistent, window_s=window, unwidened_s=unwidened, **fields)
