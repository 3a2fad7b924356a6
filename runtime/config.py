"""Frozen configuration of the closed loop: servo (Algorithm 2), safety supervisor, decision loop, trials."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from acq.rig import TWIN_PROFILES
from schemas.rig import DT_MAX_C, F_MAX_N  # the policy's safety thresholds (paper sec. V), one home
from training.observer.groove_heat import GrooveHeatConfig

from .ir_correction import IrCorrectionConfig
from .safety_filter import FilterConfig


@dataclass(frozen=True)
class ServoConfig:
    """Velocity servo (eqs. 16-20). Periods in s, speeds in mm/s, accelerations in mm/s^2.

    ``w_r_mm_per_rad`` is w_R of eq. 17 (maps rotation to path length); ``lambda_v`` and ``lambda_k``
    the EMA weights of eqs. 19-20; ``k_min``/``k_max`` the gain clip. When a step would move a joint
    faster than its limit, it is halved up to ``max_step_halvings`` times before the command is refused.
    """

    rate_hz: float = 100.0
    dt_min_s: float = 0.005
    dt_max_s: float = 0.02
    a_max_mm_s2: float = 20.0
    w_r_mm_per_rad: float = 5.0
    lambda_v: float = 0.2
    lambda_k: float = 0.05
    k_min: float = 0.8
    k_max: float = 1.25
    eps: float = 1e-6
    ik_iters: int = 2
    ik_tol_m: float = 1e-7
    ik_max_error_m: float = 1e-4
    approach_mm_s: float = 8.0
    retract_mm_s: float = 10.0
    max_step_halvings: int = 4

    def __post_init__(self):
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not 0 < self.dt_min_s <= self.dt_max_s:
            raise ValueError(f"need 0 < dt_min_s <= dt_max_s, got {self.dt_min_s}, {self.dt_max_s}")
        if not 0 < self.k_min <= 1.0 <= self.k_max:
            raise ValueError(f"need 0 < k_min <= 1 <= k_max, got {self.k_min}, {self.k_max}")
        for name in ("lambda_v", "lambda_k"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)}")
        if not self.a_max_mm_s2 > 0:
            raise ValueError(f"a_max_mm_s2 must be > 0, got {self.a_max_mm_s2}")


@dataclass(frozen=True)
class SafetyConfig:
    """Hard limits sit ``*_margin`` above the policy thresholds; watchdog timeouts in s.

    ``thermal_hold``: hold the feed while max(dT_hat, thermal bound) is above ``dT_max_c``, until it is
    ``thermal_hysteresis_c`` below; retract when a dwell lasts longer than ``thermal_hold_max_s``.
    ``dwell_margin_c``: the dwell starts this far above ``dT_max_c`` (a trial with the safety filter sets
    it to the filter's ``dwell_margin_c``, so the dwell is the layer behind the filter, not in front).
    The force hard limit retracts when F_rms stays above it ``force_persist_s`` (0.05 s: two feature
    windows) or exceeds it by ``force_spike_margin_n`` at once.
    """

    f_max_n: float = F_MAX_N
    dT_max_c: float = DT_MAX_C
    force_margin_n: float = 13.0
    dT_margin_c: float = 8.0
    daq_timeout_s: float = 0.1
    camera_timeout_s: float = 0.5
    robot_timeout_s: float = 0.1
    frozen_window_s: float = 0.1
    hold_s: float = 0.3
    tracking_limit_mm: float = 1.5
    dura_margin_mm: float = 0.3
    min_clearance_mm: float = 0.3
    retract_mm: float = 5.0
    dT_hat_range_c: tuple[float, float] = (-10.0, 150.0)
    thermal_hold: bool = True
    thermal_hysteresis_c: float = 2.0
    thermal_hold_max_s: float = 30.0
    dwell_margin_c: float = 0.0
    force_persist_s: float = 0.05
    force_spike_margin_n: float = 10.0

    @property
    def force_limit_n(self) -> float:
        return self.f_max_n + self.force_margin_n

    @property
    def dT_limit_c(self) -> float:
        return self.dT_max_c + self.dT_margin_c

    def __post_init__(self):
        for name in ("force_margin_n", "dT_margin_c", "dura_margin_mm", "min_clearance_mm", "thermal_hysteresis_c",
                     "dwell_margin_c", "force_persist_s", "force_spike_margin_n"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("daq_timeout_s", "camera_timeout_s", "robot_timeout_s", "hold_s", "retract_mm",
                     "tracking_limit_mm", "frozen_window_s", "thermal_hold_max_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class TrialConfig:
    """One ``runtime run``: ``trials`` repeats on one specimen of the learned policy or, with
    ``constant``, of the bundle's constant baseline.

    ``rig`` is ``"twin"`` or the path of a rig file (every device a real backend; the loop then runs on
    the wall clock); ``registration`` is the specimen registration file (needed with a rig file; on the
    twin the plant's geometry is used when it is None). ``constant_from``, with ``constant``: a folder of
    learned trials whose temporal mean action (this specimen and protocol) replaces the bundle's
    constant, as the paper defines the baseline (:mod:`runtime.baseline`). Repeat k cuts transect k of the
    specimen (another line across the rib, another flap position on the skull) with seed ``seed + k``;
    ``twin_profile`` picks the twin's nuisances (``realistic`` or ``ideal``) and ``tool_wear_mm3`` the burr's
    earlier use (0: a new burr) when the twin is in the rig; ``specimen_file`` a specimen file whose constants
    the twin takes (``acq.specimen_file``, e.g. from ``acq twin-calibrate``). ``filter`` is the safety filter
    (:mod:`runtime.safety_filter`) between the learned policy and the devices; the constant baselines are
    sent unfiltered (they are the paper's fixed parameters), with the supervisor still over them.
    ``ir_correction``: the camera's sparse labels correct the observer's bias for the safety layers
    (:mod:`runtime.ir_correction`; nothing happens on a rig without a camera). ``groove_heat``: the thermal
    bound adds the heat earlier laps left where the tool cuts (:mod:`training.observer.groove_heat`;
    ``--no-groove-heat`` turns it off)."""

    policy: Path | None  # None: no policy bundle (only the Gymnasium environments, where the agent acts)
    observer: Path
    out: Path
    specimen: str = "rib-02"
    rig: str = "twin"
    trials: int = 3
    constant: bool = False
    protocol: str = "line"
    seed: int = 0
    decision_hz: float = 10.0
    servo: ServoConfig = field(default_factory=ServoConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    max_duration_s: float | None = None
    realtime: bool = False
    overwrite: bool = False
    initial_action: tuple[float, float, float] | None = None
    depth_deadband_mm: float = 0.1
    registration: Path | None = None
    constant_from: Path | None = None
    twin_profile: str = "realistic"
    tool_wear_mm3: float = 0.0
    specimen_file: Path | None = None
    filter: FilterConfig = field(default_factory=FilterConfig)
    ir_correction: IrCorrectionConfig = field(default_factory=IrCorrectionConfig)
    groove_heat: GrooveHeatConfig = field(default_factory=GrooveHeatConfig)

    def __post_init__(self):
        if self.twin_profile not in TWIN_PROFILES:
            raise ValueError(f"twin_profile must be one of {TWIN_PROFILES}, got {self.twin_profile!r}")
        if self.constant_from is not None and not self.constant:
            raise ValueError("constant_from (--constant-from) needs constant (--constant)")
        if self.protocol not in ("line", "spiral"):
            raise ValueError(f"protocol must be 'line' or 'spiral', got {self.protocol!r}")
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if not self.decision_hz > 0 or self.decision_hz > self.servo.rate_hz:
            raise ValueError(f"decision_hz must be in (0, servo rate {self.servo.rate_hz}], got {self.decision_hz}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("policy", "observer", "out", "registration", "constant_from", "specimen_file"):
            d[k] = None if d[k] is None else str(d[k])
        return d
