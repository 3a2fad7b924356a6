"""Specimen geometry in the bone frame (mm, z up, cut surface at z <= 0).

Both geometries describe the cut with a path coordinate ``s`` binned on a fixed grid: the rib uses
``s = x`` [mm] across the rib; the skull uses ``s = phi`` [rad] around the craniotomy circle. Each bin
carries the initial material surface height, the local hardness micro-variation (porosity) and the
strut-burst intensity, so the plant can keep a removal map and look the local material up per tick.

Layer codes (contract): 0 air, 1 cortical, 2 cancellous, 3 diploe.
"""

from __future__ import annotations

import numpy as np

from .specimen import SURFACE_WAVELENGTH_MM, Specimen

AIR, CORTICAL, CANCELLOUS, DIPLOE = 0, 1, 2, 3
#: surface height of bins without material [mm]
NO_MATERIAL_MM = -1.0e6
#: micro-variation wavelengths [mm] of the hardness texture
_TEXTURE_WAVELENGTHS_MM = (0.7, 1.9, 4.3)
#: mean strut spacing [mm] and strut half-width [mm] of the burst pattern
_STRUT_SPACING_MM = 0.6
_STRUT_WIDTH_MM = 0.12


def _texture(arc_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Smooth zero-mean texture in [-1, 1] along an arc length [mm]."""
    out = np.zeros_like(arc_mm)
    for lam, w in zip(_TEXTURE_WAVELENGTHS_MM, (0.5, 0.3, 0.2)):
        out += w * np.sin(2 * np.pi * arc_mm / lam + rng.uniform(0, 2 * np.pi))
    return out


def _struts(arc_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Burst intensity in [0, 1] from randomly placed trabecular struts along an arc length [mm]."""
    span = float(arc_mm.max() - arc_mm.min()) + 1.0
    n = rng.poisson(span / _STRUT_SPACING_MM)
    centres = rng.uniform(arc_mm.min(), arc_mm.max(), n)
    amps = rng.uniform(0.3, 1.0, n)
    out = np.zeros_like(arc_mm)
    for c, a in zip(centres, amps):
        near = np.abs(arc_mm - c) < 4 * _STRUT_WIDTH_MM
        out[near] += a * np.exp(-(((arc_mm[near] - c) / _STRUT_WIDTH_MM) ** 2))
    return np.clip(out, 0.0, 1.0)


class RibGeometry:
    """Bovine rib: layers cortical | cancellous | cortical over 0 <= x < width along the cut; the top is
    the registered plane z = 0 for the specimen mean, and departs from it along a transect (``top_mm``)."""

    kind = "rib"

    def __init__(self, spec: Specimen, s_min_mm: float = -40.0, s_max_mm: float = 80.0,
                 ds_mm: float = 0.1) -> None:
        if spec.kind != "rib":
            raise ValueError(f"RibGeometry needs a rib specimen, got {spec.specimen_id!r}")
        self.spec = spec
        self.width_mm = spec.rib_width_mm
        self.s0 = s_min_mm
        self.ds = ds_mm
        self.s_bins = np.arange(s_min_mm, s_max_mm, ds_mm) + 0.5 * ds_mm
        inside = (self.s_bins >= 0.0) & (self.s_bins < self.width_mm)
        self.surface0_mm = np.where(inside, self.top_mm(self.s_bins), NO_MATERIAL_MM)
        rng = np.random.default_rng(spec.texture_seed)
        self.texture = _texture(self.s_bins, rng)
        self.struts = _struts(self.s_bins, rng)
        self.surface_z_mm = 0.0

    @property
    def n_bins(self) -> int:
        return self.s_bins.size

    def top_mm(self, x_mm: np.ndarray) -> np.ndarray:
        """Height [mm] of the uncut top surface along the transect at ``x_mm``: the registered plane z = 0
        moved by the transect's offset, slope (about the rib's middle) and waviness."""
        sp = self.spec
        x = np.asarray(x_mm, dtype=float)
        wave = sp.surface_wave_mm * np.sin(2 * np.pi * x / SURFACE_WAVELENGTH_MM + sp.surface_wave_phase_rad)
        return sp.surface_offset_mm + np.tan(np.deg2rad(sp.surface_slope_deg)) * (x - 0.5 * self.width_mm) + wave

    def mm_to_s(self, s: np.ndarray | float) -> np.ndarray | float:
        """Path-coordinate units per mm of travel at ``s`` (1 for the rib)."""
        return np.ones_like(s) if isinstance(s, np.ndarray) else 1.0

    def path_coords(self, x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bone-frame (x, y) [mm] -> path coordinate s [mm] and lateral offset d [mm]."""
        return np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float)

    def bin_of(self, s: np.ndarray) -> np.ndarray:
        """Bin index (clipped to the grid) of path coordinates ``s``."""
        return np.clip(((np.asarray(s) - self.s0) / self.ds).astype(np.int64), 0, self.n_bins - 1)

    def layer_at(self, s: np.ndarray, z_mid_mm: np.ndarray) -> np.ndarray:
        """Layer code (int8) of the material at path ``s`` and height ``z_mid_mm`` [mm]."""
        s = np.asarray(s, dtype=float)
        c1 = self.spec.cortical1_mm
        c2 = c1 + self.spec.cancellous_mm
        lay = np.where(s < c1, CORTICAL, np.where(s < c2, CANCELLOUS, CORTICAL))
        inside = (s >= 0.0) & (s < self.width_mm) & (np.asarray(z_mid_mm) < self.top_mm(s))
        return np.where(inside, lay, AIR).astype(np.int8)


class SkullGeometry:
    """Goat skull around a circular craniotomy: outer and inner contours rho(phi), z(phi) (eqs. 13-14).

    The outer table is a tilted sphere cap of radius ``curvature_radius_mm`` with a small second
    harmonic; the thickness t(phi) = t_mean * (1 + var * (0.6 cos(phi - p2) + 0.4 cos(3 phi + p1)));
    the inner contour is the outer one moved inwards by t(phi) along the sphere normal.
    """

    kind = "skull"

    def __init__(self, spec: Specimen, n_bins: int = 1440) -> None:
        if spec.kind != "skull":
            raise ValueError(f"SkullGeometry needs a skull specimen, got {spec.specimen_id!r}")
        if n_bins < 36:
            raise ValueError(f"n_bins must be >= 36, got {n_bins}")
        self.spec = spec
        self.s0 = 0.0
        self.ds = 2 * np.pi / n_bins
        self.s_bins = (np.arange(n_bins) + 0.5) * self.ds
        _, z_o, _, _ = self.contours(self.s_bins)
        self.surface0_mm = z_o
        rng = np.random.default_rng(spec.texture_seed)
        arc = self.s_bins * spec.crani_radius_mm
        self.texture = _texture(arc, rng)
        self.struts = _struts(arc, rng)
        self.surface_z_mm = float(np.mean(z_o))

    @property
    def n_bins(self) -> int:
        return self.s_bins.size

    def thickness_mm(self, phi: np.ndarray) -> np.ndarray:
        """Total skull thickness [mm] at phase ``phi`` [rad]."""
        sp = self.spec
        var = sp.thickness_var * (0.6 * np.cos(phi - sp.phase2_rad) + 0.4 * np.cos(3 * phi + sp.phase1_rad))
        return sp.skull_thickness_mm * (1.0 + var)

    def contours(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Outer and inner contours at phase ``phi`` [rad] (paper eqs. 13-14 inputs).

        Returns
        -------
        rho_outer, z_outer, rho_inner, z_inner : arrays like ``phi`` [mm]
            Radial distance from the craniotomy axis and height of the outer and inner table.
        """
        sp = self.spec
        phi = np.asarray(phi, dtype=float)
        rho = np.full_like(phi, sp.crani_radius_mm)
        rc = sp.curvature_radius_mm
        z_o = (rc - np.sqrt(rc**2 - rho**2)) * -1.0
        z_o = z_o + rho * np.tan(np.deg2rad(sp.tilt_deg)) * np.cos(phi - sp.phase1_rad)
        z_o = z_o + 0.25 * np.cos(2 * phi + sp.phase2_rad)
        t = self.thickness_mm(phi)
        slope = np.arcsin(np.clip(rho / rc, 0.0, 0.99))
        return rho, z_o, rho - t * np.sin(slope), z_o - t * np.cos(slope)

    def clearance_mm(self, phi: np.ndarray) -> np.ndarray:
        """Local axial clearance Delta H(phi) between outer and inner contour [mm]."""
        _, z_o, _, z_i = self.contours(phi)
        return z_o - z_i

    def mm_to_s(self, s: np.ndarray | float) -> np.ndarray | float:
        """Radians of phase per mm of travel along the path."""
        return 1.0 / self.spec.crani_radius_mm + 0.0 * np.asarray(s)

    def path_coords(self, x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bone-frame (x, y) [mm] -> phase phi in [0, 2 pi) and radial offset from the path [mm]."""
        phi = np.mod(np.arctan2(y_mm, x_mm), 2 * np.pi)
        return phi, np.hypot(x_mm, y_mm) - self.spec.crani_radius_mm

    def bin_of(self, s: np.ndarray) -> np.ndarray:
        """Bin index (wrapped) of phases ``s`` [rad]."""
        return (np.floor(np.mod(np.asarray(s), 2 * np.pi) / self.ds).astype(np.int64)) % self.n_bins

    def layer_at(self, s: np.ndarray, z_mid_mm: np.ndarray) -> np.ndarray:
        """Layer code (int8) at phase ``s`` [rad] and height ``z_mid_mm`` [mm] in the bone frame."""
        sp = self.spec
        _, z_o, _, _ = self.contours(np.asarray(s, dtype=float))
        scale = self.thickness_mm(np.asarray(s, dtype=float)) / sp.skull_thickness_mm
        depth = z_o - np.asarray(z_mid_mm)
        t1 = sp.outer_table_mm * scale
        t2 = t1 + sp.diploe_mm * scale
        t3 = t2 + sp.inner_table_mm * scale
        lay = np.where(depth < t1, CORTICAL, np.where(depth < t2, DIPLOE, CORTICAL))
        return np.where((depth > 0.0) & (depth < t3), lay, AIR).astype(np.int8)


def make_geometry(spec: Specimen) -> RibGeometry | SkullGeometry:
    """Geometry for a specimen of either kind."""
    return RibGeometry(spec) if spec.kind == "rib" else SkullGeometry(spec)


def base_hardness(spec: Specimen, layer: np.ndarray) -> np.ndarray:
    """Relative hardness per layer code (air 0)."""
    table = np.array([0.0, spec.hardness_cortical, spec.hardness_cancellous, spec.hardness_diploe])
    return table[np.asarray(layer, dtype=np.int64)]


def blended_hardness(spec: Specimen, layer_share: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """Hardness of a mix of layers: sum over layer codes of share * H_layer (1 + a porosity tex).

    Parameters
    ----------
    spec : Specimen
    layer_share : array (m, 4)
        Share of the engaged material in each layer code (air, cortical, cancellous, diploe); rows sum to
        1 or to 0 (nothing engaged).
    texture : array (m,)
        Texture value tex(s) at each tick.

    Returns
    -------
    array (m,)
        The relative hardness (:func:`local_hardness` of each layer, weighted by its share).
    """
    share = np.asarray(layer_share, dtype=float)
    if share.ndim != 2 or share.shape[1] != 4:
        raise ValueError(f"layer_share must have shape (m, 4), got {share.shape}")
    codes = np.arange(4)
    per_layer = local_hardness(spec, codes[None, :], np.asarray(texture, dtype=float)[:, None])
    return np.einsum("ij,ij->i", share, per_layer)


def local_hardness(spec: Specimen, layer: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """Hardness with porosity micro-variation: H_layer * (1 + a * porosity * texture).

    a = 0.08 in cortical bone, 0.25 in cancellous bone and diploe (porous tissue varies more).
    """
    amp = np.where(np.asarray(layer) == CORTICAL, 0.08, 0.25) * spec.porosity
    return base_hardness(spec, layer) * (1.0 + amp * texture)
