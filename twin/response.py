"""The plant's mean force and heat along a path, as pure functions shared by the plant and calibration.

:class:`twin.TwinPlant` runs these building blocks tick by tick with carried state (the removal map, the
thermal lags). :func:`replay_path` and :func:`path_response` run the same code over a whole recorded path
at once: the removal map and the material under the cutter depend on the path and the specimen's geometry
only, so they are computed once (:func:`replay_path`), and the force and heat for candidate constants
(hardness per layer, thermal gain and time constants, burr wear) are then a fast vectorised evaluation
(:func:`path_response`). ``acq twin-calibrate`` fits the constants with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import cutting, sensors, thermal
from .geometry import AIR, CANCELLOUS, CORTICAL, DIPLOE, blended_hardness, make_geometry
from .specimen import Specimen

#: relative mean square of the tooth-passing and run-out modulation, 1 + (M_TOOTH^2 + M_RUNOUT^2) / 2
MODULATION_MS = 1.0 + 0.5 * (cutting.M_TOOTH**2 + cutting.M_RUNOUT**2)
#: points over the engaged leading half of the ball at which the layer is sampled: levels through the
#: engaged depth, and positions along the path at each level (``engaged_layer_share``)
SHARE_LEVELS, SHARE_ALONG = 3, 6
_BONE_CODES = np.array([CORTICAL, CANCELLOUS, DIPLOE])
#: default white-noise RMS of the force channels fx, fy, fz [N] (``twin.sensors.NOISE_RMS``)
FORCE_NOISE_N = tuple(float(v) for v in sensors.NOISE_RMS[:3])


@dataclass(frozen=True)
class PlantConstants:
    """Rig and twin constants of one plant that a calibration may fit (defaults: the module constants).

    Parameters
    ----------
    thermal : twin.thermal.ThermalParams
        Thermal gain, fast travel, slow time constant and fast weight.
    force_noise_n : tuple of 3 float
        White-noise RMS [N] of the dynamometer's fx, fy, fz channels, each >= 0.
    """

    thermal: thermal.ThermalParams = field(default_factory=thermal.ThermalParams)
    force_noise_n: tuple[float, float, float] = FORCE_NOISE_N

    def __post_init__(self) -> None:
        if not isinstance(self.thermal, thermal.ThermalParams):
            raise ValueError(f"thermal must be a twin.thermal.ThermalParams, got {type(self.thermal).__name__}")
        noise = tuple(self.force_noise_n)
        if len(noise) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in noise):
            raise ValueError(f"force_noise_n must be 3 finite numbers >= 0 [N], got {self.force_noise_n!r}")
        object.__setattr__(self, "force_noise_n", tuple(float(v) for v in noise))

    def noise_rms(self) -> np.ndarray:
        """White-noise RMS of the 6 dynamometer channels (fx, fy, fz [N] from here, moments as datasheet)."""
        out = sensors.NOISE_RMS.copy()
        out[:3] = self.force_noise_n
        return out


def wear_factor(removed_mm3: np.ndarray, gain: float, scale_mm3: float) -> np.ndarray:
    """Burr-wear factor of the specific cutting energy, 1 + gain (1 - exp(-V / scale)), V [mm^3] removed."""
    v = np.asarray(removed_mm3, dtype=float)
    return 1.0 + gain * -np.expm1(-v / scale_mm3)


def tip_motion(tip_mm: np.ndarray, prev_tip_mm: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal tip speed [mm/s] (m,) and unit direction of motion (m, 2) from tick positions [mm]."""
    m = tip_mm.shape[0]
    prev = np.vstack([prev_tip_mm[None, :], tip_mm[:-1]]) if m else tip_mm
    dxy = tip_mm[:, :2] - prev[:, :2]
    speed = np.hypot(dxy[:, 0], dxy[:, 1]) / dt_s
    u = np.where(speed[:, None] > 1e-3, dxy / np.maximum(speed[:, None] * dt_s, 1e-12), [1.0, 0.0])
    return speed, u


def removal_pass(geo, surface: np.ndarray, tip_mm: np.ndarray, prev_bin: int, direction: float,
                 cutter_radius_mm: float) -> tuple[np.ndarray, ...]:
    """One pass of the removal map over the ticks' tip positions (lowers ``surface`` in place).

    Returns engaged depth [mm], engaged fraction, path coordinate s, bins, direction per tick, and the last
    bin and direction (the carried state).
    """
    s, _ = geo.path_coords(tip_mm[:, 0], tip_mm[:, 1])
    bins = geo.bin_of(s)
    lead = max(1, int(math.ceil(cutter_radius_mm * float(geo.mm_to_s(0.0)) / geo.ds)))
    m = tip_mm.shape[0]
    depth, frac, dirs = np.zeros(m), np.zeros(m), np.empty(m)
    nb, wrap = geo.n_bins, geo.kind == "skull"
    z_all, b_all = tip_mm[:, 2].tolist(), bins.tolist()
    two_r = 2 * cutter_radius_mm
    prev, d = prev_bin, direction
    surf = surface
    for i in range(m):
        b, z = b_all[i], z_all[i]
        step = b - prev
        if wrap and abs(step) > nb // 2:
            step -= int(math.copysign(nb, step))
        if step:
            d = 1.0 if step > 0 else -1.0
        if wrap:
            idx = np.arange(b + 1, b + 1 + lead) if d > 0 else np.arange(b - lead, b)
            win = surf.take(idx, mode="wrap")
        else:
            win = surf[b + 1:b + 1 + lead] if d > 0 else surf[max(0, b - lead):b]
        if win.size:
            top = win.max()
            if top > z:
                depth[i] = min(top - z, two_r)
                frac[i] = np.count_nonzero(win > z) / lead
        lo, hi = (prev, b) if step >= 0 else (b, prev)
        if wrap:
            cut = np.arange(lo, hi + 1) % nb
            surf[cut] = np.minimum(surf[cut], z)
        else:
            seg = surf[lo:hi + 1]
            np.minimum(seg, z, out=seg)
        prev = b
        dirs[i] = d
    return depth, frac, s, bins, dirs, prev, d


def material_under_cutter(geo, s: np.ndarray, dirs: np.ndarray, tip_mm: np.ndarray, depth: np.ndarray,
                          cutter_radius_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Layer code (int8), hardness texture and strut intensity of the material under the leading half of
    the ball, per tick."""
    s_mid = s + dirs * 0.5 * cutter_radius_mm * geo.mm_to_s(s)
    bin_mid = geo.bin_of(s_mid)
    layer = np.where(depth > 1e-3, geo.layer_at(s_mid, tip_mm[:, 2] + 0.5 * depth), AIR).astype(np.int8)
    return layer, geo.texture[bin_mid], geo.struts[bin_mid]


def engaged_layer_share(geo, s: np.ndarray, dirs: np.ndarray, tip_mm: np.ndarray, depth: np.ndarray,
                        cutter_radius_mm: float) -> np.ndarray:
    """Share of each layer code in the material the leading half of the ball engages, per tick: (m, 4).

    The ball of radius R engaged to depth d touches the material ahead of its centre over the chord
    c(h) = sqrt(2 R h - h^2) at height h above the tip. The layer is sampled at ``SHARE_LEVELS`` heights
    through d and ``SHARE_ALONG`` points along each chord; points in air are left out. Crossing a layer
    boundary, the share of the new layer so grows over the chord's length (about 1.7 mm at R = 2 mm,
    d = 1 mm) instead of in one tick. Rows sum to 1, or to 0 where no point lies in bone.
    """
    s = np.asarray(s, dtype=float)
    m = s.shape[0]
    depth = np.asarray(depth, dtype=float)
    h = depth[:, None] * ((np.arange(SHARE_LEVELS) + 0.5) / SHARE_LEVELS)[None, :]  # (m, levels)
    chord = np.sqrt(np.maximum(2.0 * cutter_radius_mm * h - h * h, 0.0))
    along = (np.arange(SHARE_ALONG) + 0.5) / SHARE_ALONG
    step = (np.asarray(dirs, dtype=float) * geo.mm_to_s(s))[:, None, None]
    s_pts = s[:, None, None] + step * chord[:, :, None] * along[None, None, :]  # (m, levels, along)
    z_pts = np.broadcast_to((tip_mm[:, 2][:, None] + h)[:, :, None], s_pts.shape)
    lay = geo.layer_at(s_pts.reshape(-1), z_pts.reshape(-1)).reshape(m, SHARE_LEVELS * SHARE_ALONG).astype(np.int64)
    counts = np.count_nonzero(lay[:, :, None] == _BONE_CODES, axis=1)  # (m, 3)
    bone = counts.sum(axis=1, keepdims=True)
    share = np.zeros((m, 4))
    share[:, 1:] = np.where(bone > 0, counts / np.maximum(bone, 1), 0.0)
    return share


def burst_intensity(spec: Specimen, layer: np.ndarray, struts: np.ndarray) -> np.ndarray:
    """Relative burst amplitude b per tick: struts at full weight in porous tissue, 0.15 in cortical bone."""
    porous = (layer == CANCELLOUS) | (layer == DIPLOE)
    burst = np.where(porous, struts, np.where(layer == CORTICAL, 0.15 * struts, 0.0))
    burst *= spec.porosity * cutting.BURST_GAIN
    return burst


def engaged_forces(speed, n_rpm, depth, hard, frac, radius_mm: float, flutes: int) -> dict[str, np.ndarray]:
    """Tooth-period mean forces, torque and power (``cutting.mean_forces``) scaled by the engaged fraction."""
    f = cutting.mean_forces(speed, n_rpm, depth, hard, radius_mm, flutes)
    for key in ("f_t", "f_feed", "f_cross", "f_axial", "torque", "power"):
        f[key] = f[key] * frac
    return f


def force_mean_square(f_mag: np.ndarray, burst: np.ndarray, force_noise_n) -> np.ndarray:
    """Expected mean square [N^2] of the instantaneous resultant force per tick: the mean force times the
    modulation and bursts, |F|^2 (1 + (M_TOOTH^2 + M_RUNOUT^2)/2 + b^2), plus the white noise of fx, fy, fz."""
    noise_ms = float(np.sum(np.square(np.asarray(force_noise_n, dtype=float))))
    return np.square(f_mag) * (MODULATION_MS + np.square(burst)) + noise_ms


@dataclass(frozen=True)
class PathKinematics:
    """What a path does to a specimen, independent of the constants a calibration fits (per tick, (m,)).

    ``speed`` [mm/s], ``n_rpm``, ``depth`` [mm] engaged, ``frac`` engaged fraction, ``layer`` codes,
    ``layer_share`` (m, 4) the engaged material's share per layer (``engaged_layer_share``),
    ``texture`` and ``struts`` of the material under the cutter, ``mrr`` removed volume rate [mm^3/s]
    (engaged, 0 when not cutting), ``cut`` cutting flag; ``dt_s`` the tick [s].
    """

    dt_s: float
    speed: np.ndarray
    n_rpm: np.ndarray
    depth: np.ndarray
    frac: np.ndarray
    layer: np.ndarray
    texture: np.ndarray
    struts: np.ndarray
    mrr: np.ndarray
    cut: np.ndarray
    layer_share: np.ndarray


def replay_path(spec: Specimen, tip_mm: np.ndarray, n_rpm: np.ndarray, dt_s: float,
                cutter_radius_mm: float = 2.0) -> PathKinematics:
    """Run the removal map of a fresh specimen over a recorded tip path.

    Parameters
    ----------
    spec : Specimen
        The specimen (its geometry: layers, surface, texture, struts).
    tip_mm : array (m, 3)
        Cutter tip per tick in the bone frame [mm].
    n_rpm : array (m,)
        Spindle speed the cutter turns at per tick [rpm].
    dt_s : float
        Tick [s].
    cutter_radius_mm : float
        Ball radius R [mm].
    """
    geo = make_geometry(spec)
    tip = np.asarray(tip_mm, dtype=float)
    n = np.asarray(n_rpm, dtype=float)
    prev_bin = int(geo.bin_of(geo.path_coords(*tip[0, :2])[0])) if len(tip) else 0
    depth, frac, s, _, dirs, _, _ = removal_pass(geo, geo.surface0_mm.copy(), tip, prev_bin, 1.0,
                                                 cutter_radius_mm)
    speed, _ = tip_motion(tip, tip[0] if len(tip) else np.zeros(3), dt_s)
    layer, texture, struts = material_under_cutter(geo, s, dirs, tip, depth, cutter_radius_mm)
    share = engaged_layer_share(geo, s, dirs, tip, depth, cutter_radius_mm)
    cut = (depth > 1e-3) & (frac > 0) & (n > 500.0)
    mrr = np.where(cut, cutting.mrr_mm3_s(speed, depth, cutter_radius_mm) * frac, 0.0)
    return PathKinematics(dt_s, speed, n, depth, frac, layer, texture, struts, mrr, cut, share)


def path_response(kin: PathKinematics, spec: Specimen, constants: PlantConstants = PlantConstants(), *,
                  irrigation_scale: float | np.ndarray = 0.35, tool_wear_mm3: float = 0.0,
                  wear: tuple[float, float] | None = None, radius_mm: float = 2.0,
                  flutes: int = 2) -> dict[str, np.ndarray]:
    """Mean force and heat along a replayed path for given constants (a fresh thermal state at tick 0).

    Parameters
    ----------
    kin : PathKinematics
        From :func:`replay_path`.
    spec : Specimen
        Hardness per layer and porosity (its geometry must be the one ``kin`` was replayed on).
    constants : PlantConstants
        Thermal constants and force noise.
    irrigation_scale : float or array (m,)
        c_irr per tick.
    tool_wear_mm3 : float
        Volume the burr had removed before the path [mm^3].
    wear : (gain, scale_mm3) or None
        Burr wear (``TwinProfile.wear_gain``, ``wear_scale_mm3``); None: no wear.

    Returns
    -------
    dict of arrays (m,)
        ``f_mag`` resultant mean force [N], ``force_ms`` expected mean square of the measured resultant
        [N^2], ``power`` [W], ``dT`` surface temperature rise at each tick's end [K] (the plant's truth
        and frames show it at the next tick's start).
    """
    hard = blended_hardness(spec, kin.layer_share, kin.texture)
    if wear is not None:
        removed = tool_wear_mm3 + np.concatenate([[0.0], np.cumsum(kin.mrr * kin.dt_s)[:-1]])
        hard = hard * wear_factor(removed, *wear)
    f = engaged_forces(kin.speed, kin.n_rpm, kin.depth, hard, kin.frac, radius_mm, flutes)
    ms = force_mean_square(f["f_mag"] * kin.frac, burst_intensity(spec, kin.layer, kin.struts),
                           constants.force_noise_n)
    th = constants.thermal
    rise = thermal.steady_rise_k(f["power"], kin.speed, kin.layer, irrigation_scale, th.gain_k_per_w)
    d_t = thermal.ThermalLag(kin.dt_s, th).step(rise, kin.speed)
    return {"f_mag": f["f_mag"] * kin.frac, "force_ms": ms, "power": f["power"], "dT": d_t}
