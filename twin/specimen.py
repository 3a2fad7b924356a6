"""Bone specimens: a frozen parameter set per specimen id.

Ids are free strings. ``rib-...`` gives a bovine rib (cortical / cancellous / cortical across the cut),
``skull-...`` a goat skull (outer table, diploe, inner table). Parameters come from SHA-256 of the id,
so any id is reproducible; ``PRESETS`` pins the paper's three ribs and six skulls (a..f).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

KINDS = ("rib", "skull")


@dataclass(frozen=True)
class Specimen:
    """One bone specimen. Lengths in mm, hardness relative to a reference cortical bone (1.0).

    Attributes
    ----------
    specimen_id, kind : str
        The id and ``"rib"`` or ``"skull"``.
    hardness_cortical, hardness_cancellous, hardness_diploe : float
        Relative hardness (scales the specific cutting energy) of each tissue.
    porosity : float
        0..1, amplitude of local hardness micro-variation and of force bursts.
    cortical1_mm, cancellous_mm, cortical2_mm : float
        Rib: widths of the three layers along the cut.
    crani_radius_mm : float
        Skull: radius of the circular craniotomy path (outer contour rho).
    curvature_radius_mm : float
        Skull: radius of curvature of the outer table.
    tilt_deg : float
        Skull: slope of the skull surface across the craniotomy.
    outer_table_mm, diploe_mm, inner_table_mm : float
        Skull: mean thickness of each layer.
    thickness_var : float
        Skull: relative variation of the thickness around the path (0..0.4).
    phase1_rad, phase2_rad : float
        Skull: phases of the thickness / curvature harmonics.
    texture_seed : int
        Seed of the micro-structure (porosity) pattern.
    """

    specimen_id: str
    kind: str
    hardness_cortical: float
    hardness_cancellous: float
    hardness_diploe: float
    porosity: float
    cortical1_mm: float
    cancellous_mm: float
    cortical2_mm: float
    crani_radius_mm: float
    curvature_radius_mm: float
    tilt_deg: float
    outer_table_mm: float
    diploe_mm: float
    inner_table_mm: float
    thickness_var: float
    phase1_rad: float
    phase2_rad: float
    texture_seed: int

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"Specimen.kind must be one of {KINDS}, got {self.kind!r}")
        if not 0.0 <= self.porosity <= 1.0:
            raise ValueError(f"Specimen.porosity must be in [0, 1], got {self.porosity}")

    @property
    def rib_width_mm(self) -> float:
        """Total rib width along the cut [mm]."""
        return self.cortical1_mm + self.cancellous_mm + self.cortical2_mm

    @property
    def skull_thickness_mm(self) -> float:
        """Mean total skull thickness [mm]."""
        return self.outer_table_mm + self.diploe_mm + self.inner_table_mm


def _uniforms(specimen_id: str, n: int) -> list[float]:
    """n numbers in [0, 1) from SHA-256 of the id (4 bytes each; chained digests)."""
    out: list[float] = []
    counter = 0
    while len(out) < n:
        digest = hashlib.sha256(f"{specimen_id}#{counter}".encode()).digest()
        out += [int.from_bytes(digest[i:i + 4], "little") / 2**32 for i in range(0, 32, 4)]
        counter += 1
    return out[:n]


def _kind_of(specimen_id: str) -> str:
    if not isinstance(specimen_id, str):
        raise ValueError(f"specimen id must be a string, got {specimen_id!r}")
    for kind in KINDS:
        if specimen_id.startswith(kind + "-") and len(specimen_id) > len(kind) + 1:
            return kind
    raise ValueError(f"unknown specimen id {specimen_id!r}: ids must start with 'rib-' or 'skull-'")


def _lerp(u: float, lo: float, hi: float) -> float:
    return lo + (hi - lo) * u


def _hashed(specimen_id: str) -> Specimen:
    kind = _kind_of(specimen_id)
    u = _uniforms(specimen_id, 19)
    return Specimen(
        specimen_id=specimen_id,
        kind=kind,
        hardness_cortical=_lerp(u[0], 0.90, 1.12),
        hardness_cancellous=_lerp(u[1], 0.33, 0.45),
        hardness_diploe=_lerp(u[2], 0.45, 0.62),
        porosity=_lerp(u[3], 0.2, 0.8),
        cortical1_mm=_lerp(u[4], 2.0, 3.5),
        cancellous_mm=_lerp(u[5], 12.0, 18.0),
        cortical2_mm=_lerp(u[6], 2.0, 3.5),
        crani_radius_mm=_lerp(u[7], 12.0, 16.0),
        curvature_radius_mm=_lerp(u[8], 45.0, 75.0),
        tilt_deg=_lerp(u[9], 0.0, 8.0),
        outer_table_mm=_lerp(u[10], 0.8, 1.5),
        diploe_mm=_lerp(u[11], 1.0, 2.5),
        inner_table_mm=_lerp(u[12], 0.6, 1.2),
        thickness_var=_lerp(u[13], 0.08, 0.35),
        phase1_rad=_lerp(u[14], 0.0, 6.283185307179586),
        phase2_rad=_lerp(u[15], 0.0, 6.283185307179586),
        texture_seed=int(u[16] * 2**31),
    )


def _preset(specimen_id: str, **kw: float) -> Specimen:
    return replace(_hashed(specimen_id), **kw)


#: named specimens: the paper's three ribs and six goat skulls (a..f); skulls e, f are porous
PRESETS: dict[str, Specimen] = {
    "rib-01": _preset("rib-01", hardness_cortical=1.00, hardness_cancellous=0.40, porosity=0.40,
                      cortical1_mm=2.8, cancellous_mm=15.0, cortical2_mm=2.6),
    "rib-02": _preset("rib-02", hardness_cortical=1.06, hardness_cancellous=0.37, porosity=0.55,
                      cortical1_mm=2.4, cancellous_mm=16.5, cortical2_mm=3.0),
    "rib-03": _preset("rib-03", hardness_cortical=0.94, hardness_cancellous=0.43, porosity=0.30,
                      cortical1_mm=3.2, cancellous_mm=13.5, cortical2_mm=2.9),
    "skull-a": _preset("skull-a", hardness_cortical=1.08, porosity=0.25, outer_table_mm=1.3,
                       diploe_mm=1.6, inner_table_mm=0.9, curvature_radius_mm=55.0),
    "skull-b": _preset("skull-b", hardness_cortical=1.04, porosity=0.30, outer_table_mm=1.2,
                       diploe_mm=2.0, inner_table_mm=1.0, curvature_radius_mm=62.0),
    "skull-c": _preset("skull-c", hardness_cortical=1.10, porosity=0.20, outer_table_mm=1.4,
                       diploe_mm=1.2, inner_table_mm=0.8, curvature_radius_mm=48.0),
    "skull-d": _preset("skull-d", hardness_cortical=0.96, porosity=0.35, outer_table_mm=1.0,
                       diploe_mm=2.2, inner_table_mm=0.9, curvature_radius_mm=70.0),
    "skull-e": _preset("skull-e", hardness_cortical=1.05, porosity=0.75, outer_table_mm=1.1,
                       diploe_mm=2.4, inner_table_mm=0.8, curvature_radius_mm=58.0),
    "skull-f": _preset("skull-f", hardness_cortical=1.00, porosity=0.80, outer_table_mm=0.9,
                       diploe_mm=2.3, inner_table_mm=0.7, curvature_radius_mm=66.0),
}


def specimen_from_id(specimen_id: str) -> Specimen:
    """Specimen for an id: the preset if named, else parameters hashed (SHA-256) from the id.

    Raises
    ------
    ValueError
        If the id does not start with ``rib-`` or ``skull-``.

    Examples
    --------
    >>> specimen_from_id("rib-01").kind
    'rib'
    >>> specimen_from_id("skull-x") == specimen_from_id("skull-x")
    True
    """
    _kind_of(specimen_id)
    return PRESETS.get(specimen_id) or _hashed(specimen_id)
