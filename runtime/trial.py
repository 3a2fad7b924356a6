"""``runtime run``: paired closed-loop trials on a rig, each recorded as a session with ``summary.json``.

Repeat k of the learned and of the constant policy share the seed ``config.seed + k``. Sessions go
through the project's one write path (``acq.writer.McapSessionWriter``) and are finalised with
``acq.recorder.finalise_session``, so ``acq info``, ``acq check`` and ``features build`` read them.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acq.clock import VirtualClock, WallClock
from acq.devices.base import DeviceError
from acq.recorder import MCAP_NAME, finalise_session
from acq.writer import McapSessionWriter, WriterError
from features import FeatureSpec
from schemas import SOFTWARE_VERSION, Manifest, SessionFormatError

from .baseline import BaselineError, temporal_mean_action
from .belief import DecisionLoop
from .config import TrialConfig
from .kinematics import IiwaKinematics
from .loop import ClosedLoop
from .registration import RegistrationError, SpecimenRegistration, load_registration
from .summary import SUMMARY, trial_metrics


class RuntimeUsageError(ValueError):
    """Bad options (exit 2)."""


class RuntimeDataError(RuntimeError):
    """Bad bundles or data (exit 1)."""


@dataclass
class Bundles:
    observer: object
    policy: object
    spec: FeatureSpec


def load_bundles(cfg: TrialConfig, spec: FeatureSpec | None = None) -> Bundles:
    """Load both bundles; refuse any whose FeatureSpec hash differs from the runtime's features."""
    import torch

    from training import DataError, SpecMismatchError, TrainingError, load_observer, load_policy

    # one window per decision tick: a single thread is fastest, and never spins against other work
    torch.set_num_threads(1)
    spec = spec or FeatureSpec()
    try:
        obs = load_observer(cfg.observer, expected_spec_hash=spec.hash())
        pol = load_policy(cfg.policy, expected_spec_hash=spec.hash())
    except SpecMismatchError as exc:
        raise RuntimeDataError(f"refusing bundle: {exc}") from None
    except (DataError, TrainingError, FileNotFoundError, OSError, KeyError, ValueError) as exc:
        raise RuntimeDataError(f"cannot load bundle: {exc}") from None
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


def make_rig(cfg: TrialConfig, seed: int):
    """``--rig twin``: the closed-loop twin; otherwise a rig file whose four devices are real backends."""
    if cfg.rig == "twin":
        from acq.devices.twin import TwinRig

        try:
            return TwinRig(cfg.specimen, seed=seed, protocol="closed_loop")
        except ValueError as exc:
            raise RuntimeUsageError(str(exc)) from None
    from acq.real_rig import RigFromFile
    from acq.rigfile import RigFileError, load_rig_file

    if not Path(cfg.rig).is_file():
        raise RuntimeUsageError(f"--rig: {cfg.rig!r} is neither 'twin' nor a rig file")
    try:
        rf = load_rig_file(cfg.rig)
    except RigFileError as exc:
        raise RuntimeUsageError(str(exc)) from None
    twins = [f for f in ("daq", "camera", "spindle", "robot") if rf.backend(f) == "twin"]
    if twins:
        raise RuntimeUsageError(f"{cfg.rig}: {twins[0]}.backend: a closed loop through a rig file needs a real "
                                "backend for every device (use --rig twin for the twin)")
    try:
        return RigFromFile(rf)
    except (DeviceError, ValueError) as exc:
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


def run_trial(cfg: TrialConfig, bundles: Bundles, repeat: int, constant: bool, rig=None,
              wrap=None, constant_action=None, constant_source: str = "bundle") -> dict:
    """One trial -> its summary dict (also written to ``<session>/summary.json``).

    ``wrap(rig, decision_loop)`` may replace devices or models before the start (fault injection).
    With ``constant``, ``constant_action`` (v_f, n, a_p) replaces the bundle's constant baseline and
    ``constant_source`` says where it came from (both land in the summary).
    """
    seed = cfg.seed + repeat
    policy_name = "constant" if constant else "learned"
    rig = rig or make_rig(cfg, seed)
    reg = registration_for(cfg, rig)
    check_rig_limits(rig, bundles.policy)
    robot_hz = float(getattr(rig.robot, "rate_hz", cfg.servo.rate_hz))
    if cfg.servo.rate_hz > robot_hz * (1 + 1e-9):
        raise RuntimeUsageError(f"--servo-hz {cfg.servo.rate_hz:g} exceeds the robot's command rate {robot_hz:g} Hz "
                                "(robot.rate_hz)")
    sid = f"{cfg.specimen}_{cfg.protocol}_{policy_name}_r{repeat}_s{seed}"
    folder = Path(cfg.out) / sid
    if folder.exists():
        if not cfg.overwrite:
            raise RuntimeUsageError(f"trial folder {folder} exists (use --overwrite to replace it)")
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    clock = WallClock() if cfg.realtime or rig.needs_wall_clock else VirtualClock()
    pol = bundles.policy
    decision = DecisionLoop(bundles.spec, bundles.observer, pol, constant=constant,
                            constant_action=constant_action if constant else None)
    if wrap is not None:
        wrap(rig, decision)
    init = tuple(cfg.initial_action or (decision.constant_action if constant else pol.constant_action))
    t0 = clock.now_ns()
    duration = cfg.max_duration_s or default_duration_s(reg, init[0])
    manifest = Manifest(
        session_id=sid, specimen={"id": cfg.specimen, "kind": reg.kind}, rig=rig.describe(),
        devices={d.family: d.describe() for d in rig.devices if d.family != "truth"},
        protocol={"name": f"closed_loop_{cfg.protocol}", "v_f": init[0], "n": init[1], "a_p": init[2],
                  "duration_s": duration, "schedule": [], "policy": policy_name, "repeat": repeat},
        clock=clock.describe(), software={"name": "rl-macro", "version": SOFTWARE_VERSION, "config": cfg.to_dict()},
        seed=seed, start_ns=t0)
    manifest.save(folder)
    # virtual clock: no idle time, so the loop pumps the writer after its ticks and nothing runs beside one;
    # wall clock: the writer's thread works while the loop sleeps (served rib trial, servo-tick lateness
    # p99 1.6-4.2 ms with the thread against 4.4-5.9 ms pumped)
    writer = McapSessionWriter(folder / MCAP_NAME, threaded=isinstance(clock, WallClock))
    writer.start()
    started = []
    try:
        for dev in rig.devices:
            dev.connect()
            started.append(dev)
            dev.start(clock)
    except DeviceError as exc:  # nothing moved yet: close what opened, keep the session as incomplete
        for dev in started:
            dev.stop()
            dev.close()
        writer.add_event(clock.now_ns(), "error", {"message": str(exc)}, "error")
        writer.finish()
        manifest.notes.append(f"device failed at start: {exc}")
        manifest.status, manifest.stop_ns = "incomplete", clock.now_ns()
        manifest.save(folder)
        raise RuntimeDataError(str(exc)) from None
    manifest.devices["daq"]["t_first_ns"] = rig.daq.t_first_ns
    manifest.save(folder)
    writer.add_event(t0, "start", {"session_id": sid, "policy": policy_name})
    loop = ClosedLoop(cfg, rig, clock, writer, decision, IiwaKinematics(), init, policy_name, reg)
    try:
        rec = loop.run(duration)
    except BaseException:  # close the session file with its summary, whatever stopped the loop
        try:
            writer.finish()
        except WriterError:
            pass
        raise
    finally:
        for dev in rig.devices:
            dev.stop()
            dev.close()
    for t, detail in loop.safety.events:
        writer.add_event(t, "safety", detail, "warning")
    t_stop = clock.now_ns()
    writer.add_event(t_stop, "stop", {"completed": rec.completed, "end": rec.end_reason})
    writer.finish()
    finalise_session(folder, manifest, status="complete", stop_ns=t_stop)
    dT = np.concatenate(rec.truth_dT) if rec.truth_dT else None
    dT_dt = rig.plant.dt if dT is not None else bundles.spec.hop_s
    metrics = trial_metrics(rec.decisions, np.array(rec.window_f_rms), bundles.spec.hop_s, dT, dT_dt,
                            pol.config, 1.0 / cfg.decision_hz)
    if dT is None:  # no truth (a real rig): the IR labels of the recorded session
        metrics["max_dT"], metrics["time_over_dT_s"] = ir_label_max_dT(
            folder, bundles.spec, float(pol.config.get("dT_max_c", 30.0)), bundles.spec.hop_s)
    dura = False
    if reg.kind == "skull" and rec.tip_bone_mm:
        # the twin's own contours where there is a twin (truth); else the registered ones
        contours = rig.plant.geo.contours if getattr(rig, "plant", None) is not None else reg.contours
        tip = np.vstack(rec.tip_bone_mm)
        _, _, _, z_i = contours(np.arctan2(tip[:, 1], tip[:, 0]))
        dura = bool(np.any(tip[:, 2] < z_i - cfg.safety.dura_margin_mm))
    summary = {"policy": policy_name, "specimen": cfg.specimen, "protocol": cfg.protocol, "seed": seed,
               "repeat": repeat, "completed": rec.completed, "end_reason": rec.end_reason, "dura_breach": dura,
               **metrics, "duration_s": (rec.t_end_ns - t0) / 1e9,
               "interventions": [d for d in loop.safety.interventions()],
               "cooling_dwell_s": loop.safety.cooling_dwell_s(rec.t_end_ns),
               "timing": {"clock": clock.describe()["kind"], "servo_hz": cfg.servo.rate_hz, **rec.timing()},
               "session": sid}
    if constant:
        summary["constant_action"] = dict(zip(("v_f", "n", "a_p"), decision.constant_action))
        summary["constant_source"] = constant_source
    (folder / SUMMARY).write_text(json.dumps(summary, indent=2))
    return summary


def run(cfg: TrialConfig, progress=None) -> list[dict]:
    """All trials of ``cfg``: ``trials`` repeats of the learned policy, or with ``constant`` of the
    bundle's constant baseline, or with ``constant_from`` too of the learned trials' temporal mean action
    (repeat k uses seed ``cfg.seed + k`` either way, so the two pair)."""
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
            s = run_trial(cfg, bundles, k, constant, constant_action=action, constant_source=source)
            out.append(s)
            if progress:
                progress(s)
    return out
