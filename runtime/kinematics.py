"""KUKA LBR iiwa 14 kinematics from the shipped URDF (pinocchio): FK, Jacobian, damped-least-squares IK.

The URDF is ``data/robots/iiwa14.urdf``; the end frame is ``tool0`` (the cutter tip). All state that
pinocchio needs per call (its ``Data`` object, the Jacobian buffer) is created once, so a warm-started
IK step allocates only small numpy temporaries.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

URDF_PATH = Path(__file__).resolve().parents[1] / "data" / "robots" / "iiwa14.urdf"
TOOL_FRAME = "tool0"
#: tool pointing straight down: rotation of pi about the world y axis
R_TOOL_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])


class IiwaKinematics:
    """Forward kinematics, Jacobian and DLS inverse kinematics of the iiwa 14 to ``tool0``.

    Parameters
    ----------
    urdf : path, optional
        Robot description (default: the shipped ``data/robots/iiwa14.urdf``).
    damping : float
        DLS damping lambda [m] in dq = J^T (J J^T + lambda^2 I)^-1 e.
    """

    def __init__(self, urdf: str | Path = URDF_PATH, damping: float = 1e-3) -> None:
        urdf = Path(urdf)
        if not urdf.is_file():
            raise ValueError(f"urdf {urdf} does not exist")
        if not damping > 0:
            raise ValueError(f"damping must be > 0, got {damping}")
        self.model = pin.buildModelFromUrdf(str(urdf))
        if self.model.nq != 7:
            raise ValueError(f"urdf {urdf} has {self.model.nq} joints, expected 7")
        self.data = self.model.createData()
        self.frame_id = self.model.getFrameId(TOOL_FRAME)
        if self.frame_id >= self.model.nframes:
            raise ValueError(f"urdf {urdf} has no frame {TOOL_FRAME!r}")
        self.q_lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.v_max = np.array(self.model.velocityLimit, dtype=float)
        self.damping2 = float(damping) ** 2
        self._eye6 = np.eye(6)
        self._e = np.empty(6)
        self.last_ik_position_m: np.ndarray | None = None

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose for joints ``q`` (7,) [rad] -> position (3,) [m] and rotation (3, 3) in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        m = self.data.oMf[self.frame_id]
        return m.translation.copy(), m.rotation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Tool Jacobian (6, 7) [linear; angular] in the world-aligned frame at the tool tip (after ``fk(q)``)."""
        pin.computeJointJacobians(self.model, self.data, q)
        return pin.getFrameJacobian(self.model, self.data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)

    def ik(self, p_target: np.ndarray, r_target: np.ndarray, q_seed: np.ndarray, max_iters: int = 3,
           tol_m: float = 1e-7) -> tuple[np.ndarray, float]:
        """Damped-least-squares IK seeded from ``q_seed`` (the previous solution).

        Parameters
        ----------
        p_target : (3,) [m]; r_target : (3, 3) rotation; q_seed : (7,) [rad]
        max_iters : int
            Newton steps at most (one usually suffices at 100 Hz when warm-started).
        tol_m : float
            Stop when the pose error norm (position m, rotation rad) is below this.

        Returns
        -------
        q : (7,) [rad], error : float
            Solution and its remaining pose error norm. ``last_ik_position_m`` keeps the tool position
            (3,) [m] of that solution, so a caller need not run the forward kinematics again.
        """
        q = np.array(q_seed, dtype=float)
        model, data, fid, e = self.model, self.data, self.frame_id, self._e
        for it in range(max_iters + 1):
            pin.computeJointJacobians(model, data, q)  # joint placements and Jacobians in one pass
            m = pin.updateFramePlacement(model, data, fid)
            e[:3] = p_target - m.translation
            e[3:] = pin.log3(r_target @ m.rotation.T)
            err = math.sqrt(float(e @ e))
            if err < tol_m or it == max_iters:
                break
            j = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            q += j.T @ np.linalg.solve(j @ j.T + self.damping2 * self._eye6, e)
        self.last_ik_position_m = m.translation.copy()
        return q, err

    def within_limits(self, q: np.ndarray, q_prev: np.ndarray, dt_s: float) -> str | None:
        """``None`` if ``q`` is inside the position limits and reachable from ``q_prev`` in ``dt_s`` within
        the velocity limits; otherwise the reason (names the joint)."""
        out = (q < self.q_lower) | (q > self.q_upper)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            return f"joint a{i + 1} position {q[i]:.3f} rad outside its limits"
        vel = np.abs(q - q_prev) / max(dt_s, 1e-9)
        fast = vel > self.v_max
        if fast.any():
            i = int(np.flatnonzero(fast)[0])
            return f"joint a{i + 1} velocity {vel[i]:.3f} rad/s above its limit {self.v_max[i]:.3f}"
        return None


def rot_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (qx, qy, qz, qw)."""
    return np.array(pin.Quaternion(np.asarray(r, dtype=float)).coeffs(), dtype=float)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (qx, qy, qz, qw) -> rotation matrix (3, 3) (normalised first; a zero one is refused)."""
    quat = pin.Quaternion(np.asarray(q, dtype=float))
    if not quat.norm() > 1e-12:
        raise ValueError(f"quaternion {tuple(q)} has no direction (norm {quat.norm():.3g})")
    return quat.normalized().toRotationMatrix()


def hemisphere_consistent(quats: np.ndarray) -> np.ndarray:
    """Flip quaternions (n, 4) so consecutive ones have a non-negative dot product (no 2 pi jumps)."""
    q = np.array(quats, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"quats must have shape (n, 4), got {q.shape}")
    if len(q) > 1:  # flip i when q_i . q'_(i-1) < 0: the running product of the signs of q_i . q_(i-1)
        d = np.einsum("ij,ij->i", q[1:], q[:-1])
        q[1:] *= np.cumprod(np.where(d < 0, -1.0, 1.0))[:, None]
    return q


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions (shortest arc), ``u`` in [0, 1]."""
    d = float(q0 @ q1)
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(min(d, 1.0))
    s = math.sin(th)
    return (math.sin((1 - u) * th) / s) * q0 + (math.sin(u * th) / s) * q1


def rotation_angle(q0: np.ndarray, q1: np.ndarray) -> float:
    """Relative rotation angle theta [rad] of R1 R0^T from unit quaternions (eq. 17's theta_k)."""
    return 2.0 * math.acos(min(1.0, abs(float(q0 @ q1))))
