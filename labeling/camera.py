"""Pinhole projection of world points (robot base frame) into the thermal image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics [px] and the 4x4 world->camera transform (OpenCV axes: x right, y down, z forward)."""

    fx: float
    fy: float
    cx: float
    cy: float
    world_to_camera: np.ndarray
    width: int
    height: int

    @classmethod
    def from_calibration(cls, cal: dict, width: int, height: int) -> "CameraModel":
        try:
            T = np.asarray(cal["world_to_camera"], dtype=float)
            model = cls(float(cal["fx"]), float(cal["fy"]), float(cal["cx"]), float(cal["cy"]), T, int(width),
                        int(height))
        except KeyError as exc:
            raise ValueError(f"camera calibration lacks {exc.args[0]!r}") from None
        if T.shape != (4, 4):
            raise ValueError(f"calibration world_to_camera must be 4x4, got {T.shape}")
        return model

    def project(self, points_m) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``(n, 2)`` (u, v) and depth ``(n,)`` [m] of world points ``(n, 3)`` [m].

        Examples
        --------
        >>> cam = CameraModel(100.0, 100.0, 50.0, 40.0, np.eye(4), 100, 80)
        >>> uv, z = cam.project([[0.01, -0.02, 0.5]])
        >>> uv.round(3).tolist(), z.tolist()
        ([[52.0, 36.0]], [0.5])
        """
        p = np.atleast_2d(np.asarray(points_m, dtype=float))
        if p.shape[-1] != 3:
            raise ValueError(f"points_m must be shaped (n, 3), got {p.shape}")
        pc = p @ self.world_to_camera[:3, :3].T + self.world_to_camera[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * pc[:, 0] / z + self.cx, self.fy * pc[:, 1] / z + self.cy], axis=1)
        return uv, z

    def in_view(self, uv: np.ndarray, z: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        return ((z > 0) & (uv[:, 0] >= margin_px) & (uv[:, 0] <= self.width - 1 - margin_px)
                & (uv[:, 1] >= margin_px) & (uv[:, 1] <= self.height - 1 - margin_px))
