"""Twin profiles: which of a real lab's nuisances the plant models, and their sizes.

``TwinProfile.ideal()`` switches every nuisance off and reproduces the plant as it was before profiles
existed, bit for bit. ``TwinProfile.realistic()`` (the suite's default) switches all of them on:

- ``burr_wear``: the burr dulls with the volume it has removed; specific cutting energy, and with it
  force, torque, power and heat, grow as ``1 + wear_gain (1 - exp(-V / wear_scale_mm3))``.
- ``irrigation_variation``: the saline flow varies between sessions (log-normal session mean) and
  within one (Ornstein-Uhlenbeck process on log flow); the heat attenuation is a saturating function of
  flow (``twin.thermal.irrigation_attenuation``).
- ``force_drift``: a per-session zero offset per dynamometer channel (present from t = 0, removed by a
  tare) plus a thermal drift proportional to the dynamometer's warm-up under the running spindle (not
  removed by a tare).
- ``acoustic_background``: suction and room noise at the microphone, broadband with a low-frequency
  emphasis and a slowly varying level.
- ``spindle_droop``: the speed the cutter turns at sags under the previous tick's cutting torque, and
  the cutting model sees that speed.
- ``emissivity_uncertainty``: the true emissivity of the wet bone differs per session from the value
  the lab enters; the camera renders with the true one.

One more switch is physics rather than a nuisance, and stays off in ``realistic``: ``lap_heat``, the heat
an earlier pass leaves in the bone where the tool comes back (``twin.lap_heat``; a skull spiral's next
lap). Its size is an assumption, so ``realistic-lap-heat`` (``realistic`` plus it) is a profile of its own.

``docs/twin.md`` ("Profiles: ideal and realistic") gives the source or reasoning for every number.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

#: names :meth:`TwinProfile.from_name` accepts
PROFILES = ("realistic", "ideal", "realistic-lap-heat")

#: the nuisance switches of ``realistic``, one boolean field each
NUISANCES = ("burr_wear", "irrigation_variation", "force_drift", "acoustic_background", "spindle_droop",
             "emissivity_uncertainty")
#: every switch: the nuisances and the groove's residual heat
SWITCHES = NUISANCES + ("lap_heat",)


@dataclass(frozen=True)
class TwinProfile:
    """Which lab nuisances the twin plant models, and their parameters (units in the names).

    Parameters
    ----------
    name : str
        Label written to the manifest (``"realistic"``, ``"ideal"`` or a caller's own).
    burr_wear : bool
        Specific cutting energy grows with the volume the burr has removed.
    wear_gain : float
        Relative rise of the specific cutting energy of a fully dulled burr (0.30 = +30 %).
    wear_scale_mm3 : float
        Removed volume [mm^3] over which the wear develops (e-folding volume).
    irrigation_variation : bool
        Saline flow varies between and within sessions.
    irrigation_session_sigma : float
        Standard deviation of the log of the session's mean flow relative to the nominal flow.
    irrigation_within_sigma : float
        Stationary standard deviation of the log flow within a session.
    irrigation_tau_s : float
        Correlation time [s] of the within-session flow variation.
    force_drift : bool
        Per-session zero offset and thermal drift of the dynamometer channels.
    force_offset_max_n, moment_offset_max_n_m : float
        Largest zero offset [N] of fx, fy, fz and [N m] of mx, my, mz (uniform, per channel and session).
    dyn_warm_k : float
        Temperature rise [K] the dynamometer settles at with the spindle running at 20 000 rpm.
    dyn_warm_tau_s : float
        Time constant [s] of that warm-up.
    force_thermal_n_per_k, moment_thermal_n_m_per_k : float
        Largest thermal sensitivity [N/K] of the force and [N m/K] of the moment channels (uniform with a
        random sign, per channel and session).
    acoustic_background : bool
        Suction and room noise at the microphone.
    background_spl_db : float
        Mean level [dB SPL re 20 uPa] of that noise.
    background_level_sd_db, background_level_tau_s : float
        Standard deviation [dB] and correlation time [s] of its slowly varying level.
    background_corner_hz : float
        Corner frequency [Hz] of the low-pass part of its spectrum.
    background_lf_share : float
        Share of the low-pass part in the (unit-normalised) shape, 0..1.
    spindle_droop : bool
        The cutting model sees the ramped speed minus the droop under the previous tick's torque.
    droop_rpm_per_n_cm : float
        Speed lost per N cm of cutting torque [rpm / (N cm)].
    emissivity_uncertainty : bool
        The true emissivity of the bone is drawn per session.
    emissivity_range : tuple of float
        Range (low, high) of that uniform draw.
    lap_heat : bool
        The bone keeps the heat of earlier passes where the tool comes back (``twin.lap_heat``).
    """

    name: str
    burr_wear: bool = False
    wear_gain: float = 0.30
    wear_scale_mm3: float = 1500.0
    irrigation_variation: bool = False
    irrigation_session_sigma: float = 0.30
    irrigation_within_sigma: float = 0.15
    irrigation_tau_s: float = 20.0
    force_drift: bool = False
    force_offset_max_n: float = 0.30
    moment_offset_max_n_m: float = 0.03
    dyn_warm_k: float = 3.0
    dyn_warm_tau_s: float = 60.0
    force_thermal_n_per_k: float = 0.10
    moment_thermal_n_m_per_k: float = 0.005
    acoustic_background: bool = False
    background_spl_db: float = 63.0
    background_level_sd_db: float = 2.0
    background_level_tau_s: float = 5.0
    background_corner_hz: float = 300.0
    background_lf_share: float = 0.7
    spindle_droop: bool = False
    droop_rpm_per_n_cm: float = 200.0
    emissivity_uncertainty: bool = False
    emissivity_range: tuple[float, float] = (0.90, 0.98)
    lap_heat: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty str, got {self.name!r}")
        for s in SWITCHES:
            if not isinstance(getattr(self, s), bool):
                raise ValueError(f"{s} must be a bool, got {getattr(self, s)!r}")
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name in SWITCHES or f.name in ("name", "emissivity_range", "background_spl_db"):
                continue
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ValueError(f"{f.name} must be a finite number >= 0, got {val!r}")
        for name in ("wear_scale_mm3", "irrigation_tau_s", "dyn_warm_tau_s", "background_level_tau_s",
                     "background_corner_hz"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.background_lf_share <= 1.0:
            raise ValueError(f"background_lf_share must be in [0, 1], got {self.background_lf_share!r}")
        if not (isinstance(self.background_spl_db, (int, float)) and 0 <= self.background_spl_db <= 120):
            raise ValueError(f"background_spl_db must be in [0, 120] dB SPL, got {self.background_spl_db!r}")
        lo, hi = self.emissivity_range
        if not 0.0 < lo <= hi <= 1.0:
            raise ValueError(f"emissivity_range must satisfy 0 < low <= high <= 1, got {self.emissivity_range!r}")

    @classmethod
    def realistic(cls) -> TwinProfile:
        """Every nuisance on, at the documented sizes (the suite's default); the groove heat off."""
        return cls("realistic", **{s: True for s in NUISANCES})

    @classmethod
    def realistic_lap_heat(cls) -> TwinProfile:
        """``realistic`` plus the groove's residual heat (``twin.lap_heat``)."""
        return replace(cls.realistic(), name="realistic-lap-heat", lap_heat=True)

    @classmethod
    def ideal(cls) -> TwinProfile:
        """Every nuisance off: the plant's output is bit-identical to the plant before profiles."""
        return cls("ideal")

    @classmethod
    def from_name(cls, name: str) -> TwinProfile:
        """The profile called ``name``, one of :data:`PROFILES`."""
        if name == "realistic":
            return cls.realistic()
        if name == "ideal":
            return cls.ideal()
        if name == "realistic-lap-heat":
            return cls.realistic_lap_heat()
        raise ValueError(f"unknown twin profile {name!r}; allowed: {', '.join(PROFILES)}")

    def with_only(self, *switches: str) -> TwinProfile:
        """A copy with only the named nuisance switches on (the parameters kept); for ablations."""
        bad = [s for s in switches if s not in SWITCHES]
        if bad:
            raise ValueError(f"unknown nuisance switch(es) {bad}; allowed: {', '.join(SWITCHES)}")
        return replace(self, name=f"{self.name}[{','.join(switches) or 'none'}]",
                       **{s: s in switches for s in SWITCHES})

    @property
    def any_on(self) -> bool:
        """Whether any switch (a nuisance or the groove heat) is on."""
        return any(getattr(self, s) for s in SWITCHES)

    def to_dict(self) -> dict:
        """Plain JSON-ready dict of every field (for the session manifest)."""
        out = asdict(self)
        out["emissivity_range"] = list(self.emissivity_range)
        return out

