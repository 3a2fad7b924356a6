"""TwinPlant: the whole rig and specimen advanced in 10 ms ticks.

Per tick (Python, tiny): controller callback, joint-position lag with cycle jitter, spindle ramp.
Per advance call (vectorised over all its ticks): batched forward kinematics, the removal map (engaged
depth, layer, hardness), cutting forces, heat, IR frames, and the 51.2 kHz DAQ synthesis. Every random
number comes from :mod:`twin.rng` keyed by (seed, stream, tick segment), and every recursion carries its
state, so any split of time into ``advance_to`` calls gives bit-identical output. A closed loop that needs
the robot every tick and the sensors in blocks advances the per-tick part alone
(``advance_kinematics_to``) and runs the physics of a block of ticks at once (``flush_physics``), with
the same output. The lab nuisances of
the plant's :class:`twin.TwinProfile` (``twin.nuisance``) follow the same rules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import cutting, response, rng, sensors, thermal
from .geometry import blended_hardness, make_geometry
from .ir import EXPOSE_MM, HOLD_MM, IrRenderer
from .kinematics import JOINT_LIMITS_RAD, JOINT_VEL_LIMITS_RAD_S, Q_SEED, R_TOOL_DOWN, fk, ik_dls, rot_to_quat
from .lap_heat import GrooveHeat
from .nuisance import LabNuisances
from .profile import TwinProfile
from .response import PlantConstants
from .rig import TwinRig
from .sound import SoundSynth, below_nyquist
from .specimen import Specimen

#: spindle speed droop per N m of cutting torque seen in the read-out only (nuisance ``spindle_droop`` off)
#: [rpm / (N m)] and speed read-out noise [rpm]
DROOP_RPM_PER_NM = 2000.0
N_NOISE_RPM = 8.0
#: robot joint read-out noise [rad]
Q_NOISE_RAD = 2e-6
#: park position of the tip in the bone frame [mm] (in air, off the specimen edge)
PARK_BONE_MM = (-12.0, 0.0, 3.0)
#: ticks per internal processing chunk (keeps 51.2 kHz arrays cache-resident)
CHUNK_TICKS = 32


@dataclass
class PlantBlock:
    """Output of one ``advance_to`` call (all numpy; times in plant seconds)."""

    daq_first_index: int
    daq_volts: np.ndarray
    ir_t_s: np.ndarray
    ir_raw: np.ndarray
    ir_exposure_t_s: np.ndarray
    ir_occluded: np.ndarray
    robot_t_s: np.ndarray
    q: np.ndarray
    q_cmd: np.ndarray
    tcp_pos: np.ndarray
    tcp_quat: np.ndarray
    tcp_pos_cmd: np.ndarray
    spindle_t_s: np.ndarray
    n_cmd: np.ndarray
    n_meas: np.ndarray
    truth_t_s: np.ndarray
    dT: np.ndarray
    layer: np.ndarray
    hardness: np.ndarray
    depth_mm: np.ndarray
    cutting: np.ndarray
    force_mean_n: np.ndarray
    irrigation_flow_ml_min: np.ndarray
    n_actual: np.ndarray


@dataclass
class RobotTicks:
    """The robot's read-out of some ticks (:meth:`TwinPlant.advance_kinematics_to`); times in plant
    seconds, positions in the robot base frame [m]."""

    robot_t_s: np.ndarray
    q: np.ndarray
    q_cmd: np.ndarray
    tcp_pos: np.ndarray
    tcp_quat: np.ndarray
    tcp_pos_cmd: np.ndarray

    @classmethod
    def join(cls, parts: list[RobotTicks]) -> RobotTicks:
        if len(parts) == 1:
            return parts[0]
        if not parts:
            return cls(np.zeros(0), np.zeros((0, 7)), np.zeros((0, 7)), np.zeros((0, 3)), np.zeros((0, 4)),
                       np.zeros((0, 3)))
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__))


@dataclass
class _Kinematics:
    """Ticks advanced whose physics is still to run: spindle command and ramp, tick noise, tool rotation,
    and the robot's read-out (joint commands included)."""

    k0: int
    n_cmd: np.ndarray
    n_ramp: np.ndarray
    tick_noise: np.ndarray
    rot: np.ndarray
    robot: RobotTicks

    @classmethod
    def join(cls, parts: list[_Kinematics]) -> _Kinematics:
        if len(parts) == 1:
            return parts[0]
        cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in ("n_cmd", "n_ramp", "tick_noise",
                                                                          "rot")}
        return cls(parts[0].k0, robot=RobotTicks.join([p.robot for p in parts]), **cat)

    @classmethod
    def empty(cls, k0: int) -> _Kinematics:
        return cls(k0, np.zeros(0), np.zeros(0), np.zeros((0, 24)), np.zeros((0, 3, 3)), RobotTicks.join([]))


def _concat(blocks: list[PlantBlock], daq: np.ndarray) -> PlantBlock:
    """Join consecutive blocks along time (``daq`` already holds all their samples)."""
    out = {}
    for name in PlantBlock.__dataclass_fields__:
        if name == "daq_first_index":
            out[name] = blocks[0].daq_first_index
        elif name == "daq_volts":
            out[name] = daq
        else:
            out[name] = np.concatenate([getattr(b, name) for b in blocks])
    return PlantBlock(**out)


class TickState:
    """What a controller sees in ``on_tick``: the plant and its state at the start of the tick."""

    __slots__ = ("n_cmd", "n_meas", "plant", "q", "q_cmd", "t_s", "tick")

    def __init__(self, plant: TwinPlant) -> None:
        self.plant = plant

    def tcp_pos(self) -> np.ndarray:
        """Measured cutter tip position (3,) in the robot base frame [m] (forward kinematics)."""
        return fk(self.q)[0]


class TwinPlant:
    """Digital twin of the RL-MACRO rig milling one specimen.

    Parameters
    ----------
    spec : Specimen
        The bone (``twin.specimen_from_id``).
    seed : int
        Noise seed (>= 0). Same (specimen, seed) -> same output.
    rig : TwinRig
        Rig description (defaults: the paper rig).
    q0 : array (7,) or None
        Initial joint angles [rad]; None parks the tip in air next to the specimen.
    profile : TwinProfile or None
        The lab nuisances modelled; None is ``TwinProfile.realistic()``. ``TwinProfile.ideal()`` gives the
        nuisance-free plant.
    tool_wear_mm3 : float
        Volume [mm^3] the burr had removed before this session (0 = a new burr), >= 0.
    constants : twin.response.PlantConstants or None
        The calibrated thermal constants and force noise; None: the module defaults (``docs/twin.md``).

    Attributes
    ----------
    profile : TwinProfile
    tool_removed_mm3 : float
        ``tool_wear_mm3`` plus the volume removed so far (MRR dt summed over the cutting ticks) [mm^3].
    nuisance : twin.nuisance.LabNuisances
        The nuisances' state; ``nuisance.draws()`` gives the per-session values (truth).
    """

    def __init__(self, spec: Specimen, seed: int = 0, rig: TwinRig | None = None,
                 q0: np.ndarray | None = None, *, profile: TwinProfile | None = None,
                 tool_wear_mm3: float = 0.0, constants: PlantConstants | None = None) -> None:
        if not isinstance(spec, Specimen):
            raise ValueError(f"spec must be a twin.Specimen, got {type(spec).__name__}")
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        profile = TwinProfile.realistic() if profile is None else profile
        if not isinstance(profile, TwinProfile):
            raise ValueError(f"profile must be a twin.TwinProfile or None, got {type(profile).__name__}")
        if not (isinstance(tool_wear_mm3, (int, float, np.integer, np.floating)) and math.isfinite(tool_wear_mm3)
                and tool_wear_mm3 >= 0):
            raise ValueError(f"tool_wear_mm3 must be a finite number >= 0, got {tool_wear_mm3!r}")
        constants = PlantConstants() if constants is None else constants
        if not isinstance(constants, PlantConstants):
            raise ValueError(f"constants must be a twin.response.PlantConstants or None, got {type(constants).__name__}")
        self.constants = constants
        self._noise_rms = constants.noise_rms()
        self.profile = profile
        self.tool_removed_mm3 = float(tool_wear_mm3)
        self.spec, self.seed, self.rig = spec, int(seed), rig or TwinRig()
        r = self.rig
        self.dt = r.tick_s
        self.spt = r.samples_per_tick
        self.geo = make_geometry(spec)
        self.origin_m = np.asarray(r.workpiece_origin_m, dtype=float)
        pool = rng.gaussian_pool(self.seed)
        self.nuisance = LabNuisances(profile, self.seed, r, pool)
        self.ir = IrRenderer(r, self.geo, self.seed, emissivity=self.nuisance.emissivity)
        self._n_force = rng.SegmentNoise(self.seed, rng.FORCE, 6 * self.spt, pool)
        self._n_burst = rng.SegmentNoise(self.seed, rng.BURST, 3 * self.spt, pool)
        self._n_room = rng.SegmentNoise(self.seed, rng.AUDIO_ROOM, self.spt, pool)
        self._n_cut = rng.SegmentNoise(self.seed, rng.AUDIO_CUT, self.spt)
        self._n_tick = rng.SegmentNoise(self.seed, rng.TICK, 24)
        self.thermal = thermal.ThermalLag(self.dt, constants.thermal)
        self.groove = GrooveHeat(self.dt, r.cutter_radius_mm, irrigated=r.irrigation) if profile.lap_heat else None
        self.drift = sensors.DynamometerDrift(self.seed, self.dt)
        self.sound = SoundSynth(r.daq_fs_hz)
        self.surface = self.geo.surface0_mm.copy()
        self.irr = thermal.rig_attenuation(r)  # c_irr at the rig's set flow (0.35 at 20 ml/min)
        self.tick = 0
        self.q = np.asarray(q0, dtype=float).copy() if q0 is not None else self.ik(np.array(PARK_BONE_MM))
        if self.q.shape != (7,):
            raise ValueError(f"q0 must have shape (7,), got {self.q.shape}")
        self.q_cmd_now = self.q.copy()
        self.n_cmd_now = 0.0
        self.n_ramp = 0.0
        self.phase = 0.0
        self._prev_tip_mm = self.world_to_bone_mm(fk(self.q)[0])
        self._prev_bin = int(self.geo.bin_of(self.geo.path_coords(*self._prev_tip_mm[:2])[0]))
        self._dir = 1.0
        self._dt_last = 0.0  # rise at the end of the last tick [K]
        self._torque_prev = 0.0  # previous tick's cutting torque [N m] (spindle droop feedback)
        self._pending: list[tuple[float, float, np.ndarray, bool]] = []
        self._kin: list[_Kinematics] = []  # ticks advanced whose physics is deferred
        self._state = TickState(self)
        self._t_tj = (np.arange(self.spt, dtype=np.float32) / np.float32(r.daq_fs_hz))[None, :]

    # ---- frames and commands -----------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Plant time [s]: start of the next tick."""
        return self.tick * self.dt

    def bone_to_world(self, p_bone_mm: np.ndarray) -> np.ndarray:
        """Bone-frame point(s) [mm] -> robot base frame [m] (bone axes are parallel to the base)."""
        return self.origin_m + np.asarray(p_bone_mm, dtype=float) * 1e-3

    def world_to_bone_mm(self, p_world_m: np.ndarray) -> np.ndarray:
        """Robot base frame point(s) [m] -> bone frame [mm]."""
        return (np.asarray(p_world_m, dtype=float) - self.origin_m) * 1e3

    def ik(self, p_bone_mm: np.ndarray, q_seed: np.ndarray | None = None) -> np.ndarray:
        """Joint angles [rad] putting the tip (pointing down) at a bone-frame point [mm]."""
        return ik_dls(self.bone_to_world(p_bone_mm), R_TOOL_DOWN, Q_SEED if q_seed is None else q_seed)

    def command_joints(self, q: np.ndarray) -> None:
        """Set the joint-position command (7,) [rad]; clipped to the joint limits."""
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"command_joints: q must be 7 finite angles, got {q!r}")
        self.q_cmd_now = np.clip(q, -JOINT_LIMITS_RAD, JOINT_LIMITS_RAD)

    def command_spindle(self, n_rpm: float) -> None:
        """Set the spindle speed command [rpm] (0 = stop; at most the rig limit)."""
        n = float(n_rpm)
        if not (math.isfinite(n) and 0.0 <= n <= self.rig.n_limits_rpm[1]):
            raise ValueError(f"command_spindle: n_rpm must be in [0, {self.rig.n_limits_rpm[1]}], got {n_rpm}")
        self.n_cmd_now = n

    # ---- stepping ----------------------------------------------------------------------------
    def advance_to(self, t_s: float, controller=None) -> PlantBlock:
        """Advance whole ticks up to plant time ``t_s`` [s] and return everything they produced.

        Ticks are processed in internal chunks of ``CHUNK_TICKS`` so the per-sample arrays stay in
        cache; chunking never changes the output. Ticks whose physics :meth:`advance_kinematics_to`
        deferred come first.
        """
        k_end = self._end_tick(t_s)
        n_pending = self._pending_ticks()
        daq = np.empty(((n_pending + k_end - self.tick) * self.spt, 7), dtype=np.float32)
        blocks, lo = [], 0
        while True:
            k_next = min(k_end, self.tick + max(CHUNK_TICKS - self._pending_ticks(), 0))
            self._kinematics(k_next, controller)
            hi = lo + self._pending_ticks() * self.spt
            blocks.append(self._flush(daq[lo:hi]))
            lo = hi
            if self.tick >= k_end:
                break
        return blocks[0] if len(blocks) == 1 else _concat(blocks, daq)

    def advance_kinematics_to(self, t_s: float, controller=None) -> RobotTicks:
        """Advance the robot and spindle whole ticks up to ``t_s`` [s] and return the robot's read-out of
        those ticks; their physics (removal, forces, heat, IR, DAQ) waits for :meth:`flush_physics`.

        Nothing the robot and spindle do depends on the physics, so a loop that needs the robot's state
        every tick and the sensors' data in blocks (a DAQ read every few ticks) gets output bit-identical
        to :meth:`advance_to` over the same ticks. Keep the deferred stretch short (tens of ticks): it is
        processed in one piece.
        """
        k_end = self._end_tick(t_s)
        first = len(self._kin)
        self._kinematics(k_end, controller)
        return RobotTicks.join([k.robot for k in self._kin[first:]])

    def flush_physics(self) -> PlantBlock:
        """The physics of every tick :meth:`advance_kinematics_to` advanced since the last flush (their
        robot read-out included); an empty block when there are none."""
        daq = np.empty((self._pending_ticks() * self.spt, 7), dtype=np.float32)
        return self._flush(daq)

    def _end_tick(self, t_s: float) -> int:
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s}")
        return max(self.tick, int(math.floor(t_s / self.dt + 1e-9)))

    def _pending_ticks(self) -> int:
        return sum(len(k.n_cmd) for k in self._kin)

    def _kinematics(self, k_end: int, controller) -> None:
        """The ticks up to ``k_end``: controller callback, joint-position lag with cycle jitter, spindle
        ramp, and the robot read-out (forward kinematics, read-out noise); queued for the physics."""
        k0 = self.tick
        m = max(0, k_end - k0)
        if m == 0:
            return
        tick_noise = self._n_tick.get(k0, m).astype(float)
        q_cmd, q_meas = np.empty((m, 7)), np.empty((m, 7))
        n_cmd, n_ramp = np.empty(m), np.empty(m)
        tau = self.rig.robot_lag_s
        vmax = JOINT_VEL_LIMITS_RAD_S * self.dt
        acc = self.rig.spindle_accel_rpm_s * self.dt
        st = self._state
        jit = (tick_noise[:, 0] * self.rig.robot_cycle_jitter_s).tolist()
        for i in range(m):
            if controller is not None:
                st.tick, st.t_s, st.q, st.q_cmd = k0 + i, (k0 + i) * self.dt, self.q, self.q_cmd_now
                st.n_cmd, st.n_meas = self.n_cmd_now, self.n_ramp
                controller.on_tick(st)
            alpha = 1.0 - math.exp(-max(self.dt + jit[i], 1e-4) / tau)
            self.q = self.q + np.clip(alpha * (self.q_cmd_now - self.q), -vmax, vmax)
            q_cmd[i], q_meas[i] = self.q_cmd_now, self.q
            dn = self.n_cmd_now - self.n_ramp
            self.n_ramp += acc if dn > acc else (max(dn, -acc))
            n_cmd[i], n_ramp[i] = self.n_cmd_now, self.n_ramp
        self.tick = k0 + m
        t_k = (k0 + np.arange(m)) * self.dt
        pos2, rot2 = fk(np.concatenate([q_meas, q_cmd]))  # one batched call for the measured and commanded
        jit_rx = np.abs(tick_noise[:, 2:4]) * 4e-4 + 5e-4
        robot = RobotTicks(t_k + jit_rx[:, 0], q_meas + Q_NOISE_RAD * tick_noise[:, 4:11], q_cmd, pos2[:m],
                           rot_to_quat(rot2[:m]), pos2[m:])
        self._kin.append(_Kinematics(k0, n_cmd, n_ramp, tick_noise, rot2[:m], robot))

    def _flush(self, daq_out: np.ndarray) -> PlantBlock:
        kin = _Kinematics.join(self._kin) if self._kin else None
        self._kin = []
        if kin is None:
            return self._physics(self.tick, 0, _Kinematics.empty(self.tick), daq_out)
        return self._physics(kin.k0, len(kin.n_cmd), kin, daq_out)

    def _removal(self, tip_mm: np.ndarray) -> tuple[np.ndarray, ...]:
        """Removal-map pass over the ticks: engaged depth [mm], engaged fraction, path s, bins, dir."""
        depth, frac, s, bins, dirs, self._prev_bin, self._dir = response.removal_pass(
            self.geo, self.surface, tip_mm, self._prev_bin, self._dir, self.rig.cutter_radius_mm)
        return depth, frac, s, bins, dirs

    def _physics(self, k0: int, m: int, kin: _Kinematics, daq_out: np.ndarray) -> PlantBlock:
        r, geo, spec = self.rig, self.geo, self.spec
        t_k = (k0 + np.arange(m)) * self.dt
        n_cmd, n_ramp, tick_noise, robot = kin.n_cmd, kin.n_ramp, kin.tick_noise, kin.robot
        pos, rot = robot.tcp_pos, kin.rot
        tip_mm = self.world_to_bone_mm(pos)
        depth, frac, s, bins, dirs = self._removal(tip_mm)
        # material under the cutter (leading half of the ball)
        layer, texture, struts = response.material_under_cutter(geo, s, dirs, tip_mm, depth, r.cutter_radius_mm)
        hard = blended_hardness(spec, response.engaged_layer_share(geo, s, dirs, tip_mm, depth, r.cutter_radius_mm),
                                texture)
        burst = response.burst_intensity(spec, layer, struts)
        speed, u = response.tip_motion(tip_mm, self._prev_tip_mm, self.dt)
        if m:
            self._prev_tip_mm = tip_mm[-1].copy()
        cut = (depth > 1e-3) & (frac > 0) & (n_ramp > 500.0)
        removed = self._removed_before(speed, depth, frac, cut)
        prof = self.profile
        hard_cut = hard * self.nuisance.wear_factor(removed) if prof.burr_wear else hard
        f = self._forces(speed, n_ramp, depth, hard_cut, frac)
        n_act = n_ramp
        if prof.spindle_droop:
            n_act = self._droop(n_ramp, f["torque"])
            f = self._forces(speed, n_act, depth, hard_cut, frac)
        fvec = np.stack([-f["f_feed"] * u[:, 0] - f["f_cross"] * u[:, 1],
                         -f["f_feed"] * u[:, 1] + f["f_cross"] * u[:, 0], f["f_axial"]], axis=1)
        flow, irr = self.nuisance.irrigation(k0, m)
        dt_rise = self.thermal.step(thermal.steady_rise_k(f["power"], speed, layer,
                                                          irr if prof.irrigation_variation else self.irr,
                                                          self.constants.thermal.gain_k_per_w), speed)
        if self.groove is not None:  # heat earlier passes left where the tip is now
            dt_rise = dt_rise + self.groove.step(k0, tip_mm, self.thermal.last_slow, cut)
        if prof.spindle_droop:  # the spindle reports the speed it turns at
            n_meas = n_act + N_NOISE_RPM * tick_noise[:, 1]
        else:
            n_meas = n_ramp - DROOP_RPM_PER_NM * f["torque"] + N_NOISE_RPM * tick_noise[:, 1]
        # ``thermal.step`` gives each tick's rise at the tick's end (its power heated the surface over it);
        # at the tick's start t_k, where the frames and the truth are stamped, the surface is at the
        # previous tick's value
        carried = np.r_[self._dt_last, dt_rise]
        dt_at, self._dt_last = carried[:-1], float(carried[-1])
        frames = self._frames(k0, m, t_k, pos, rot, s, dirs, bins, dt_at, cut)
        volts = self._daq(k0, m, n_act, fvec, f, layer, burst, daq_out)
        jit_rx = np.abs(tick_noise[:, 2:4]) * 4e-4 + 5e-4
        return PlantBlock(
            daq_first_index=k0 * self.spt, daq_volts=volts, ir_t_s=frames[0], ir_raw=frames[1],
            ir_exposure_t_s=frames[2], ir_occluded=frames[3],
            robot_t_s=robot.robot_t_s, q=robot.q, q_cmd=robot.q_cmd, tcp_pos=pos, tcp_quat=robot.tcp_quat,
            tcp_pos_cmd=robot.tcp_pos_cmd,
            spindle_t_s=t_k + jit_rx[:, 1], n_cmd=n_cmd, n_meas=n_meas,
            truth_t_s=t_k, dT=dt_at, layer=layer, hardness=hard, depth_mm=depth, cutting=cut,
            force_mean_n=fvec, irrigation_flow_ml_min=flow, n_actual=np.array(n_act, dtype=float),
        )

    def _forces(self, speed, n_rpm, depth, hard, frac) -> dict[str, np.ndarray]:
        """Tooth-period mean forces, torque and power, scaled by the engaged fraction."""
        return response.engaged_forces(speed, n_rpm, depth, hard, frac, self.rig.cutter_radius_mm, self.rig.flutes)

    def _removed_before(self, speed, depth, frac, cut) -> np.ndarray:
        """Volume the burr had removed before each tick [mm^3] (m,); advances ``tool_removed_mm3``.

        A sequential cumulative sum from the carried total, so it is the same however ticks are split.
        """
        inc = np.where(cut, cutting.mrr_mm3_s(speed, depth, self.rig.cutter_radius_mm) * frac * self.dt, 0.0)
        acc = np.cumsum(np.r_[self.tool_removed_mm3, inc])
        self.tool_removed_mm3 = float(acc[-1])
        return acc[:-1]

    def _droop(self, n_ramp: np.ndarray, torque_at_ramp: np.ndarray) -> np.ndarray:
        """Speed the cutter turns at [rpm] (m,): the ramped speed minus the droop under the previous
        tick's torque. The torque at the drooped speed follows the model's n^-(1 - M_C) law (feed per tooth
        and cutting speed both scale with n), tick by tick, with the last torque carried between calls."""
        k = self.profile.droop_rpm_per_n_cm * 100.0  # rpm per N m
        expo = -(1.0 - cutting.M_C)
        out = np.empty(n_ramp.shape[0])
        prev = self._torque_prev
        for i, (n0, tq0) in enumerate(zip(n_ramp.tolist(), torque_at_ramp.tolist())):
            n = max(n0 - k * prev, 0.0)
            out[i] = n
            prev = tq0 * (max(n, 1.0) / max(n0, 1.0)) ** expo if tq0 > 0.0 else 0.0
        self._torque_prev = prev
        return out

    def _frames(self, k0, m, t_k, pos, rot, s, dirs, bins, dt_at, cut):
        """Update the IR trail tick by tick and render the frames exposed in these ticks."""
        tpf = self.rig.ticks_per_frame
        expose_s = s - dirs * (EXPOSE_MM + HOLD_MM + 0.05) * self.geo.mm_to_s(s)
        exp_bins = self.geo.bin_of(expose_s)
        start = 0
        for i in range((-k0) % tpf, m, tpf):
            self._expose(exp_bins, dt_at, t_k, cut, start, i + 1)
            start = i + 1
            frame, occl = self.ir.render((k0 + i) // tpf, float(t_k[i]), pos[i], -rot[i][:, 2], float(s[i]),
                                         float(dirs[i]), float(dt_at[i]), bool(cut[i]))
            self._pending.append((t_k[i] + self.rig.ir_latency_s, t_k[i], frame, occl))
        self._expose(exp_bins, dt_at, t_k, cut, start, m)
        t_end = (k0 + m) * self.dt
        ready = [p for p in self._pending if p[0] <= t_end + 1e-9]
        self._pending = [p for p in self._pending if p[0] > t_end + 1e-9]
        h, w = self.ir.shape
        if not ready:
            return np.zeros(0), np.zeros((0, h, w), np.uint16), np.zeros(0), np.zeros(0, bool)
        return (np.array([p[0] for p in ready]), np.stack([p[2] for p in ready]),
                np.array([p[1] for p in ready]), np.array([p[3] for p in ready]))

    def _expose(self, exp_bins, dt_at, t_k, cut, lo, hi) -> None:
        sel = np.flatnonzero(cut[lo:hi]) + lo
        if sel.size:
            self.ir.expose(exp_bins[sel], dt_at[sel], t_k[sel])

    def _force_wave_gains(self, n_rpm: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Per-tick gains (tooth passing, runout) of the force modulation that keep it below Nyquist at
        the rig's DAQ rate; None when both waves are representable in every tick (always at 51.2 kHz)."""
        f_rot = np.abs(np.asarray(n_rpm, dtype=float)) / 60.0
        g_tooth = below_nyquist(self.rig.flutes * f_rot, self.rig.daq_fs_hz)
        g_run = below_nyquist(f_rot, self.rig.daq_fs_hz)
        if g_tooth.all() and g_run.all():
            return None
        return g_tooth.astype(np.float32)[:, None], g_run.astype(np.float32)[:, None]

    def _daq(self, k0, m, n_rpm, fvec, f, layer, burst, out) -> np.ndarray:
        """Synthesis of the 7 channels at the rig's DAQ rate (51.2 kHz on the paper rig), band-limited to
        its Nyquist frequency and quantised: (m * spt, 7) float32 volts."""
        r, spt = self.rig, self.spt
        omega = 2 * np.pi * n_rpm / 60.0
        ph0 = np.empty(m)
        ph = self.phase
        for i, w in enumerate(omega.tolist()):
            ph0[i] = ph
            ph = (ph + w * self.dt) % (2 * np.pi)
        self.phase = ph
        phase = ph0.astype(np.float32)[:, None] + omega.astype(np.float32)[:, None] * self._t_tj
        z = r.flutes
        harm = {1: (np.cos(phase), np.sin(phase))}
        kmax = max(3, 2 * z)
        if kmax <= 6:
            c1, s1 = harm[1]
            for k in range(2, kmax + 1):
                c, s_ = harm[k - 1]
                harm[k] = (c * c1 - s_ * s1, s_ * c1 + c * s1)
        else:
            c1, s1 = harm[1]
            harm[2] = (c1 * c1 * 2 - 1, 2 * s1 * c1)
            harm[3] = (harm[2][0] * c1 - harm[2][1] * s1, harm[2][1] * c1 + harm[2][0] * s1)
            for k in (z, 2 * z):
                harm[k] = (np.cos(k * phase), np.sin(k * phase))
        ct, st = harm[z]
        xi_f = self._n_force.get(k0, m).reshape(m, 6, spt)
        xi_b = self._n_burst.get(k0, m).reshape(m, 3, spt)
        drift = self.drift.step(self._n_tick.get(k0, m)[:, 12:18])
        if self.profile.force_drift:
            drift = drift + self.nuisance.force_error(n_rpm)
        burst32 = burst.astype(np.float32)[:, None]
        gains = self._force_wave_gains(n_rpm)
        forces = []
        for c, phase_c in enumerate((0.0, 1.9, 0.7)):
            fc = fvec[:, c].astype(np.float32)[:, None]
            sig = fc * (cutting.modulation(c1, ct, st, phase_c, gains) + burst32 * xi_b[:, c])
            forces.append(sig)
        torque = (f["torque"].astype(np.float32)[:, None] * cutting.modulation(c1, ct, st, 0.3, gains))
        mx, my, mz = sensors.moments_from_forces(forces[0], forces[1], torque)
        scale = r.channel_scale()
        for c, sig in enumerate(forces + [mx, my, mz]):
            sig += np.float32(self._noise_rms[c]) * xi_f[:, c]
            sig += drift[:, c].astype(np.float32)[:, None]
            out[:, c] = sensors.quantise_inplace(sig, scale[c] / r.lsb_v, r.lsb_v, r.daq_bits).reshape(-1)
        p = self.sound.pressure(harm, z, n_rpm, f["f_t"], f["power"], layer,
                                self._n_cut.get(k0, m), self._n_room.get(k0, m))
        if self.profile.acoustic_background:
            p += self.nuisance.background_pa(k0, m)
        out[:, 6] = sensors.quantise_inplace(p, scale[6] / r.lsb_v, r.lsb_v, r.daq_bits).reshape(-1)
        return out
