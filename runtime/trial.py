"""``runtime run``: paired closed-loop trials on a rig, each recorded as a session with ``summary.json``.

Repeat k of the learned and of the constant policy share the seed ``config.seed + k`` and cut the same
transect k of the specimen (another line across the rib, another flap position), as a real repeat does.
Each trial is a
session of the pipeline ``acq record`` uses (``acq.session.SessionRun``), so ``acq info``, ``acq check``
and ``features build`` read it; the runtime adds only its loops (``runtime.loop.ClosedLoop``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acq.clock import VirtualClock, WallClock
from acq.realtime import describe as scheduling
from acq.rig import TwinOptions, make_rig
from acq.session import DeviceStartError, SessionRun
from acq.specimen_file import load_specimen_file
from features import FeatureSpec
from schemas import SOFTWARE_VERSION, Manifest, SessionFormatError
from schemas.errors import DataError, UsageError
from schemas.rig import DT_MAX_C
from training.scoped import torch_threads

from .baseline import BaselineError, temporal_mean_action
from .belief import DecisionLoop
from .config import TrialConfig
from .kinematics import IiwaKinematics
from .loop import ClosedLoop
from .registration import RegistrationError, SpecimenRegistration, load_registration
from .summary import SUMMARY, observer_error, trial_metrics


class RuntimeUsageError(UsageError):
    """Bad options (exit 2)."""


class RuntimeDataError(DataError):
    """Bad bundles or data, or a trial that failed (exit 1)."""


@dataclass
class Bundles:
    observer: object
    policy: object
    spec: FeatureSpec


def load_bundles(cfg: TrialConfig, spec: FeatureSpec | None = None) -> Bundles:
    """Load both bundles; refuse any whose FeatureSpec hash differs from the runtime's features.

    ``cfg.policy`` None loads the observer alone (``Bundles.policy`` None: the Gymnasium environments'
    ``policy=None``, where the agent is the only policy)."""
    from training import DataError, SpecMismatchError, TrainingError, load_observer, load_policy

    spec = spec or FeatureSpec()
    try:
        obs = load_observer(cfg.observer, expected_spec_hash=spec.hash())
        pol = None if cfg.policy is None else load_policy(cfg.policy, expected_spec_hash=spec.hash())
    except SpecMismatchError as exc:
        raise RuntimeDataError(f"refusing bundle: {exc}") from None
    except (DataError, TrainingError, FileNotFoundError, OSError, KeyError, ValueError) as exc:
        raise RuntimeDataError(f"cannot load bundle: {exc}") from None
    if pol is not None:
        check_decision_period(pol.config, cfg.decision_hz, cfg.policy)
    return Bundles(obs, pol, spec)


def check_decision_period(policy_config: dict, decision_hz: float, where="the policy bundle") -> None:
    """Refuse a decision rate other than the one the policy's transitions were built for: its Q-values
    and discount describe one decision period, so another period runs a policy it was not trained as.
    Periods are compared in whole nanoseconds, as the loop schedules them. Bundles from before the
    period was recorded carry none and are accepted as they are."""
    period = policy_config.get("decision_period_s")
    if period is not None and round(1e9 / decision_hz) != round(float(period) * 1e9):
        raise RuntimeUsageError(
            f"--decision-hz {decision_hz:.10g} is a decision every {1.0 / decision_hz:.10g} s, but {where} was "
            f"trained for one every {float(period):.10g} s: use --decision-hz {1.0 / float(period):.10g}, or "
            f"retrain it with train policy --decision-period {1.0 / decision_hz:.10g}")


def closed_loop_rig(cfg: TrialConfig, seed: int, transect: int = 0):
    """The rig ``--rig`` names (``acq.rig.make_rig``) for a closed loop: the twin, or a rig file whose four
    devices are all real backends; the twin cuts ``transect`` of the specimen."""
    if cfg.rig != "twin" and Path(cfg.rig).is_file():
        from acq.rigfile import RigFileError, load_rig_file

        try:
            rf = load_rig_file(cfg.rig)
        except (RigFileError, OSError) as exc:
            raise RuntimeUsageError(str(exc)) from None
        twins = [f for f in ("daq", "camera", "spindle", "robot") if rf.backend(f) == "twin"]
        if twins:
            raise RuntimeUsageError(f"{cfg.rig}: {twins[0]}.backend: a closed loop through a rig file needs a "
                                    "real backend for every device (use --rig twin for the twin)")
    try:
        twin = TwinOptions(transect=transect, profile=cfg.twin_profile, tool_wear_mm3=cfg.tool_wear_mm3,
                           specimen_file=load_specimen_file(cfg.specimen_file))
        return make_rig(cfg.rig, specimen=cfg.specimen, seed=seed, protocol="closed_loop", twin=twin)
    except UsageError as exc:
        raise RuntimeUsageError(str(exc)) from None
    except DataError as exc:
        raise RuntimeDataError(str(exc)) from None


def registration_for(cfg: TrialConfig, rig) -> SpecimenRegistration:
    """The specimen's geometry in the robot frame: ``--registration FILE``, else the twin plant's."""
    if cfg.registration is not None:
        try:
            reg = load_registration(cfg.registration)
        except RegistrationError as exc:
            raise RuntimeUsageError(str(exc)) from None
    elif getattr(rig, "plant", None) is not None:
        reg = SpecimenRegistration.from_twin(rig.plant, cfg.specimen)
    else:
        raise RuntimeUsageError("--registration FILE is needed with a rig file: the planner needs the "
                                "specimen's geometry in the robot frame (see docs/runtime.md)")
    if reg.specimen != cfg.specimen:
        raise RuntimeUsageError(f"the registration is of specimen {reg.specimen!r}, not --specimen {cfg.specimen!r}")
    want = "rib" if cfg.protocol == "line" else "skull"
    if reg.kind != want:
        raise RuntimeUsageError(f"protocol {cfg.protocol!r} needs a {want} registration, got a {reg.kind} "
                                f"({reg.specimen})")
    return reg


def check_rig_limits(rig, policy) -> None:
    """Refuse a policy whose action range leaves the rig file's ``[limits]`` (v_f, n, a_p)."""
    limits = getattr(rig, "limits", None) or {}
    for i, (key, name, unit) in enumerate((("v_f_mm_s", "v_f", "mm/s"), ("n_rpm", "n", "rpm"), ("a_p_mm", "a_p", "mm"))):
        if limits.get(key) is None:
            continue
        lo, hi = (float(v) for v in limits[key])
        p_lo, p_hi = float(policy.action_low[i]), float(policy.action_high[i])
        if p_lo < lo or p_hi > hi:
            raise RuntimeUsageError(f"the policy acts in {name} [{p_lo:g}, {p_hi:g}] {unit}, outside the rig's "
                                    f"limits.{key} [{lo:g}, {hi:g}]")


def default_duration_s(reg: SpecimenRegistration, v_f: float) -> float:
    """Time limit [s]: four times the nominal path time at the feed ``v_f`` (at least 30 s)."""
    return max(30.0, 4.0 * reg.nominal_path_mm() / max(v_f, 0.5))


def ir_label_max_dT(folder: Path, spec: FeatureSpec, dT_max_c: float, hop_s: float) -> tuple[float | None, float | None]:
    """Largest valid IR temperature-rise label of a recorded trial and the time above ``dT_max_c``
    (the labels ``features build`` would give it), or (None, None) where no label is valid."""
    from features.build import session_rows

    try:
        rows, _ = session_rows(folder, spec)
    except (SessionFormatError, ValueError, KeyError):  # no usable IR frames: no labels, the summary says None
        return None, None
    ok = rows.filter(rows["label_ok"])
    if ok.height == 0:
        return None, None
    d = ok["dT_label"].to_numpy()
    return float(d.max()), float(np.count_nonzero(d > dT_max_c) * hop_s)


@dataclass
class TrialSetup:
    """Everything one trial needs before its devices start."""

    seed: int
    repeat: int
    policy_name: str
    rig: object
    registration: SpecimenRegistration
    clock: object
    decision: DecisionLoop
    initial_action: tuple[float, float, float]
    duration_s: float
    session_id: str


def prepare_trial(cfg: TrialConfig, bundles: Bundles, repeat: int, constant: bool, rig=None, wrap=None,
                  constant_action=None) -> TrialSetup:
    """Check the request against the rig, policy and registration and build the trial's parts; nothing
    is written yet (every refusal is a ``RuntimeUsageError`` or ``RuntimeDataError``)."""
    seed = cfg.seed + repeat
    policy_name = "constant" if constant else "learned"
    rig = rig or closed_loop_rig(cfg, seed, transect=repeat)
    reg = registration_for(cfg, rig)
    check_rig_limits(rig, bundles.policy)
    robot_hz = float(getattr(rig.robot, "rate_hz", cfg.servo.rate_hz))
    if cfg.servo.rate_hz > robot_hz * (1 + 1e-9):
        raise RuntimeUsageError(f"--servo-hz {cfg.servo.rate_hz:g} exceeds the robot's command rate {robot_hz:g} Hz "
                                "(robot.rate_hz)")
    clock = WallClock() if cfg.realtime or rig.needs_wall_clock else VirtualClock()
    decision = DecisionLoop(bundles.spec, bundles.observer, bundles.policy, constant=constant,
                            constant_action=constant_action if constant else None, groove=cfg.groove_heat)
    if wrap is not None:
        wrap(rig, decision)
    init = tuple(cfg.initial_action or (decision.constant_action if constant else bundles.policy.constant_action))
    return TrialSetup(seed, repeat, policy_name, rig, reg, clock, decision, init,
                      cfg.max_duration_s or default_duration_s(reg, init[0]),
                      f"{cfg.specimen}_{cfg.protocol}_{policy_name}_r{repeat}_s{seed}")


def trial_manifest(cfg: TrialConfig, ts: TrialSetup) -> Manifest:
    init = ts.initial_action
    return Manifest(
        session_id=ts.session_id, specimen={"id": cfg.specimen, "kind": ts.registration.kind, "transect": ts.repeat},
        rig=ts.rig.describe(), devices={d.family: d.describe() for d in ts.rig.devices if d.family != "truth"},
        protocol={"name": f"closed_loop_{cfg.protocol}", "v_f": init[0], "n": init[1], "a_p": init[2],
                  "duration_s": ts.duration_s, "schedule": [], "policy": ts.policy_name, "repeat": ts.repeat},
        clock=ts.clock.describe(), software={"name": "rl-macro", "version": SOFTWARE_VERSION, "config": cfg.to_dict()},
        seed=ts.seed, start_ns=ts.clock.now_ns())


def trial_fault(rec, session: SessionRun, safety) -> str | None:
    """Why a trial did not end as planned, in one line (None when it completed with every device)."""
    if session.lost:
        family, message = next(iter(session.lost.items()))
        return f"{family} lost: {message}"
    if rec.completed:
        return None
    retract = next((d for _, d in safety.events if d.get("action") == "retract"), None)
    if retract is not None:
        return f"retract on {retract['cause']}: {retract['reason']}"
    return f"ended without completing the path ({rec.end_reason})"


def run_trial(cfg: TrialConfig, bundles: Bundles, repeat: int, constant: bool, rig=None,
              wrap=None, constant_action=None, constant_source: str = "bundle", live=None) -> dict:
    """One trial -> its summary dict (also written to ``<session>/summary.json``).

    ``wrap(rig, decision_loop)`` may replace devices or models before the start (fault injection).
    With ``constant``, ``constant_action`` (v_f, n, a_p) replaces the bundle's constant baseline and
    ``constant_source`` says where it came from (both land in the summary). A trial that ends on a
    fault or loses a device is recorded as an ``incomplete`` session, and its summary says why
    (``session_status``, ``fault``). ``live``: an open :class:`acq.live.LiveView` (``--live``) the trial is
    shown on; its drops are the summary's ``live_drops``.
    """
    ts = prepare_trial(cfg, bundles, repeat, constant, rig, wrap, constant_action)
    folder = Path(cfg.out) / ts.session_id
    # virtual clock: no idle time, so the loop pumps the writer after its ticks and nothing runs beside one;
    # wall clock: the writer's thread works while the loop sleeps (served rib trial, servo-tick lateness
    # p99 1.6-4.2 ms with the thread against 4.4-5.9 ms pumped)
    session = SessionRun(folder, ts.rig, ts.clock, trial_manifest(cfg, ts), overwrite=cfg.overwrite,
                         threaded=isinstance(ts.clock, WallClock), live=live)
    with session:
        try:
            session.start_devices()
        except DeviceStartError as exc:
            raise RuntimeDataError(f"trial {ts.session_id}: device failed at start: {exc}") from None
        t0 = session.manifest.start_ns
        session.event(t0, "start", {"session_id": ts.session_id, "policy": ts.policy_name})
        loop = ClosedLoop(cfg, session, ts.decision, IiwaKinematics(), ts.initial_action, ts.policy_name,
                          ts.registration)
        with torch_threads(1):  # one window per decision tick: a single thread is fastest, and never spins
            rec = loop.run(ts.duration_s)
        for t, detail in loop.safety.events:
            session.event(t, "safety", detail, "warning")
        fault = trial_fault(rec, session, loop.safety)
        if fault is not None:
            session.fault(f"trial ended early: {fault}")
        outcome = session.finish()
    summary = summarise_trial(cfg, bundles, ts, loop, rec, folder, t0)
    summary.update(session_status=outcome.status, fault=fault if outcome.error is None else outcome.error)
    if constant:
        summary["constant_action"] = dict(zip(("v_f", "n", "a_p"), ts.decision.constant_action))
        summary["constant_source"] = constant_source
    if session.live_drops is not None:
        summary["live_drops"] = session.live_drops
    tmp = folder / f".{SUMMARY}.tmp"  # then renamed: a trial killed before it has no summary, and runs again
    tmp.write_text(json.dumps(summary, indent=2))
    os.replace(tmp, folder / SUMMARY)
    return summary


def summarise_trial(cfg: TrialConfig, bundles: Bundles, ts: TrialSetup, loop: ClosedLoop, rec, folder: Path,
                    t0: int) -> dict:
    """The trial's ``summary.json`` figures (paper sec. V): safety, efficiency, timing, dura."""
    pol, rig = bundles.policy, ts.rig
    dT = np.concatenate(rec.truth_dT) if rec.truth_dT else None
    dT_dt = rig.plant.dt if dT is not None else bundles.spec.hop_s
    metrics = trial_metrics(rec.decisions, np.array(rec.window_f_rms), bundles.spec.hop_s, dT, dT_dt,
                            pol.config, 1.0 / cfg.decision_hz)
    if dT is None:  # no truth (a real rig): the IR labels of the recorded session
        metrics["max_dT"], metrics["time_over_dT_s"] = ir_label_max_dT(
            folder, bundles.spec, float(pol.config.get("dT_max_c", DT_MAX_C)), bundles.spec.hop_s)
    else:  # the observer against the truth, in the loop
        metrics.update(observer_error(rec.decisions, np.concatenate(rec.truth_t_ns), dT))
    return {"policy": ts.policy_name, "specimen": cfg.specimen, "protocol": cfg.protocol, "seed": ts.seed,
            "repeat": ts.repeat, "transect": ts.repeat, "twin_profile": cfg.twin_profile, "completed": rec.completed,
            "end_reason": rec.end_reason, "dura_breach": dura_breach(cfg, ts, rec),
            **metrics, "duration_s": (rec.t_end_ns - t0) / 1e9,
            "interventions": loop.safety.interventions(),
            "cooling_dwell_s": loop.safety.cooling_dwell_s(rec.t_end_ns),
            **hold_counts(loop), **rec.filter_summary(1.0 / cfg.decision_hz),
            **(loop.ir.summary() if loop.ir is not None else {}),
            "timing": {"clock": ts.clock.describe()["kind"], "servo_hz": cfg.servo.rate_hz,
                       "scheduling": scheduling(), **rec.timing()},
            "session": ts.session_id}


def hold_counts(loop: ClosedLoop) -> dict:
    """``supervisor_holds`` (feed holds the supervisor started: cooling dwells and watchdog holds) and
    ``feed_holds``: those plus the safety filter's episodes at its feed floor."""
    sup = sum(1 for _, e in loop.safety.events if e.get("action") == "hold")
    return {"supervisor_holds": sup, "feed_holds": sup + loop.rec.filter_holds}


def dura_breach(cfg: TrialConfig, ts: TrialSetup, rec) -> bool:
    """Did the tip pass below the inner table minus the dura margin (skulls only)? The twin's own
    contours where there is a twin (truth); else the registered ones."""
    if ts.registration.kind != "skull" or not rec.tip_bone_mm:
        return False
    plant = getattr(ts.rig, "plant", None)
    contours = plant.geo.contours if plant is not None else ts.registration.contours
    tip = np.vstack(rec.tip_bone_mm)
    _, _, _, z_i = contours(np.arctan2(tip[:, 1], tip[:, 0]))
    return bool(np.any(tip[:, 2] < z_i - cfg.safety.dura_margin_mm))


def run(cfg: TrialConfig, progress=None, live=None) -> list[dict]:
    """All trials of ``cfg``: ``trials`` repeats of the learned policy, or with ``constant`` of the
    bundle's constant baseline, or with ``constant_from`` too of the learned trials' temporal mean action
    (repeat k uses seed ``cfg.seed + k`` either way, so the two pair). ``live``: shown on this view."""
    bundles = load_bundles(cfg)
    action, source = None, "bundle"
    if cfg.constant and cfg.constant_from is not None:
        try:
            action, sessions = temporal_mean_action(cfg.constant_from, cfg.specimen, cfg.protocol)
        except BaselineError as exc:
            raise RuntimeDataError(str(exc)) from None
        source = f"temporal mean of {len(sessions)} learned trial(s) in {cfg.constant_from}: {', '.join(sessions)}"
    out = []
    for k in range(cfg.trials):
        for constant in (cfg.constant,):
            s = run_trial(cfg, bundles, k, constant, constant_action=action, constant_source=source, live=live)
            out.append(s)
            if progress:
                progress(s)
    return out
