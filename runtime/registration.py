"""Specimen registration: where the specimen lies in the robot base frame, and its shape.

The planners need the specimen's geometry in the robot frame: for a rib the bone-frame origin and the
width along the cut, for a skull the outer and inner contours around the craniotomy axis (paper eqs.
13-14) and the sphere-cap radius that tilts the tool. On the twin it comes from the plant
(:meth:`SpecimenRegistration.from_twin`); on a real rig the lab measures it (a probed surface, a CT
segmentation) and writes it as a TOML file, which :func:`load_registration` validates. Bone axes are
parallel to the robot base (the same convention as the twin); a rotated specimen is not supported.

File keys (lengths in mm, angles in rad)::

    specimen = "rib-07"
    kind = "rib"                      # or "skull"
    origin_mm = [650.0, 0.0, 250.0]   # bone-frame origin in the robot base frame
    width_mm = 19.5                   # rib: bone extent along +x, the cut direction
    curvature_radius_mm = 75.0        # skull: sphere-cap radius (omit: tool kept vertical)
    [contours]                        # skull: samples over one turn, phi increasing in [0, 2 pi)
    phi_rad = [...]
    rho_outer_mm = [...]
    z_outer_mm = [...]
    rho_inner_mm = [...]
    z_inner_mm = [...]
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from schemas.tomlfile import read_toml

CONTOUR_KEYS = ("phi_rad", "rho_outer_mm", "z_outer_mm", "rho_inner_mm", "z_inner_mm")
TWIN_CONTOUR_SAMPLES = 1440


class RegistrationError(ValueError):
    """A registration file is unreadable or invalid; the message names the file and the key."""


@dataclass(frozen=True, eq=False)
class SpecimenRegistration:
    """A specimen's geometry in the robot base frame.

    Attributes
    ----------
    specimen : str
    kind : {"rib", "skull"}
    origin_mm : (3,) float
        Bone-frame origin in the robot base frame [mm].
    width_mm : float or None
        Rib only: bone extent along the cut (+x) [mm].
    contour_samples : (5, m) float or None
        Skull only: rows phi [rad], rho_outer, z_outer, rho_inner, z_inner [mm]; interpolated
        periodically by :meth:`contours`.
    curvature_radius_mm : float or None
        Skull only: sphere-cap radius for the tool tilt (None: tool vertical).
    """

    specimen: str
    kind: str
    origin_mm: tuple[float, float, float]
    width_mm: float | None = None
    contour_samples: np.ndarray | None = None
    curvature_radius_mm: float | None = None

    def __post_init__(self):
        _validate(self)

    # ---- geometry ---------------------------------------------------------------------------
    def contours(self, phi) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """rho_outer, z_outer, rho_inner, z_inner [mm] at phases ``phi`` [rad] (periodic linear)."""
        if self.contour_samples is None:
            raise ValueError(f"{self.specimen}: a {self.kind} registration has no contours")
        ph = self.contour_samples[0]
        x = np.mod(np.asarray(phi, dtype=float) - ph[0], 2 * np.pi) + ph[0]
        return tuple(np.interp(x, ph, row, period=2 * np.pi) for row in self.contour_samples[1:])

    def inner_z(self, phi: float) -> float:
        """z_inner [mm] at one phase ``phi`` [rad]: :meth:`contours`' last row alone (the per-tick dura
        check needs nothing else), equal bit for bit, with the periodic table built once."""
        xp, fp = self._inner_table
        ph0 = self.contour_samples[0][0]
        x = np.asarray((float(phi) - ph0) % (2 * np.pi) + ph0, dtype=np.float64) % (2 * np.pi)
        return float(np.interp(x, xp, fp))

    @cached_property
    def _inner_table(self) -> tuple[np.ndarray, np.ndarray]:
        """The wrapped, sorted phase table of z_inner that ``np.interp(..., period=2 pi)`` builds per call."""
        if self.contour_samples is None:
            raise ValueError(f"{self.specimen}: a {self.kind} registration has no contours")
        period = 2 * np.pi
        xp = np.asarray(self.contour_samples[0], dtype=np.float64) % period
        order = np.argsort(xp)
        xp, fp = xp[order], np.asarray(self.contour_samples[4], dtype=np.float64)[order]
        return (np.concatenate((xp[-1:] - period, xp, xp[0:1] + period)),
                np.concatenate((fp[-1:], fp, fp[0:1])))

    def max_clearance_mm(self) -> float:
        """Largest axial clearance z_outer - z_inner over the turn [mm] (skull)."""
        s = self.contour_samples
        return float(np.max(s[2] - s[4]))

    def nominal_path_mm(self) -> float:
        """Length of the cut at 0.5 mm pitch (rib: the line with run-in and run-out) [mm]."""
        if self.kind == "rib":
            return self.width_mm + 12.0
        rho = float(np.mean(self.contour_samples[1]))
        return 2 * np.pi * rho * (self.max_clearance_mm() * 1.4 / 0.5 + 1)

    # ---- construction -----------------------------------------------------------------------
    @classmethod
    def from_twin(cls, plant, specimen: str | None = None, n_samples: int = TWIN_CONTOUR_SAMPLES):
        """The registration of a twin plant's specimen (its geometry sampled, origin from the plant)."""
        geo = plant.geo
        origin = tuple(float(v) for v in plant.bone_to_world(np.zeros(3)) * 1e3)
        sid = specimen or geo.spec.specimen_id
        if geo.kind == "rib":
            return cls(sid, "rib", origin, width_mm=float(geo.width_mm))
        phi = np.arange(n_samples) * (2 * np.pi / n_samples)
        return cls(sid, "skull", origin, contour_samples=np.vstack([phi, *geo.contours(phi)]),
                   curvature_radius_mm=float(geo.spec.curvature_radius_mm))

    def to_toml(self) -> str:
        """The registration as a TOML document that :func:`load_registration` reads back exactly."""
        lines = ["# Specimen registration (runtime/registration.py): geometry in the robot base frame, mm and rad",
                 f'specimen = "{self.specimen}"', f'kind = "{self.kind}"',
                 f"origin_mm = [{', '.join(repr(v) for v in self.origin_mm)}]"]
        if self.kind == "rib":
            lines.append(f"width_mm = {self.width_mm!r}")
        else:
            if self.curvature_radius_mm is not None:
                lines.append(f"curvature_radius_mm = {self.curvature_radius_mm!r}")
            lines.append("[contours]")
            for key, row in zip(CONTOUR_KEYS, self.contour_samples):
                lines.append(f"{key} = [{', '.join(repr(float(v)) for v in row)}]")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write :meth:`to_toml` to ``path`` (through a temporary name; refuses to replace a file)."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists (pass overwrite=True to replace it)")
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.to_toml())
        os.replace(tmp, path)
        return path


def load_registration(path: str | Path) -> SpecimenRegistration:
    """Read and validate a registration file; every fault is one :class:`RegistrationError` line."""
    path, _, doc = read_toml(path, RegistrationError, "registration file")
    known = {"specimen", "kind", "origin_mm", "width_mm", "curvature_radius_mm", "contours"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise RegistrationError(f"{path}: {unknown[0]}: unknown key (known: {', '.join(sorted(known))})")
    for key in ("specimen", "kind", "origin_mm"):
        if key not in doc:
            raise RegistrationError(f"{path}: {key}: missing")
    samples = None
    if "contours" in doc:
        c = doc["contours"]
        if not isinstance(c, dict):
            raise RegistrationError(f"{path}: contours: must be a table with {', '.join(CONTOUR_KEYS)}")
        missing = [k for k in CONTOUR_KEYS if k not in c]
        if missing:
            raise RegistrationError(f"{path}: contours.{missing[0]}: missing")
        try:
            samples = np.array([np.asarray(c[k], dtype=float) for k in CONTOUR_KEYS])
        except (TypeError, ValueError):
            raise RegistrationError(f"{path}: contours: every key needs a list of numbers of one length") from None
    try:
        origin = tuple(float(v) for v in doc["origin_mm"])
        width = None if "width_mm" not in doc else float(doc["width_mm"])
        rc = None if "curvature_radius_mm" not in doc else float(doc["curvature_radius_mm"])
    except (TypeError, ValueError):
        raise RegistrationError(f"{path}: origin_mm, width_mm and curvature_radius_mm must be numbers") from None
    try:
        return SpecimenRegistration(str(doc["specimen"]), str(doc["kind"]), origin, width, samples, rc)
    except RegistrationError as exc:
        raise RegistrationError(f"{path}: {exc}") from None


def _validate(r: SpecimenRegistration) -> None:
    def fail(key, msg):
        raise RegistrationError(f"{key}: {msg}")

    if r.kind not in ("rib", "skull"):
        fail("kind", f"must be 'rib' or 'skull', got {r.kind!r}")
    if len(r.origin_mm) != 3 or not all(math.isfinite(v) for v in r.origin_mm):
        fail("origin_mm", "must be three finite numbers [mm]")
    if r.kind == "rib":
        if r.width_mm is None or not (0 < r.width_mm < 200):
            fail("width_mm", f"a rib needs a width in (0, 200) mm, got {r.width_mm}")
        if r.contour_samples is not None:
            fail("contours", "a rib has no contours")
        return
    s = r.contour_samples
    if s is None:
        fail("contours", "a skull needs the outer and inner contours")
    if s.ndim != 2 or s.shape[0] != 5 or s.shape[1] < 36:
        fail("contours", f"need at least 36 samples of each of {', '.join(CONTOUR_KEYS)}")
    if not np.all(np.isfinite(s)):
        fail("contours", "values must be finite")
    ph = s[0]
    if np.any(np.diff(ph) <= 0) or ph[0] < 0 or ph[-1] >= 2 * np.pi:
        fail("contours.phi_rad", "must increase strictly within [0, 2 pi)")
    if np.max(np.diff(np.append(ph, ph[0] + 2 * np.pi))) > np.deg2rad(5.0):
        fail("contours.phi_rad", "samples must be at most 5 degrees apart all round")
    if np.any(s[1] <= 0) or np.any(s[3] <= 0):
        fail("contours", "radii must be positive")
    if np.any(s[4] >= s[2]):
        i = int(np.argmax(s[4] >= s[2]))
        fail("contours.z_inner_mm", f"the inner contour must lie below the outer one (phi = {ph[i]:.3f} rad)")
    if r.curvature_radius_mm is not None and not r.curvature_radius_mm > float(np.max(s[1])):
        fail("curvature_radius_mm", "must exceed the craniotomy radius")
    if r.width_mm is not None:
        fail("width_mm", "a skull has no width")
