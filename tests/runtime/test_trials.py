"""Closed-loop trials on the twin: session format, feed tracking, bundle refusal, fault injection, CLI."""

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner

from runtime.config import TrialConfig
from runtime.trial import RuntimeDataError, load_bundles, run_trial


def cfg_for(bundles_dir, out, **kw):
    obs, pol = bundles_dir
    return TrialConfig(policy=pol, observer=obs, out=out, specimen="rib-02", **kw)


@pytest.fixture(scope="module")
def constant_trial(bundles_dir, bundles, tmp_path_factory):
    cfg = cfg_for(bundles_dir, tmp_path_factory.mktemp("trials"))
    return cfg, run_trial(cfg, bundles, 0, constant=True)


def test_trial_is_a_session_with_summary(constant_trial, bundles):
    from acq.inspect import check_session
    from features.build import session_rows

    cfg, s = constant_trial
    folder = Path(cfg.out) / s["session"]
    assert s["completed"] and not s["dura_breach"] and s["policy"] == "constant"
    for key in ("specimen", "protocol", "seed", "repeat", "max_force", "max_dT", "max_dT_hat", "time_over_force_s",
                "time_over_dT_s", "return", "duration_s", "interventions"):
        assert key in s
    assert json.loads((folder / "summary.json").read_text())["session"] == s["session"]
    assert s["max_force"] > 5.0 and s["max_dT"] > 1.0  # it really cut bone
    assert s["transect"] == s["repeat"] == 0 and s["twin_profile"] == "realistic"
    assert s["observer_n"] > 10 and s["observer_mae_c"] >= abs(s["observer_bias_c"])  # the observer vs the truth
    assert s["observer_r2"] is not None and s["observer_r2"] <= 1.0
    tm = s["timing"]  # the virtual clock starts every tick on time; decisions cost real compute
    assert tm["clock"] == "virtual" and tm["servo_late_max_ms"] == 0.0 and 0 < tm["decision_compute_p50_ms"] < 1e3
    rep = check_session(folder)
    assert rep.ok, rep.faults
    ev = pl.read_parquet(folder / "events.parquet")
    assert {"action", "belief", "start", "stop"} <= set(ev["kind"].to_list())
    rows, _ = session_rows(folder, bundles.spec)
    assert rows.height > 100
    assert s["session_status"] == "complete" and s["fault"] is None


def test_a_completed_trial_walks_the_phases_in_order(constant_trial):
    """approach -> cut -> retract (path finished) -> done, each change a ``phase`` event; holds toggle
    only inside approach and cut."""
    cfg, s = constant_trial
    ev = pl.read_parquet(Path(cfg.out) / s["session"] / "events.parquet").filter(pl.col("kind") == "phase")
    changes = [json.loads(d) for d in ev["detail"]]
    moves = [(c["to"], c["why"]) for c in changes if "hold" not in c]
    assert moves == [("approach", "start"), ("cut", "first cut waypoint"), ("retract", "path finished"),
                     ("done", "retracted")], moves
    assert all(c["to"] in ("approach", "cut") for c in changes if "hold" in c)


def test_servo_tracks_commanded_feed_on_twin(constant_trial, bundles):
    cfg, s = constant_trial
    folder = Path(cfg.out) / s["session"]
    r = pl.read_parquet(folder / "robot.parquet")
    t = (r["t_ns"].to_numpy() - r["t_ns"][0]) / 1e9
    x = r["x"].to_numpy() * 1e3
    v = np.gradient(x, t)
    v_f = bundles.policy.constant_action[0]
    steady = np.abs(v - v_f) < 0.5 * v_f
    assert steady.sum() > 300  # several seconds of cutting at the feed
    # mean measured feed over the steady cut within 3 % of the commanded feed despite lag and jitter
    idx = np.flatnonzero(steady)
    mid = idx[len(idx) // 5: -len(idx) // 5]
    assert abs((x[mid[-1]] - x[mid[0]]) / (t[mid[-1]] - t[mid[0]]) - v_f) < 0.03 * v_f


def test_refuses_bundle_with_other_feature_spec(bundles_dir, tmp_path):
    from features import FeatureSpec

    other = FeatureSpec(window_s=0.2)
    with pytest.raises(RuntimeDataError, match="refusing"):
        load_bundles(cfg_for(bundles_dir, tmp_path), spec=other)


class _NanObserver:
    """Observer whose output turns NaN once ``t_rel() > t_on_s`` (a NaN burst)."""

    def __init__(self, inner, t_rel, t_on_s):
        self.inner, self.t_rel, self.t_on = inner, t_rel, t_on_s
        self.input_columns, self.history = inner.input_columns, inner.history

    def predict_latest(self, h):
        return float("nan") if self.t_rel() > self.t_on else self.inner.predict_latest(h)


def _inject(kind, t_fault_s=3.0):
    def wrap(rig, decision):
        state = {}

        def t_rel():
            c = rig.daq.clock
            state.setdefault("t0", c.now_ns())
            return (c.now_ns() - state["t0"]) / 1e9

        read, cmd = rig.daq.read, rig.robot.command_joints
        scale = np.array([c.scale for c in rig.daq.channels])
        if kind == "dropout":
            rig.daq.read = lambda: [] if t_rel() > t_fault_s else read()
        elif kind == "frozen":
            def frozen():
                blocks = read()
                if t_rel() > t_fault_s:
                    for b in blocks:
                        b.codes[:] = state.setdefault("codes", b.codes[0].copy())
                return blocks
            rig.daq.read = frozen
        elif kind == "inclusion":
            def hard():
                blocks = read()
                if t_rel() > t_fault_s:
                    for b in blocks:
                        b.codes[:, 2] = np.clip(b.codes[:, 2] + 80.0 / scale[2], -32768, 32767).astype(np.int16)
                return blocks
            rig.daq.read = hard
        elif kind == "robot_lag":
            rig.robot.command_joints = lambda q: None if t_fault_s < t_rel() < t_fault_s + 1.5 else cmd(q)
        elif kind == "nan":
            decision.observer = _NanObserver(decision.observer, t_rel, t_fault_s)
        rig.daq.start = _wrap_start(rig.daq.start, state)

    return wrap


def _wrap_start(start, state):
    def s(clock):
        start(clock)
        state["t0"] = clock.now_ns()
    return s


@pytest.mark.parametrize("kind,cause", [("dropout", "daq_stale"), ("frozen", "daq_frozen"), ("nan", "decision"),
                                        ("inclusion", "force"), ("robot_lag", "tracking")])
def test_fault_injection_ends_safe(kind, cause, bundles_dir, bundles, tmp_path):
    cfg = cfg_for(bundles_dir, tmp_path, max_duration_s=30.0)
    s = run_trial(cfg, bundles, 0, constant=True, wrap=_inject(kind))
    assert not s["completed"]
    assert s["end_reason"] == cause
    causes = [(i["cause"], i["action"]) for i in s["interventions"]]
    assert (cause, "retract") in causes
    assert s["duration_s"] < 6.0  # stopped soon after the fault at 3 s
    assert s["session_status"] == "incomplete" and s["fault"].startswith(f"retract on {cause}: "), s["fault"]
    folder = Path(cfg.out) / s["session"]
    from acq.inspect import check_session

    assert check_session(folder).ok, check_session(folder).faults
    ev = pl.read_parquet(folder / "events.parquet").filter(pl.col("kind") == "safety")
    assert any(json.loads(d)["cause"] == cause for d in ev["detail"])
    sp = pl.read_parquet(folder / "spindle.parquet")
    assert sp["n_cmd"][-1] == 0.0  # spindle stopped
    r = pl.read_parquet(folder / "robot.parquet")
    z_cmd = r["z_cmd"].to_numpy()
    assert z_cmd[-1] > z_cmd[-60:].min() + 1e-3 or kind == "robot_lag"  # retracted upwards


def test_cli_run_and_compare(bundles_dir, tmp_path):
    from runtime.cli import main

    obs, pol = bundles_dir
    out = tmp_path / "t"
    runner = CliRunner()
    common = ["run", "--policy", str(pol), "--observer", str(obs), "--trials", "2", "--out", str(out),
              "--max-duration", "6"]
    for extra in ([], ["--constant"]):  # learned, then the constant baseline on the same seeds
        r = runner.invoke(main, common + extra)
        # 6 s is short of the line: each trial stops at the limit, which is a failed trial (exit 1, named)
        assert r.exit_code == 1 and r.stderr.count("retract on timeout: trial exceeded 6 s") == 2, r.output
    names = sorted(p.name for p in out.iterdir() if (p / "summary.json").exists())
    assert len(names) == 4 and sum("constant" in n for n in names) == 2
    cut = {n: json.loads((out / n / "session.json").read_text())["specimen"]["transect"] for n in names}
    assert sorted(cut.values()) == [0, 0, 1, 1] and all(cut[n] == int(n.split("_r")[1][0]) for n in names)
    r = runner.invoke(main, ["compare", str(out), "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert res["pairs"]["unit"] == "trial pair" and res["pairs"]["metrics"]["max_force"]["n"] == 2
    assert set(res["pairs"]["metrics"]["return"]) == {"learned", "constant", "p", "n"}
    # two repeats of one rib: one independent unit, and the command says so
    assert res["per_specimen"]["unit"] == "specimen" and res["per_specimen"]["n"] == 1
    assert res["per_specimen"]["metrics"]["max_force"]["t_p"] is None
    assert "2 pairs come from 1 specimen(s)" in res["warning"]
    r = runner.invoke(main, ["compare", str(out), "--no-figures"])
    assert r.exit_code == 0 and "warning: 2 pairs come from 1 specimen(s): repeats" in r.stderr
    assert "unit: trial pair (2 pairs from 1 specimens)" in r.stdout and "Wilcoxon p" in r.stdout
    assert list((out / "figures").glob("*.png"))
    r = runner.invoke(main, ["run", "--policy", str(tmp_path / "nope"), "--observer", str(obs), "--out", str(out)])
    assert r.exit_code == 2 and r.output.startswith("error:")
    r = runner.invoke(main, common + ["--servo-hz", "200", "--overwrite"])
    assert r.exit_code == 2 and "exceeds the robot's command rate 100 Hz" in r.output
    r = runner.invoke(main, common + ["--decision-hz", "20", "--overwrite"])  # the bundle was trained at 0.1 s
    assert r.exit_code == 2 and "trained for one every 0.1 s: use --decision-hz 10" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = runner.invoke(main, ["compare", str(tmp_path / "empty_missing")])
    assert r.exit_code == 1
    assert "Examples" in runner.invoke(main, ["run", "--help"]).output


class _BlindObserver:
    """An observer outside its domain: it reports a fifth of the rise (fault injection)."""

    def __init__(self, inner):
        self._inner = inner
        self.input_columns, self.history = inner.input_columns, inner.history
        self.thermal_bound = inner.thermal_bound

    def predict_latest(self, h):
        return 0.2 * self._inner.predict_latest(h)


def test_thermal_bound_cools_a_cut_the_observer_underestimates(bundles_dir, bundles, tmp_path):
    from dataclasses import replace

    from runtime.config import SafetyConfig
    from runtime.ir_correction import IrCorrectionConfig

    def blind(rig, decision):
        decision.observer = _BlindObserver(decision.observer)

    runs = {}
    for hold in (False, True):  # the bound alone: the camera's labels would correct the blind observer too
        cfg = cfg_for(bundles_dir, tmp_path / str(hold), max_duration_s=90.0, ir_correction=IrCorrectionConfig(enabled=False),
                      safety=replace(SafetyConfig(), dT_max_c=8.0, dT_margin_c=30.0, thermal_hold=hold))
        runs[hold] = run_trial(cfg, bundles, 0, constant=True, wrap=blind)
    off, on = runs[False], runs[True]
    assert off["completed"] and on["completed"]
    assert off["max_dT_hat"] < 8.0 < off["max_dT"]  # the blind observer never sees the threshold
    dwell = [i for i in on["interventions"] if i["cause"] == "temperature_dwell"]
    assert dwell and dwell[0]["action"] == "hold" and dwell[0]["source"] == "thermal bound"
    assert on["cooling_dwell_s"] > 0.5 and on["duration_s"] > off["duration_s"]
    assert on["max_dT"] < off["max_dT"] - 1.0  # the dwells kept the true rise lower


def test_ir_labels_correct_a_blind_observer_for_the_safety_layers(bundles_dir, bundles, tmp_path):
    """The same blind observer with the camera's labels in the loop: the bias they measure lifts the
    safety cue to the true rise, so the dwell acts on it (the policy still sees the blind dT_hat)."""
    from dataclasses import replace

    from runtime.config import SafetyConfig

    def blind(rig, decision):
        decision.observer = _BlindObserver(decision.observer)
        decision.observer.thermal_bound = None
        decision._bound = None  # the labels alone

    cfg = cfg_for(bundles_dir, tmp_path, max_duration_s=20.0,
                  safety=replace(SafetyConfig(), dT_max_c=60.0, dT_margin_c=30.0))
    s = run_trial(cfg, bundles, 0, constant=True, wrap=blind)
    assert s["ir_labels_used"] >= 10 and s["ir_labels_refused"] <= 2
    assert s["ir_bias_c"] > 0.5 * s["max_dT"]  # dT_hat reads a fifth of the rise: the bias is most of it
    folder = Path(cfg.out) / s["session"]
    ev = pl.read_parquet(folder / "events.parquet")
    beliefs = [json.loads(d) for d in ev.filter(pl.col("kind") == "belief")["detail"]]
    late = [b for b in beliefs if b["ir_bias"] > 0]
    assert late and all(b["dT_safe"] >= b["dT_hat"] + b["ir_bias"] for b in late)
    assert len(ev.filter(pl.col("kind") == "ir_label")) == s["ir_labels_used"]


def test_a_pitch_command_after_the_path_is_done_never_restarts_it(bundles_dir, bundles, tmp_path):
    from acq.clock import VirtualClock
    from acq.devices.twin import TwinRig
    from acq.session import SessionRun
    from runtime.belief import DecisionLoop
    from runtime.kinematics import IiwaKinematics
    from runtime.loop import ClosedLoop
    from runtime.registration import SpecimenRegistration
    from schemas import Manifest

    cfg = cfg_for(bundles_dir, tmp_path)
    rig, clock = TwinRig("rib-02", seed=0, protocol="closed_loop"), VirtualClock()
    manifest = Manifest(session_id="pitch", specimen={"id": "rib-02", "kind": "rib"}, rig=rig.describe(),
                        devices={d.family: d.describe() for d in rig.devices if d.family != "truth"},
                        protocol={"name": "closed_loop_line"}, clock=clock.describe(), software={},
                        start_ns=clock.now_ns())
    with SessionRun(tmp_path / "pitch", rig, clock, manifest, threaded=False) as session:
        session.start_devices()
        decision = DecisionLoop(bundles.spec, bundles.observer, bundles.policy, constant=True)
        loop = ClosedLoop(cfg, session, decision, IiwaKinematics(), bundles.policy.constant_action,
                          "constant", SpecimenRegistration.from_twin(rig.plant))
        loop.start()
        loop._replan(clock.now_ns(), loop.cmd.a_p + 0.3)  # before the cut: a new approach at the new depth
        assert loop.cmd.a_p == pytest.approx(bundles.policy.constant_action[2] + 0.3)
        s = loop.servo
        s.i_next = len(s.wp)  # the whole path is done, the final retract not yet begun
        done = s.wp
        loop._replan(clock.now_ns(), loop.cmd.a_p - 0.3)
        assert loop.servo.wp is done and loop.servo.finished


def test_decision_period_check_compares_whole_nanoseconds_and_suggests_a_rate_that_passes():
    import re

    from runtime.trial import RuntimeUsageError, check_decision_period

    check_decision_period({}, 20.0)  # a bundle that records no period is taken as it is
    check_decision_period({"decision_period_s": 0.1}, 10.0)
    with pytest.raises(RuntimeUsageError) as exc:
        check_decision_period({"decision_period_s": 0.15}, 6.66667)  # 149.999925 ms, not 150 ms
    suggested = float(re.search(r"use --decision-hz ([0-9.]+)", str(exc.value)).group(1))
    check_decision_period({"decision_period_s": 0.15}, suggested)


def test_constant_from_learned_trials_holds_their_temporal_mean(bundles_dir, tmp_path):
    from runtime.cli import main

    obs, pol = bundles_dir
    runner = CliRunner()
    common = ["run", "--policy", str(pol), "--observer", str(obs), "--trials", "2", "--max-duration", "5"]
    learned, paper = tmp_path / "learned", tmp_path / "paper"
    r = runner.invoke(main, common + ["--out", str(paper), "--constant", "--constant-from", str(learned)])
    assert r.exit_code == 1 and "is not a folder of trials" in r.output
    learned.mkdir()
    r = runner.invoke(main, common + ["--out", str(paper), "--constant", "--constant-from", str(learned)])
    assert r.exit_code == 1 and "no learned line trial of rib-02" in r.output  # nothing to take the mean of yet
    r = runner.invoke(main, common + ["--out", str(paper), "--constant-from", str(learned)])
    assert r.exit_code == 2 and "needs constant" in r.output
    r = runner.invoke(main, common + ["--out", str(learned)])
    assert r.exit_code == 1 and r.stderr.count(": retract on timeout:") == 2, r.output  # stopped at the limit
    acts = []
    for f in sorted(learned.iterdir()):
        ev = pl.read_parquet(f / "events.parquet").filter(pl.col("kind") == "action")
        acts += [(d["v_f"], d["n"], d["a_p"]) for d in map(json.loads, ev["detail"]) if d["source"] == "learned"]
    want = np.mean(acts, axis=0)
    r = runner.invoke(main, common + ["--out", str(paper), "--constant", "--constant-from", str(learned)])
    assert r.exit_code == 1 and r.stderr.count(": retract on timeout:") == 2, r.output
    for f in sorted(paper.glob("*_constant_*")):
        s = json.loads((f / "summary.json").read_text())
        got = [s["constant_action"][k] for k in ("v_f", "n", "a_p")]
        assert np.allclose(got, want, rtol=1e-12) and "2 learned trial(s)" in s["constant_source"]
        ev = pl.read_parquet(f / "events.parquet").filter(pl.col("kind") == "action")
        held = {(d["v_f"], d["n"], d["a_p"]) for d in map(json.loads, ev["detail"])}
        assert held == {tuple(got)}  # the whole trial, from its first command, holds that one action
    r = runner.invoke(main, ["compare", str(learned), "--constant-dir", str(paper), "--json", "--no-figures"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["pairs"]["metrics"]["max_force"]["n"] == 2
    r = runner.invoke(main, ["compare", str(learned), "--constant-dir", str(paper), "--no-figures"])
    assert r.exit_code == 0 and "constant: temporal mean of 2 learned trial(s)" in r.output
    assert "pool" not in r.output  # one protocol: nothing pooled
    r = runner.invoke(main, ["compare", str(learned), "--constant-dir", str(paper), "--protocol", "spiral"])
    assert r.exit_code == 1 and "no learned/constant pairs" in r.output


def test_the_safety_filter_slows_the_learned_policy_under_a_low_force_threshold(bundles_dir, bundles, tmp_path):
    """With F_max at 12 N the learned policy cuts well above it; the filter sends slower actions, logged as
    ``filter`` events, and keeps the force lower than the same trial without it."""
    from dataclasses import replace

    from runtime.config import SafetyConfig
    from runtime.safety_filter import FilterConfig

    runs = {}
    for on in (False, True):
        cfg = cfg_for(bundles_dir, tmp_path / str(on), max_duration_s=40.0, filter=FilterConfig(enabled=on),
                      safety=replace(SafetyConfig(), f_max_n=12.0, force_margin_n=40.0))
        runs[on] = run_trial(cfg, bundles, 0, constant=False)
    off, on = runs[False], runs[True]
    assert off["completed"] and on["completed"]
    assert off["filter_ticks"] == 0 and on["filter_ticks"] > 10 and on["filter_mean_dv_f_mm_s"] > 0
    assert on["max_force"] < off["max_force"] - 2.0 and on["duration_s"] > off["duration_s"]
    ev = pl.read_parquet(Path(tmp_path / "True") / on["session"] / "events.parquet")
    filt = [json.loads(d) for d in ev.filter(pl.col("kind") == "filter")["detail"]]
    reflex = [f for f in filt if f.get("reflex")]
    assert len(filt) - len(reflex) == on["filter_ticks"] and len(reflex) == on["filter_reflexes"] > 0
    assert all(f["sent"][0] <= f["policy"][0] + 1e-9 and f["sent"][2] == f["policy"][2] for f in filt)
    # between decisions the reflex predicts the force limit for what it sends
    assert all(f["predicted_force_n"] <= 12.0 - FilterConfig().force_margin_n + 1e-9 for f in reflex if f["admissible"])
    assert on["feed_holds"] == on["supervisor_holds"] + on["filter_holds"]


def test_after_an_intervention_the_feed_comes_back_at_the_filters_rise_rate(bundles_dir, bundles, tmp_path):
    """Under a low force threshold the filter trims the learned policy's feed again and again. After each
    filtered tick the next sent feed rises at most ``feed_rise_mm_s2`` / decision rate above the one in
    force; with the ramp off the feed jumps back to the policy's in one tick."""
    from dataclasses import replace

    from runtime.config import SafetyConfig
    from runtime.safety_filter import FilterConfig

    def jumps(rise):
        out = tmp_path / str(rise)
        cfg = cfg_for(bundles_dir, out, max_duration_s=40.0, filter=FilterConfig(feed_rise_mm_s2=rise),
                      safety=replace(SafetyConfig(), f_max_n=12.0, force_margin_n=40.0))
        s = run_trial(cfg, bundles, 0, constant=False)
        ev = pl.read_parquet(out / s["session"] / "events.parquet")
        filtered = {t for t, d in zip(*ev.filter(pl.col("kind") == "filter")[["t_ns", "detail"]])
                    if not json.loads(d).get("reflex") and json.loads(d)["sent"][0] < json.loads(d)["policy"][0]}
        acts = [(t, json.loads(d)["v_f"]) for t, d in zip(*ev.filter(pl.col("kind") == "action")[["t_ns", "detail"]])]
        assert len(filtered) > 5
        return [v1 - v0 for (t0, v0), (_, v1) in zip(acts, acts[1:]) if t0 in filtered]

    step = 2.0 / 10.0  # 2 mm/s per s at the 10 Hz decision rate
    assert max(jumps(2.0)) <= step + 1e-9
    assert max(jumps(None)) > 3 * step


def test_the_groove_heat_term_lifts_the_bound_by_what_earlier_laps_left(bundles_dir, bundles, tmp_path):
    """A skull spiral on the twin whose bone keeps the heat of earlier laps, cut by the constant policy
    with the temperature limits out of reach, once with the bound's groove-heat term and once without:
    the cut is the same, and the bounds differ by the term at every decision, which grows past the
    first lap (training.observer.groove_heat)."""
    from dataclasses import replace

    from runtime.config import SafetyConfig
    from training.observer.groove_heat import GrooveHeatConfig

    runs = {}
    for on in (False, True):
        cfg = replace(cfg_for(bundles_dir, tmp_path / str(on), max_duration_s=70.0,
                              safety=replace(SafetyConfig(), dT_max_c=60.0, dT_margin_c=30.0),
                              groove_heat=GrooveHeatConfig(enabled=on)),
                      specimen="skull-a", protocol="spiral", twin_profile="realistic-lap-heat")
        s = run_trial(cfg, bundles, 0, constant=True)
        ev = pl.read_parquet(Path(cfg.out) / s["session"] / "events.parquet")
        runs[on] = s, [json.loads(d) for d in ev.filter(pl.col("kind") == "belief")["detail"]]
    (off, b_off), (on, b_on) = runs[False], runs[True]
    assert off["max_dT"] == on["max_dT"] and off["duration_s"] == on["duration_s"]  # the same cut
    assert off["max_dT_groove"] is None and all(b["dT_groove"] is None for b in b_off)
    assert len(b_on) == len(b_off)
    diff = np.array([a["dT_bound"] - b["dT_bound"] for a, b in zip(b_on, b_off)])
    groove = np.array([a["dT_groove"] for a in b_on])
    assert np.allclose(diff, groove, atol=1e-9) and groove.min() >= 0.0
    assert on["max_dT_groove"] > 0.3 and groove[: len(groove) // 4].max() < 0.05  # none before the lap closes
    assert on["bound_coverage"] >= off["bound_coverage"]
