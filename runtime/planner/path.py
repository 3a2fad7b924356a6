"""Waypoint buffers in the bone frame and their conversion to the robot base frame."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..kinematics import R_TOOL_DOWN, hemisphere_consistent, rot_to_quat

#: waypoint kinds: approach (servo at the approach speed), cut (policy feed), retract
APPROACH, CUT, RETRACT = 0, 1, 2
QUAT_DOWN = rot_to_quat(R_TOOL_DOWN)


@dataclass
class Waypoints:
    """Poses along a path: ``pos_mm (n, 3)`` in the robot base frame [mm], ``quat (n, 4)`` xyzw
    (hemisphere-consistent), ``phase (n,)`` the path parameter (rib: x [mm]; skull: phi [rad]),
    ``kind (n,)`` APPROACH / CUT / RETRACT, ``bone_mm (n, 3)`` the same points in the bone frame."""

    pos_mm: np.ndarray
    quat: np.ndarray
    phase: np.ndarray
    kind: np.ndarray
    bone_mm: np.ndarray

    def __post_init__(self):
        n = len(self.pos_mm)
        if n == 0:
            raise ValueError("a waypoint buffer needs at least one pose")
        for name in ("quat", "phase", "kind", "bone_mm"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, pos_mm has {n}")
        self.quat = hemisphere_consistent(self.quat)

    def __len__(self) -> int:
        return len(self.pos_mm)

    @classmethod
    def from_bone(cls, bone_mm: np.ndarray, origin_mm: np.ndarray, quat: np.ndarray | None = None,
                  phase: np.ndarray | None = None, kind=CUT) -> "Waypoints":
        """Waypoints from bone-frame points (bone axes parallel to the base, origin at ``origin_mm``)."""
        b = np.atleast_2d(np.asarray(bone_mm, dtype=float))
        n = len(b)
        q = np.tile(QUAT_DOWN, (n, 1)) if quat is None else np.asarray(quat, dtype=float)
        ph = b[:, 0].copy() if phase is None else np.asarray(phase, dtype=float)
        k = np.full(n, kind, dtype=np.int8) if np.isscalar(kind) else np.asarray(kind, dtype=np.int8)
        return cls(b + origin_mm, q, ph, k, b)

    def concat(self, other: "Waypoints") -> "Waypoints":
        return Waypoints(np.vstack([self.pos_mm, other.pos_mm]), np.vstack([self.quat, other.quat]),
                         np.concatenate([self.phase, other.phase]), np.concatenate([self.kind, other.kind]),
                         np.vstack([self.bone_mm, other.bone_mm]))


def straight(p0_mm: np.ndarray, p1_mm: np.ndarray, spacing_mm: float) -> np.ndarray:
    """Points (m, 3) from ``p0`` (included) to ``p1`` (included), at most ``spacing_mm`` apart."""
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm must be > 0, got {spacing_mm}")
    p0, p1 = np.asarray(p0_mm, dtype=float), np.asarray(p1_mm, dtype=float)
    n = max(1, int(np.ceil(np.linalg.norm(p1 - p0) / spacing_mm)))
    u = np.linspace(0.0, 1.0, n + 1)[:, None]
    return p0 + u * (p1 - p0)


class Planner(Protocol):
    """What the closed loop asks of a planner; the rib line and the skull spiral both provide it."""

    kind: str

    def initial(self, p_now_bone_mm: np.ndarray, a_p: float) -> Waypoints:
        """The first buffer from the tip's bone-frame position [mm] at depth or pitch ``a_p`` [mm]."""

    def replan(self, p_ref_bone_mm: np.ndarray, a_p: float, cutting: bool) -> Waypoints | str:
        """A new buffer from the reference pose at ``a_p``, or the reason the change is refused."""

    def dura_limit_z_mm(self, p_bone_mm: np.ndarray, margin_mm: float = 0.0) -> float:
        """Lowest allowed tip height [mm] at this point."""

    def follow(self, waypoints: Waypoints, i_next: int) -> None:
        """The servo is cutting towards waypoint ``i_next`` of ``waypoints`` (a spiral tracks its phase)."""
