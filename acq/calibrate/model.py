"""The calibration's model: the twin's own force and heat physics run along each session's recorded path.

Per session the removal map is replayed once (``SessionTrace.replay``); for a candidate set of constants
``twin.response.path_response`` then gives the mean force, its expected mean square and the surface rise
per tick, which are reduced to what the session measured: F_rms per feature window (the root of the mean
of the per-tick mean squares over the window's ticks) and dT at each good IR label.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from twin.response import PathKinematics, PlantConstants, path_response
from twin.specimen import Specimen, specimen_from_id

from .data import TICK_S, SessionTrace

#: fitted constants: key -> (table of the specimen file, unit, description)
PARAMS: dict[str, tuple[str, str, str]] = {
    "hardness_cortical": ("specimen", "rel.", "cortical hardness: k_c = U_REF H, U_REF = 4000 N/mm^2"),
    "hardness_cancellous": ("specimen", "rel.", "cancellous hardness"),
    "hardness_diploe": ("specimen", "rel.", "diploe hardness"),
    "thermal_gain_k_per_w": ("twin", "K/W", "thermal gain G_TH"),
    "fast_travel_mm": ("twin", "mm", "fast-lag travel L_FAST (tau_fast = L / v_f)"),
    "tau_slow_s": ("twin", "s", "slow-lag time constant"),
    "w_fast": ("twin", "", "fast-lag weight"),
    "wear_gain": ("twin", "", "burr wear gain"),
    "label_offset_k": ("fit", "K", "bias of the IR labels (mean of the hottest noisy pixels); not written"),
    "ir_latency_s": ("fit", "s", "camera latency left after its configured value; not written"),
}
#: constants fitted as they are (may be <= 0); the others are fitted as logarithms
LINEAR = ("label_offset_k", "ir_latency_s")
_LAYER_PARAM = {1: "hardness_cortical", 2: "hardness_cancellous", 3: "hardness_diploe"}
_THERMAL = {"thermal_gain_k_per_w": "gain_k_per_w", "fast_travel_mm": "fast_travel_mm", "tau_slow_s": "tau_slow_s",
            "w_fast": "w_fast"}


@dataclass(frozen=True)
class Base:
    """What the fit starts from and holds fixed: the specimen's own parameters (id, or a base specimen
    file's overrides), plant constants, and the burr-wear constants."""

    specimen_id: str
    overrides: dict
    constants: PlantConstants
    wear_gain: float = 0.30
    wear_scale_mm3: float = 1500.0

    def specimen(self, transect: int | None, values: dict[str, float]) -> Specimen:
        """The specimen along ``transect`` with the base overrides and the fitted hardnesses."""
        hard = {k: v for k, v in values.items() if PARAMS[k][0] == "specimen"}
        return specimen_from_id(self.specimen_id, transect=transect, overrides={**self.overrides, **hard})

    def plant_constants(self, values: dict[str, float]) -> PlantConstants:
        th = replace(self.constants.thermal, **{_THERMAL[k]: v for k, v in values.items() if k in _THERMAL})
        return replace(self.constants, thermal=th)

    def start(self, name: str) -> float:
        """The starting value of constant ``name`` (the twin's or the base's)."""
        if PARAMS[name][0] == "specimen":
            return float(getattr(self.specimen(None, {}), name))
        if name == "wear_gain":
            return self.wear_gain
        if name in LINEAR:
            return 0.0
        return float(getattr(self.constants.thermal, _THERMAL[name]))


def free_params(traces: list[SessionTrace], kins: list[PathKinematics], fit_wear: bool, fit_w_fast: bool) -> list[str]:
    """The constants the sessions can identify: the hardness of each layer cut for at least 0.2 s, the
    thermal gain and time constants, the fast weight and the burr wear when asked (and the burr wears)."""
    cut_ticks = {code: sum(int(np.count_nonzero((k.layer == code) & k.cut)) for k in kins) for code in _LAYER_PARAM}
    names = [_LAYER_PARAM[c] for c in sorted(_LAYER_PARAM) if cut_ticks[c] >= 20]
    names += ["thermal_gain_k_per_w", "fast_travel_mm", "tau_slow_s", "label_offset_k", "ir_latency_s"]
    if fit_w_fast:
        names.append("w_fast")
    if fit_wear and any(t.burr_wear for t in traces):
        names.append("wear_gain")
    return names


def simulate(trace: SessionTrace, kin: PathKinematics, base: Base, values: dict[str, float]) -> tuple[np.ndarray, ...]:
    """Model F_rms per window [N] and dT at each label [K] of one session for the constants ``values``."""
    spec = base.specimen(trace.transect, values)
    wear = (values.get("wear_gain", base.wear_gain), base.wear_scale_mm3) if trace.burr_wear else None
    out = path_response(kin, spec, base.plant_constants(values), irrigation_scale=trace.irrigation_scale,
                        tool_wear_mm3=trace.tool_wear_mm3, wear=wear, radius_mm=trace.cutter_radius_mm,
                        flutes=trace.flutes)
    ms = out["force_ms"]
    csum = np.concatenate([[0.0], np.cumsum(ms)])
    lo = np.clip(trace.win_ticks[:, 0], 0, len(ms))
    hi = np.clip(trace.win_ticks[:, 1], lo + 1, len(ms))
    f_rms = np.sqrt((csum[hi] - csum[lo]) / np.maximum(hi - lo, 1))
    ticks = trace.label_tick - values.get("ir_latency_s", 0.0) / TICK_S
    # the rise a tick's power brings holds at the tick's end; a fresh state (0 K) at the first tick's start
    d_t = np.interp(ticks, np.arange(len(out["dT"]) + 1, dtype=float), np.r_[0.0, out["dT"]])
    return f_rms, d_t + values.get("label_offset_k", 0.0)
