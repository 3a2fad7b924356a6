"""Constants of the paper's rig (RL-MACRO, section III) and the action ranges of its dataset grid.

The rig: KUKA LBR iiwa 14 with a spindle and a 4 mm ball-end cutter, a 6-axis dynamometer and a
microphone digitised by an NI-9220, an InfiRay thermal camera, a Beckhoff I/O module for the spindle.
"""

from __future__ import annotations

DAQ_FS_HZ: int = 51_200
"""Sample rate of force and microphone channels [Hz] (NI-9220 simultaneous sampling)."""

FORCE_CHANNELS: tuple[str, ...] = ("fx", "fy", "fz", "mx", "my", "mz")
"""Dynamometer channels: forces [N] on ai0..ai2, moments [N m] on ai3..ai5."""

FORCE_UNITS: dict[str, str] = {"fx": "N", "fy": "N", "fz": "N", "mx": "N m", "my": "N m", "mz": "N m"}

AUDIO_CHANNEL: str = "p"
"""Microphone sound pressure [Pa] on ai6."""

IR_WIDTH: int = 256
IR_HEIGHT: int = 192
IR_FPS: float = 25.0
IR_KELVIN_SCALE: int = 64
"""Raw IR pixels are uint16 Kelvin x 64 (InfiRay radiometric format)."""

STATE_RATE_HZ: float = 100.0
"""Robot and spindle state rate [Hz]."""

N_JOINTS: int = 7

ADC_BITS: int = 16
ADC_RANGE_V: float = 10.0
ADC_LSB_V: float = 2 * ADC_RANGE_V / 2**ADC_BITS
"""One code of the NI-9220's 16-bit +-10 V converter [V]."""

# The paper's offline grid (section IV-A): 5 feeds x 4 speeds x 3 depths = 60 settings.
GRID_V_F_MM_S: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0)
GRID_N_RPM: tuple[float, ...] = (15000.0, 20000.0, 25000.0, 30000.0)
GRID_A_P_MM: tuple[float, ...] = (0.5, 1.0, 1.5)

# Ranges a policy acts in (those of the grid) and the limits the recorder accepts.
ACTION_RANGES: dict[str, tuple[float, float]] = {"v_f": (1.0, 5.0), "n": (15000.0, 30000.0), "a_p": (0.5, 1.5)}
RIG_LIMITS: dict[str, tuple[float, float]] = {"v_f": (0.2, 8.0), "n": (5000.0, 40000.0), "a_p": (0.1, 2.0)}
ACTION_UNITS: dict[str, str] = {"v_f": "mm/s", "n": "rpm", "a_p": "mm"}

# Paper's safety thresholds (section V-A).
F_MAX_N: float = 27.0
"""The policy's force threshold F_max [N] (eq. 9; the runtime's hard limit sits a margin above it)."""
DT_MAX_C: float = 30.0
"""The policy's temperature-rise threshold dT_max [C] (eq. 9)."""

CUTTER_RADIUS_MM: float = 2.0
"""Radius R of the 4 mm ball-end cutter [mm] (section III; eq. 8's contact angle)."""


def rig_limits_low_high() -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``RIG_LIMITS`` as (lowest, highest) (v_f mm/s, n rpm, a_p mm) triples."""
    keys = ("v_f", "n", "a_p")
    return tuple(RIG_LIMITS[k][0] for k in keys), tuple(RIG_LIMITS[k][1] for k in keys)


def check_action(v_f: float, n: float, a_p: float) -> None:
    """Raise ``ValueError`` naming the first action value outside the rig's limits."""
    for name, value in (("v_f", v_f), ("n", n), ("a_p", a_p)):
        lo, hi = RIG_LIMITS[name]
        if not (lo <= float(value) <= hi):
            unit = ACTION_UNITS[name]
            raise ValueError(f"{name}={value:g} {unit} is outside the rig's limits [{lo:g}, {hi:g}] {unit}")


def paper_grid() -> list[tuple[float, float, float]]:
    """The 60 (v_f [mm/s], n [rpm], a_p [mm]) settings of the paper's offline campaign."""
    return [(v, n, a) for a in GRID_A_P_MM for n in GRID_N_RPM for v in GRID_V_F_MM_S]
