"""IR frames -> temperature-rise labels of the freshly cut surface, with quality flags.

Per frame: raw pixels -> deg C (``radiometry``); the tool tip (robot stream, at the surface height
``z_tip + a_p``) is projected into the image with the camera's calibration (``camera``); the region is
the disc of ``region_radius_mm`` around it, less the cutter shank's silhouette. The rise is the mean of
the ``top_k`` hottest region pixels (the freshly exposed surface is the hottest visible point) minus the
baseline, the median region temperature over the frames before the cut. Frames are flagged instead of
labelled when

* ``out_of_view``: the region is not in the image, or the shank hides most of it;
* ``occluded``: irrigation saline covers part of the region (a filled blob at the saline's temperature);
* ``implausible``: the rise is outside ``plausible_k``;
* ``jump``: the rise fell faster than any cooling of bone can make it (``max_cooling_per_s``);
* ``not_cutting``: the tool has left the bone (no fresh surface is being made);
* ``not_exposed``: the cut has just begun and the cutter still covers the surface it made;
* ``no_baseline``: no pre-cut frame to take the baseline from.

The camera's latency left after its configured value is estimated by fitting the rise to a first-order
lag model of the cutting power over a grid of delays (``estimate_latency``); label times are compensated by
it. ``labels_at`` resamples to feature windows without looking past each window's end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl
from scipy.ndimage import binary_erosion
from scipy.optimize import nnls
from scipy.signal import lfilter

from schemas.align import asof

from .camera import CameraModel
from .radiometry import raw_to_celsius

FLAG_OK = "ok"


@dataclass(frozen=True)
class LabelConfig:
    region_radius_mm: float = 3.5
    top_k: int = 5
    shank_radius_mm: float = 2.6  # the cutter shank plus a margin
    shank_length_mm: float = 25.0
    min_visible_px: int = 12
    saline_tolerance_k: float = 0.2  # 4 x the camera's NETD
    saline_core_px: int = 20
    saline_region_fraction: float = 0.15  # or this much of the visible region reads the saline
    saline_search_mm: float = 9.0
    plausible_k: tuple[float, float] = (-3.0, 150.0)
    max_cooling_per_s: float = 1.5  # fraction of the rise lost per second, well above bone's ~0.8
    jump_floor_k: float = 1.0
    exposed_after_mm: float = 4.0  # travel after a cut onset before fresh surface is in view
    cutting_force_n: float = 1.0  # F_rms above this (and above the pre-cut noise) means cutting
    latency_grid_s: tuple[float, float, float] = (-0.1, 0.3, 0.002)
    stale_s: float = 0.1  # a window further than this from its last frame gets no label


@dataclass
class SessionLabels:
    frames: pl.DataFrame  # t_ns (compensated), t_ns_recorded, rise_k, dT_label, label_ok, label_flag
    latency_s: float
    baseline_c: float


def _quat_to_axis(q: np.ndarray) -> np.ndarray:
    """Tool z axis (columns of R) for quaternions (n, 4) xyzw."""
    x, y, z, w = q.T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)


def _interp_rows(t_src, values, t):
    return np.stack([np.interp(t, t_src, values[:, j]) for j in range(values.shape[1])], axis=1)


def force_envelope(force_t_ns: np.ndarray, force: np.ndarray, hop: int = 256,
                   zero_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """RMS of the force magnitude over blocks of ``hop`` samples: (t_ns of block end, F_rms [N]).

    The dynamometer's offset is taken out first: the per-axis mean of the first ``zero_s`` seconds
    (the tool is in air then), as a charge amplifier is zeroed before a cut.
    """
    n = (len(force) // hop) * hop
    n0 = max(1, min(n, int(zero_s * 1e9 / max(1.0, np.median(np.diff(force_t_ns[:1000]))))))
    f = force[:n, :3] - force[:n0, :3].mean(axis=0)
    mag2 = np.einsum("ij,ij->i", f, f).reshape(-1, hop)
    return force_t_ns[hop - 1:n:hop], np.sqrt(mag2.mean(axis=1))


def label_session(session, config: LabelConfig = LabelConfig()) -> SessionLabels:
    """Labels for every IR frame of a session (``schemas.Session``)."""
    m = session.manifest
    cam_dev = m.devices["thermal_camera"]
    cal = cam_dev["calibration"]
    cam = CameraModel.from_calibration(cal, cam_dev["width"], cam_dev["height"])
    robot = session.robot.sort("t_ns")
    acts = session.actions().sort("t_ns")
    frames_t = session.ir["t_ns"].to_numpy()
    at_frames = lambda k: asof(acts["t_ns"].to_numpy(), acts[k].to_numpy(), frames_t, float(acts[k][0]))  # noqa: E731
    ft = session.force["t_ns"].to_numpy()
    env_t, env = force_envelope(ft, session.force.select(["fx", "fy", "fz"]).to_numpy())
    rise, flag, baseline = fresh_surface_rise(
        frames_t, (raw for _, raw in session.iter_ir_frames()), cam, cal, _saline_temp_c(m),
        robot["t_ns"].to_numpy(), robot.select(["x", "y", "z"]).to_numpy(),
        robot.select(["qx", "qy", "qz", "qw"]).to_numpy(), at_frames("a_p"), at_frames("v_f"), env_t, env, config)
    ok = flag == FLAG_OK
    sp = session.spindle.sort("t_ns")
    power = env * np.interp(env_t, sp["t_ns"].to_numpy(), sp["n_meas"].to_numpy()) / 1e4
    cut = env > cutting_level(env, config)
    latency = estimate_latency(frames_t, np.nan_to_num(rise), ok, env_t, power, config) if cut.any() else 0.0
    t_comp = frames_t - int(round(latency * 1e9))
    frames = pl.DataFrame({"t_ns": t_comp, "t_ns_recorded": frames_t, "rise_k": rise,
                           "dT_label": np.where(ok, rise, np.nan), "label_ok": ok,
                           "label_flag": flag.astype(str)})
    return SessionLabels(frames, float(latency), baseline)


def cutting_level(env: np.ndarray, config: LabelConfig = LabelConfig()) -> float:
    """F_rms [N] above which the burr is cutting: ``config.cutting_force_n``, or five times the median of the
    envelope's first twentieth (the tool in air) where that is higher."""
    return max(config.cutting_force_n, 5 * float(np.median(env[: max(1, len(env) // 20)])))


def fresh_surface_rise(frames_t, frames, cam: CameraModel, cal: dict, saline_c: float | None, robot_t, tip, quat,
                       a_p_mm, v_f_mm_s, env_t, env, config: LabelConfig = LabelConfig()):
    """Rise [K] of the freshly cut surface next to the tool in each IR frame, and why a frame is no label.

    Parameters
    ----------
    frames_t : (n,) int64
        Frame times [ns] on the clock of ``robot_t`` and ``env_t``.
    frames : iterable of (H, W) uint16
        The raw frames (Kelvin x ``raw_per_kelvin``), in order.
    cam, cal : CameraModel, dict
        The camera model and its calibration (``emissivity``, ``reflected_temp_k``, ``raw_per_kelvin``).
    saline_c : float or None
        The irrigation saline's temperature [C] (a splash reads it), None when not irrigated.
    robot_t, tip, quat : (r,) int64, (r, 3), (r, 4)
        Robot state times [ns], tool tip [m] and orientation (xyzw) in the camera's world frame.
    a_p_mm, v_f_mm_s : (n,)
        Depth of cut [mm] and feed [mm/s] in force at each frame.
    env_t, env : (e,)
        Block times [ns] and F_rms [N] of the force envelope (:func:`force_envelope`).

    Returns
    -------
    rise : (n,) float
        Hottest-k mean of the region minus the pre-cut baseline [K] (NaN where there is no region).
    flag : (n,) object
        ``FLAG_OK`` or the reason the frame is no label.
    baseline : float
        The region's median before the first cut [C].
    """
    eps = float(cal.get("emissivity", 0.95))
    t_refl = float(cal.get("reflected_temp_k", 295.15))
    raw_per_k = float(cal.get("raw_per_kelvin", 64))
    to_celsius = lambda raw: raw_to_celsius(raw, emissivity=eps, reflected_temp_k=t_refl,  # noqa: E731
                                            raw_per_kelvin=raw_per_k)
    cut_env = env > cutting_level(env, config)
    first_cut_ns = env_t[np.argmax(cut_env)] if cut_env.any() else None
    cutting_at = np.interp(frames_t, env_t, cut_env.astype(float)) > 0.5

    tip_f = _interp_rows(robot_t, tip, frames_t)
    axis_f = -_quat_to_axis(_interp_rows(robot_t, quat, frames_t))  # tip -> spindle
    surface = tip_f.copy()
    surface[:, 2] += np.asarray(a_p_mm, dtype=float) * 1e-3

    n = len(frames_t)
    hot = np.full(n, np.nan)
    med = np.full(n, np.nan)
    flag = np.array([FLAG_OK] * n, dtype=object)
    for i, raw in enumerate(frames):
        hot[i], med[i], flag[i] = region_stats(raw, cam, surface[i], tip_f[i], axis_f[i], saline_c, config,
                                               to_celsius=to_celsius)

    pre = (frames_t < first_cut_ns) if first_cut_ns is not None else np.ones(n, bool)
    pre_ok = pre & (flag == FLAG_OK)
    baseline = float(np.median(med[pre_ok])) if pre_ok.any() else np.nan
    rise = hot - baseline
    lo, hi = config.plausible_k
    if not np.isfinite(baseline):
        flag[flag == FLAG_OK] = "no_baseline"
    bad = (flag == FLAG_OK) & ((rise < lo) | (rise > hi) | ~np.isfinite(rise))
    flag[bad] = "implausible"
    _flag_jumps(frames_t, rise, flag, config)
    after_cut = (frames_t > first_cut_ns) if first_cut_ns is not None else np.zeros(n, bool)
    flag[(flag == FLAG_OK) & after_cut & ~cutting_at] = "not_cutting"
    # the cutter covers the surface it has just cut until it has moved on by about its radius
    onsets = env_t[1:][np.diff(cut_env.astype(int)) == 1] if cut_env.any() else np.array([], np.int64)
    if cut_env[0]:
        onsets = np.r_[env_t[0], onsets]
    v_f = np.asarray(v_f_mm_s, dtype=float)
    for t_on in onsets:
        hide = (frames_t >= t_on) & (frames_t < t_on + config.exposed_after_mm / np.maximum(v_f, 0.1) * 1e9)
        flag[(flag == FLAG_OK) & hide] = "not_exposed"
    return rise, flag, baseline


def _saline_temp_c(manifest) -> float | None:
    return saline_temp_c(manifest.rig or {})


def saline_temp_c(rig: dict) -> float | None:
    """The irrigation saline's temperature [C] from a rig description (the manifest's ``rig``), None when
    the rig does not irrigate or does not say."""
    for src in (rig, rig.get("twin", {}) or {}):
        for key in ("irrigation_temp_c", "saline_temp_c"):
            if key in src and (src.get("irrigation", True) is not False):
                return float(src[key])
    return None


def region_stats(temp, cam: CameraModel, surface_pt, tip, axis, saline_c, cfg: LabelConfig, to_celsius=None):
    """(hottest-k mean, median, flag) of the fresh-surface region of one frame (deg C). With
    ``to_celsius``, ``temp`` is the raw frame and only the region's crop is converted."""
    uv, z = cam.project(surface_pt[None])
    if not cam.in_view(uv, z, margin_px=2)[0]:
        return np.nan, np.nan, "out_of_view"
    u0, v0 = uv[0]
    px_per_mm = cam.fx * 1e-3 / z[0]
    r_px = cfg.region_radius_mm * px_per_mm
    s_px = cfg.saline_search_mm * px_per_mm
    h, w = temp.shape
    ua, ub = int(max(0, np.floor(u0 - s_px))), int(min(w, np.ceil(u0 + s_px) + 1))
    va, vb = int(max(0, np.floor(v0 - s_px))), int(min(h, np.ceil(v0 + s_px) + 1))
    crop = temp[va:vb, ua:ub] if to_celsius is None else to_celsius(temp[va:vb, ua:ub])
    vv, uu = np.mgrid[va:vb, ua:ub]
    region = (uu - u0) ** 2 + (vv - v0) ** 2 <= r_px**2
    # the shank: the segment from the tip up its axis, as a capsule in the image
    top = tip + axis * cfg.shank_length_mm * 1e-3
    (ut, vt), (uq, vq) = cam.project(np.stack([tip, top]))[0]
    rad = cfg.shank_radius_mm * cam.fx * 1e-3 / cam.project(tip[None])[1][0]
    du, dv = uq - ut, vq - vt
    seg2 = du * du + dv * dv
    tt = np.clip(((uu - ut) * du + (vv - vt) * dv) / seg2, 0, 1) if seg2 > 0 else 0.0
    shank = (uu - ut - tt * du) ** 2 + (vv - vt - tt * dv) ** 2 <= rad**2
    if (region & ~shank).sum() < cfg.min_visible_px:
        return np.nan, np.nan, "out_of_view"
    visible = region  # shank pixels are cold: they never reach the hottest k
    if saline_c is not None:
        # a splash is a filled blob at the saline's temperature; the shank (cool steel, low
        # emissivity) can read the same, so only the blob's core outside the shank's silhouette counts
        wet = np.abs(crop - saline_c) <= cfg.saline_tolerance_k
        core = binary_erosion(wet, iterations=2)
        seen = region & ~shank
        if (core & ~shank).sum() >= cfg.saline_core_px or wet[seen].mean() >= cfg.saline_region_fraction:
            return np.nan, np.nan, "occluded"
    vals = crop[visible]
    k = min(cfg.top_k, vals.size)
    hot = float(np.mean(np.partition(vals, vals.size - k)[-k:]))
    return hot, float(np.median(vals)), FLAG_OK


def _flag_jumps(t_ns, rise, flag, cfg: LabelConfig) -> None:
    """Flag drops faster than bone cools, against the last good label (decayed by the time since)."""
    ref_t, ref = None, None
    for i in range(len(rise)):
        if flag[i] != FLAG_OK:
            continue
        if ref is not None:
            dt = (t_ns[i] - ref_t) / 1e9
            floor = ref * np.exp(-cfg.max_cooling_per_s * dt) - cfg.jump_floor_k
            if rise[i] < floor:
                flag[i] = "jump"
                continue
        ref_t, ref = t_ns[i], rise[i]


#: time constants [s] of bone's fast and slow heating, whose lags of the cutting power model the IR rise
#: when the offset between the two is estimated (the labeller's latency, the import's onset alignment)
HEAT_LAGS_S = (0.3, 1.0, 4.0)


def lag_basis(x: np.ndarray, dt_s: float, taus_s) -> list[np.ndarray]:
    """``x`` (n,) sampled every ``dt_s`` [s] through a unit-gain first-order lag of each time constant in
    ``taus_s`` [s]: the responses a heat model mixes (sample k's output takes in sample k's input)."""
    return [lfilter([1 - np.exp(-dt_s / tau)], [1, -np.exp(-dt_s / tau)], x) for tau in taus_s]


def estimate_latency(t_ns, rise, ok, env_t, power, cfg: LabelConfig = LabelConfig()) -> float:
    """Camera delay [s] left after the configured latency, by cross-correlating the IR with the force.

    The rise is modelled as a combination with non-negative weights of first-order lags (0.3, 1 and 4 s:
    bone's fast and slow heating) of the cutting-power proxy ``power`` (F_rms x spindle speed) evaluated
    at ``t - L``: heat is a sum of positive responses to the cutting, and with free signs a fast lag minus
    a slow one mimics a shift in time (on 17 twin ribs at 1.5-5 mm/s the estimate missed the camera's
    delay by up to 250 ms with free signs, 50 ms without). The fit is made on frame-to-frame
    differences of consecutive good frames, so the steps in the force (the cut's onset, layer changes,
    action changes) carry the timing and slow model errors do not. For each delay ``L`` on
    ``cfg.latency_grid_s`` the least-squares residual is computed; the delay with the smallest one is
    returned. Positive: the IR trails the force.
    """
    ok = np.asarray(ok, bool)
    pair = ok[1:] & ok[:-1]
    if pair.sum() < 20:
        return 0.0
    basis = lag_basis(power, np.median(np.diff(env_t)) / 1e9, HEAT_LAGS_S)
    dy = np.diff(rise)[pair]
    best = (np.inf, 0.0)
    for L in np.arange(*cfg.latency_grid_s):
        X = np.stack([np.interp(t_ns - L * 1e9, env_t, b) for b in basis], axis=1)
        dX = np.diff(X, axis=0)[pair]
        coef, _ = nnls(dX, dy)
        r = float(np.sum((dX @ coef - dy) ** 2))
        if r < best[0]:
            best = (r, float(L))
    return best[1]


def labels_at(labels: SessionLabels, t_ns) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels for windows ending at ``t_ns``: the last frame at or before each end (never a later one).

    Returns (dT_label [C], label_ok, label_flag); ``stale`` where the last frame is older than
    ``LabelConfig.stale_s``, ``no_frame`` before the first frame.
    """
    f = labels.frames
    tf = f["t_ns"].to_numpy()
    t = np.asarray(t_ns)
    i = np.searchsorted(tf, t, side="right") - 1
    has = i >= 0
    j = np.clip(i, 0, None)
    dT = np.where(has, f["dT_label"].to_numpy()[j], np.nan)
    ok = has & f["label_ok"].to_numpy()[j]
    flag = np.where(has, f["label_flag"].to_numpy()[j], "no_frame").astype(object)
    stale = has & ((t - tf[j]) > LabelConfig.stale_s * 1e9)
    ok &= ~stale
    flag[stale] = "stale"
    return np.where(ok, dT, np.nan), ok, flag.astype(str)
