"""Runtime benchmark: per-tick compute of the decision loop and the servo tick (with IK), p50/p99, and the
twin closed-loop speed as a multiple of real time. Targets: decision p99 < 5 ms, servo p99 < 0.5 ms.

With ``--live``, the second run of each seed is not the PyTorch one but the lean one with the live view
(``acq.live``, what ``--live`` serves) and one client subscribed to every channel (``acq.live_probe``, in
its own process, as Foxglove would be): the tick p99 with and without it (target: within 10 %). With
``--live --null`` both sides run without it: how far that ratio strays between identical sides, the
yardstick for the target. The ratio comes with a 95 % bootstrap interval over the trial pairs (whole
trials resampled: a trial's ticks are not independent of each other).

With ``--groove``, the second run of each seed is the lean one with the thermal bound's groove-heat
term (``runtime run --groove-heat``) instead of the PyTorch one: its cost per tick, on the same twin.

With ``--served``, also one wall-clock trial through the four real protocols (``ServedTwin``: nidaqmx
gRPC, ADS, DDS, image sequence): how late the 100 Hz servo ticks start, and the decision compute there.

The percentiles pool ``--trials`` trials (seeds 0..N-1, default 3: about 300 decision and 3,000 servo ticks
on a rib), so the p99 rests on a few dozen ticks rather than one or two. Each seed runs twice, side by
side: with the lean NumPy passes the runtime uses, and with the same networks through PyTorch per tick.

Usage: python bench/runtime.py --policy models/policy --observer models/observer [--specimen rib-02]
       [--protocol line|spiral]
       [--trials 3] [--live [--null] | --groove] [--served] [--realtime] [--rt-priority 20]

On the virtual clock (the default) the twin's loop runs several times faster than real time, and a live
client receives that many more messages per second; ``--realtime`` paces the trials to the wall clock,
as on a rig, where the loop idles between ticks.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# this file is named like the package it measures: import the package from the repository root
_ROOT = str(Path(__file__).resolve().parents[1])
sys.path[:] = [_ROOT] + [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from acq.live import LiveAddress, open_live  # noqa: E402
from acq.realtime import realtime_priority  # noqa: E402
from runtime.belief import DecisionLoop  # noqa: E402
from runtime.config import TrialConfig  # noqa: E402
from runtime.loop import ClosedLoop  # noqa: E402
from runtime.trial import load_bundles, run_trial  # noqa: E402
from training.dataset import pad_history  # noqa: E402
from training.observer.groove_heat import GrooveHeatConfig  # noqa: E402


def pytorch_per_tick(b) -> None:
    """Route one bundle pair's decision-tick networks through PyTorch (their batch path) instead of the
    lean NumPy passes, for the side-by-side comparison."""
    obs, pol = b.observer, b.policy
    probs, act = pol.probabilities, pol.act
    obs.predict_latest = lambda h: float(obs.predict_windows(
        obs.normalise(pad_history(np.asarray(h, dtype=np.float64), obs.history))[None])[0])
    pol.probabilities = lambda f, s: probs(np.atleast_1d(f), np.atleast_1d(s))[0]
    pol.act = lambda belief: tuple(float(x) for x in act(np.asarray(belief, dtype=np.float64)[None])[0])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", type=Path, default=Path("models/policy"))
    ap.add_argument("--observer", type=Path, default=Path("models/observer"))
    ap.add_argument("--specimen", default="rib-02")
    ap.add_argument("--protocol", choices=("line", "spiral"), default=None,
                    help="default: line on a rib, spiral on a skull")
    ap.add_argument("--trials", type=int, default=3, help="trials per mode, pooled for the percentiles")
    ap.add_argument("--served", action="store_true", help="also a wall-clock trial through the real protocols")
    ap.add_argument("--live", action="store_true", help="compare with the live view and one client instead of PyTorch")
    ap.add_argument("--live-clients", type=int, default=1, help="with --live: clients connected (0 or 1)")
    ap.add_argument("--null", action="store_true",
                    help="with --live: the second side runs without the view too (an A/A comparison: how far the "
                         "ratio strays between identical sides)")
    ap.add_argument("--client-nice", type=int, default=0,
                    help="with --live: the client process's nice value (a viewer beside the loop on a small machine)")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="run both sides under SCHED_FIFO at this priority (runtime run --rt-priority); the "
                         "client stays time-shared")
    ap.add_argument("--groove", action="store_true", help="compare with the groove-heat term instead of PyTorch")
    ap.add_argument("--realtime", action="store_true",
                    help="run the trials on the wall clock (as a rig does, `runtime run --realtime`), not the virtual one")
    a = ap.parse_args()
    if a.null and not a.live:
        sys.exit("--null is a control for --live: give both")
    if a.live and a.groove:
        sys.exit("--live and --groove are two different comparisons: pick one")
    modes = ("lean", "live") if a.live else ("lean", "groove") if a.groove else ("lean", "pytorch")
    times = {m: {"decision": [], "servo": [], "feed": []} for m in modes}
    speed = {m: [0.0, 0.0] for m in modes}  # trial s, wall s
    ends = {m: [] for m in modes}  # per trial: how many ticks of each kind the mode had timed by its end
    cur = {"mode": "lean"}
    orig_d, orig_s, orig_f = ClosedLoop.decision_tick, ClosedLoop.servo_tick, DecisionLoop.feed

    def dec(self, t):
        t0 = time.perf_counter()
        orig_d(self, t)
        times[cur["mode"]]["decision"].append(time.perf_counter() - t0)

    def srv(self, t, dt):
        t0 = time.perf_counter()
        r = orig_s(self, t, dt)
        times[cur["mode"]]["servo"].append(time.perf_counter() - t0)
        return r

    def feed(self, *args):  # the features and the thermal bound of one routed DAQ block, outside the ticks
        t0 = time.perf_counter()
        r = orig_f(self, *args)
        times[cur["mode"]]["feed"].append(time.perf_counter() - t0)
        return r

    ClosedLoop.decision_tick, ClosedLoop.servo_tick, DecisionLoop.feed = dec, srv, feed
    histories = []
    with realtime_priority(a.rt_priority) as sched, tempfile.TemporaryDirectory() as tmp:
        print(f"the loop's thread: {sched}")
        protocol = a.protocol or ("spiral" if a.specimen.startswith("skull") else "line")
        cfgs = {m: TrialConfig(policy=a.policy, observer=a.observer, out=Path(tmp) / m, specimen=a.specimen,
                               protocol=protocol, groove_heat=GrooveHeatConfig(enabled=m == "groove"),
                               realtime=a.realtime)
                for m in modes}
        bundles = {m: load_bundles(cfgs[m]) for m in modes}
        if "pytorch" in modes:
            pytorch_per_tick(bundles["pytorch"])
        view, client = live_client(a.live_clients, a.client_nice) if a.live and not a.null else (None, None)
        lean_obs = bundles["lean"].observer
        predict = lean_obs.predict_latest

        def observed(h):
            histories.append(np.array(h))
            return predict(h)

        lean_obs.predict_latest = observed
        for seed in range(a.trials):  # the two modes alternate, so the machine's drift hits both alike
            for m in modes:
                cur["mode"] = m
                t0 = time.perf_counter()
                sent = view.published if view is not None else 0
                s = run_trial(cfgs[m], bundles[m], seed, constant=False, live=view if m == "live" else None)
                if m == "live" and view is not None:
                    print(f"live view, seed {seed}: {s['live_drops']} drops, {view.published - sent} messages "
                          "published")
                speed[m][1] += time.perf_counter() - t0
                speed[m][0] += s["duration_s"]
                ends[m].append({k: len(v) for k, v in times[m].items()})
        lean_obs.predict_latest = predict
        if view is not None:
            if client is not None:
                os.kill(client, signal.SIGTERM)
                os.waitpid(client, 0)
            view.close()
    ClosedLoop.decision_tick, ClosedLoop.servo_tick, DecisionLoop.feed = orig_d, orig_s, orig_f
    targets = {"decision": 5.0, "servo": 0.5}
    pct = {m: {k: np.percentile(np.array(v) * 1e3, [50, 99]) for k, v in times[m].items()} for m in modes}
    for k in ("decision", "servo", "feed"):
        if a.groove:
            lp, gp = pct["lean"][k], pct["groove"][k]
            goal = f"; p99 / target {targets[k]:g} ms = {gp[1] / targets[k]:.2f}" if k in targets else ""
            print(f"{k:9s} {'tick' if k in targets else 'call'}: without the groove term p50 {lp[0]:.3f} ms  p99 "
                  f"{lp[1]:.3f} ms | with it p50 {gp[0]:.3f} ms  p99 {gp[1]:.3f} ms (n={len(times['groove'][k])}; "
                  f"groove / plain p99 = {gp[1] / lp[1]:.3f}{goal})")
            continue
        if k not in targets:  # the features' call: reported with the groove comparison only
            continue
        if a.live:
            lp, vp = pct["lean"][k], pct["live"][k]
            side = "without it again (--null)" if a.null else f"with --live and {a.live_clients} client(s)"
            lo, hi = ratio_interval(per_trial(times["lean"][k], ends["lean"], k),
                                    per_trial(times["live"][k], ends["live"], k))
            print(f"{k:9s} tick: without --live p50 {lp[0]:.3f} ms  p99 {lp[1]:.3f} ms | {side} "
                  f"p50 {vp[0]:.3f} ms  p99 {vp[1]:.3f} ms (n={len(times['live'][k])}; live / plain p99 = "
                  f"{vp[1] / lp[1]:.3f}, 95 % interval over the {a.trials} trial pairs {lo:.3f}-{hi:.3f}; "
                  "target <= 1.10)")
            continue
        lp, tp = pct["lean"][k], pct["pytorch"][k]
        print(f"{k:9s} tick: p50 {lp[0]:.3f} ms  p99 {lp[1]:.3f} ms  (n={len(times['lean'][k])}; p99 / target "
              f"{targets[k]:g} ms = {lp[1] / targets[k]:.2f}) | with PyTorch per tick: p50 {tp[0]:.3f} ms  p99 "
              f"{tp[1]:.3f} ms (lean / PyTorch p99 = {lp[1] / tp[1]:.2f})")
    # the lean trial's observer calls replayed alone: the pass's own cost, without the twin beside it
    alone = []
    for h in histories:
        t0 = time.perf_counter()
        predict(h)
        alone.append(time.perf_counter() - t0)
    ms = np.array(alone) * 1e3
    print(f"observer alone (the trials' {len(ms)} histories replayed back to back): p50 "
          f"{np.percentile(ms, 50):.3f} ms  p99 {np.percentile(ms, 99):.3f} ms")
    for m in modes:
        trial_s, wall = speed[m]
        print(f"closed loop ({m}): {trial_s:.1f} s of trial in {wall:.1f} s wall = {trial_s / wall:.2f}x real time "
              "(including twin, recording and finalising)")
    if a.served:
        served(a)


def per_trial(values: list, ends: list[dict], kind: str) -> list[np.ndarray]:
    """One mode's tick times of one kind, split into its trials."""
    cut = [0] + [e[kind] for e in ends]
    return [np.asarray(values[a:b]) for a, b in zip(cut, cut[1:])]


def ratio_interval(plain: list[np.ndarray], other: list[np.ndarray], n_boot: int = 2000,
                   seed: int = 0) -> tuple[float, float]:
    """95 % bootstrap interval of p99(other) / p99(plain), the ticks pooled over trials as the figure pools
    them, resampling whole trial pairs (one seed: its two sides ran one after the other): the trial is the
    unit that repeats, its ticks are not independent of each other."""
    rng = np.random.default_rng(seed)
    n = len(plain)
    ratios = np.empty(n_boot)
    for b in range(n_boot):
        pick = rng.integers(0, n, n)
        ratios[b] = (np.percentile(np.concatenate([other[i] for i in pick]), 99)
                     / np.percentile(np.concatenate([plain[i] for i in pick]), 99))
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return float(lo), float(hi)


def live_client(clients: int = 1, nice: int = 0):
    """A live view on a free loopback port and one client process subscribed to all of it (or none): its
    pid. The client is time-shared even when the bench runs under ``--rt-priority``, as a viewer would be."""
    view = open_live(LiveAddress("127.0.0.1", 0))
    if clients < 1:
        return view, None
    argv = ["nice", "-n", str(nice), sys.executable, "-m", "acq.live_probe", str(view.port), "--seconds", "86400"]
    client = os.posix_spawnp("nice", argv, {"PYTHONPATH": _ROOT, "PATH": "/usr/bin:/bin"},
                             file_actions=[(os.POSIX_SPAWN_OPEN, 1, os.devnull, os.O_WRONLY, 0)],
                             scheduler=(os.SCHED_OTHER, os.sched_param(0)))
    time.sleep(2.0)  # connected and subscribed
    return view, client


def served(a) -> None:
    from acq.devices.twins.served import ServedTwin
    from runtime.registration import SpecimenRegistration
    from runtime.trial import closed_loop_rig

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        twin_cfg = TrialConfig(policy=a.policy, observer=a.observer, out=tmp, specimen=a.specimen)
        SpecimenRegistration.from_twin(closed_loop_rig(twin_cfg, 0).plant, a.specimen).save(tmp / "reg.toml")
        with ServedTwin(a.specimen, tmp / "frames", dds_domain=201, lifetime_s=300) as st:
            (tmp / "rig.toml").write_text(st.rig_file_text())
            cfg = TrialConfig(policy=a.policy, observer=a.observer, out=tmp / "trials", specimen=a.specimen,
                              rig=str(tmp / "rig.toml"), registration=tmp / "reg.toml")
            s = run_trial(cfg, load_bundles(cfg), 0, constant=False)
    tm = s["timing"]
    print(f"served rig (wall clock, nidaqmx/ADS/DDS/opencv): {s['end_reason']}, {s['duration_s']:.1f} s; servo tick "
          f"start late p50 {tm['servo_late_p50_ms']:.3f} ms, p99 {tm['servo_late_p99_ms']:.3f} ms, max "
          f"{tm['servo_late_max_ms']:.3f} ms at {tm['servo_hz']:g} Hz; decision compute p99 "
          f"{tm['decision_compute_p99_ms']:.3f} ms")


if __name__ == "__main__":
    main()
