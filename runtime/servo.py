"""Adaptive velocity servo with composite arc-length interpolation (paper eqs. 16-20, Algorithm 2).

The pure functions are the equations; :class:`VelocityServo` runs them against a waypoint buffer
(:class:`runtime.planner.path.Waypoints`) and the IK of :mod:`runtime.kinematics`. Lengths in mm,
times in s, speeds in mm/s inside the servo; the robot interface is in m and rad.
"""

from __future__ import annotations

import math

import numpy as np

from .config import ServoConfig
from .kinematics import IiwaKinematics, quat_to_rot, rotation_angle, slerp


def clamp_period(dt_meas_s: float, dt_min_s: float, dt_max_s: float) -> float:
    """Control period Delta t_k = clip(Delta t_meas, dt_min, dt_max) [s] (isolates scheduling jitter)."""
    if not dt_min_s <= dt_max_s:
        raise ValueError(f"dt_min_s {dt_min_s} must be <= dt_max_s {dt_max_s}")
    return min(max(float(dt_meas_s), dt_min_s), dt_max_s)


def smooth_speed(v_prev: float, v_ref: float, a_max: float, dt_s: float) -> float:
    """Eq. 16: v_k = v_{k-1} + clip(v_ref - v_{k-1}, -a_max dt, a_max dt) [mm/s]; ``a_max`` [mm/s^2]."""
    if a_max <= 0 or dt_s <= 0:
        raise ValueError(f"a_max ({a_max}) and dt_s ({dt_s}) must be > 0")
    lim = a_max * dt_s
    return v_prev + min(max(v_ref - v_prev, -lim), lim)


def composite_arc(dp_mm: float, theta_rad: float, w_r_mm_per_rad: float) -> float:
    """Eq. 17: d_k = sqrt(|p_{k+1} - p_k|^2 + (w_R theta_k)^2) [mm]."""
    return math.sqrt(dp_mm * dp_mm + (w_r_mm_per_rad * theta_rad) ** 2)


def interpolation_ratio(ds_mm: float, d_mm: float, eps: float = 1e-6) -> float:
    """Eq. 18: eta_k = min(Delta s_k / max(d_k, eps), 1)."""
    if ds_mm < 0:
        raise ValueError(f"ds_mm must be >= 0, got {ds_mm}")
    return min(ds_mm / max(d_mm, eps), 1.0)


def speed_ema(ds_acc_mm: float, dt_s: float, v_bar_prev: float, lambda_v: float) -> float:
    """Eq. 19: v_bar_k = lambda_v Delta s_acc / Delta t + (1 - lambda_v) v_bar_{k-1} [mm/s]."""
    if dt_s <= 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    return lambda_v * ds_acc_mm / dt_s + (1.0 - lambda_v) * v_bar_prev


def adaptive_gain(v_k: float, v_bar_k: float, k_prev: float, lambda_k: float, k_min: float, k_max: float,
                  eps: float = 1e-6) -> float:
    """Eq. 20: K_k = lambda_K clip(v_k / max(v_bar_k, eps), K_min, K_max) + (1 - lambda_K) K_{k-1}."""
    ratio = min(max(v_k / max(v_bar_k, eps), k_min), k_max)
    return lambda_k * ratio + (1.0 - lambda_k) * k_prev


class VelocityServo:
    """Algorithm 2's servo part: advance a reference pose along the waypoints at the smoothed feed.

    State: reference pose ``p_ref_mm`` (bone-frame-free world mm) and ``quat_ref``, next waypoint
    index, v_k, v_bar_k, K_k, the last commanded joints. The planner swaps the waypoints on a re-plan;
    the first new waypoint is the current reference pose, so the commanded path stays C0.
    """

    def __init__(self, cfg: ServoConfig, kin: IiwaKinematics, q0: np.ndarray, waypoints) -> None:
        self.cfg, self.kin = cfg, kin
        self.q_cmd = np.array(q0, dtype=float)
        p, r = kin.fk(self.q_cmd)
        self.p_cmd_m = p  # tool position of q_cmd [m]
        self.p_ref_mm = p * 1e3
        from .kinematics import rot_to_quat

        self.quat_ref = rot_to_quat(r)
        self.v = 0.0
        self.v_bar = 0.0
        self.gain = 1.0
        self.v_ref = 0.0
        self.s_done_mm = 0.0
        self._p_meas_prev: np.ndarray | None = None
        self.set_waypoints(waypoints)

    def set_waypoints(self, waypoints) -> None:
        """Replace the buffer; the path continues from the current reference pose to waypoint 0."""
        self.wp = waypoints
        self.i_next = 0
        if self.quat_ref @ waypoints.quat[0] < 0:
            self.quat_ref = -self.quat_ref

    @property
    def finished(self) -> bool:
        """True when the reference pose has reached the last waypoint."""
        return self.i_next >= len(self.wp)

    def advance(self, ds_mm: float) -> None:
        """Move the reference pose ``ds_mm`` of composite arc along the buffer (eqs. 17-18)."""
        cfg, wp = self.cfg, self.wp
        while ds_mm > 0 and self.i_next < len(wp):
            p1, q1 = wp.pos_mm[self.i_next], wp.quat[self.i_next]
            dp = p1 - self.p_ref_mm
            d = composite_arc(math.sqrt(float(dp @ dp)), rotation_angle(self.quat_ref, q1), cfg.w_r_mm_per_rad)
            eta = interpolation_ratio(ds_mm, d, cfg.eps)
            if eta >= 1.0:
                self.p_ref_mm = p1.copy()
                self.quat_ref = q1 if self.quat_ref @ q1 >= 0 else -q1
                self.i_next += 1
                ds_mm -= d
                self.s_done_mm += d
            else:
                self.p_ref_mm = self.p_ref_mm + eta * dp
                self.quat_ref = slerp(self.quat_ref, q1, eta)
                self.s_done_mm += ds_mm
                ds_mm = 0.0

    def step(self, dt_meas_s: float, p_meas_m: np.ndarray | None, hold: bool = False) -> tuple[np.ndarray, str | None]:
        """One servo tick. Returns the joint command (7,) [rad] and ``None``, or the previous command and
        the reason the new one was refused (limits, IK failure).

        ``hold`` commands v_ref = 0 for this tick (the safety supervisor's hold).
        """
        cfg = self.cfg
        dt = clamp_period(dt_meas_s, cfg.dt_min_s, cfg.dt_max_s)
        self.v = smooth_speed(self.v, 0.0 if hold else self.v_ref, cfg.a_max_mm_s2, dt)
        p_prev, q_prev_ref, i_prev, s_prev = self.p_ref_mm, self.quat_ref, self.i_next, self.s_done_mm
        ds = self.gain * self.v * dt
        for _ in range(cfg.max_step_halvings + 1):
            self.advance(ds)
            q_d, err = self.kin.ik(self.p_ref_mm * 1e-3, quat_to_rot(self.quat_ref), self.q_cmd, cfg.ik_iters,
                                   cfg.ik_tol_m)
            reason = self.kin.within_limits(q_d, self.q_cmd, dt)
            if reason is None and err > cfg.ik_max_error_m:
                reason = f"inverse kinematics did not converge (pose error {err:.2e})"
            if reason is None:
                break
            self.p_ref_mm, self.quat_ref, self.i_next, self.s_done_mm = p_prev, q_prev_ref, i_prev, s_prev
            if "velocity" not in reason:
                return self.q_cmd, reason
            ds *= 0.5  # a joint would move too fast this tick: take a shorter step along the same path
        else:
            return self.q_cmd, reason
        self.q_cmd = q_d
        self.p_cmd_m = self.kin.last_ik_position_m
        if p_meas_m is not None:
            p_meas = np.asarray(p_meas_m, dtype=float) * 1e3
            if self._p_meas_prev is not None:
                d = p_meas - self._p_meas_prev
                self.v_bar = speed_ema(math.sqrt(float(d @ d)), dt, self.v_bar, cfg.lambda_v)
                if self.v > cfg.eps and not hold:
                    self.gain = adaptive_gain(self.v, self.v_bar, self.gain, cfg.lambda_k, cfg.k_min, cfg.k_max,
                                              cfg.eps)
            self._p_meas_prev = p_meas
        return self.q_cmd, None
