"""Scaling of the suite's batch commands (prints Markdown tables; not a test).

Run: ``python bench/scale.py [--tasks 8] [--repeats 3] [--sessions 16] [--ray-address ADDR]``. One section per function;
part 1 is the Ray executor (``schemas.executor``):

1. :func:`task_overhead`: the wall time per task of the Ray executor against the local process pool, side
   by side in one run, at 2 workers, for a 1 s twin session (``acq campaign``'s task: a burr of one
   session) and for a features task (``features build``'s: one session's rows). Each measurement is a
   process of its own, as a command is: ``tasks`` tasks, per-task wall time = wall time x workers /
   tasks, median over ``repeats`` alternating runs, with the compute inside the task (median over
   tasks) and the ratio ray / local (target <= 1.15). Local: the process pool the command starts.
   Ray, warm: a command whose Ray workers already run (the per-task cost); Ray, cold: a command that
   joins the cluster and starts its workers (what one command pays once).
2. :func:`throughput`: sessions per second of a campaign (1 s sessions) and then of a features build of
   its sessions, each a command of its own joining the cluster (cold), at 1 and 2 workers on each
   executor, and the scaling efficiency ``rate(2) / (2 rate(1))``.
3. object storage (``bench/storage.py``'s :func:`storage_rates`): upload, download, read-back and
   staging rates to a loopback S3 server (moto) against a plain file copy, and the bytes one second of a
   twin session takes on disk.
4. :func:`projection`: from sections 1 and 3, the hours of a 10,000-session campaign and its dataset
   build on a 16-node, 32-core cluster, with the arithmetic printed.

The cluster is a local Ray of 2 CPUs started once (or the one at ``--ray-address``), not counted.
Figures depend on the machine and on what else runs on it: the 1-minute load average is printed.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from schemas.executor import ExecutorConfig, executor_session, map_tasks  # noqa: E402

WORKERS = 2


def _timed(fn, item):
    """``fn(item)`` and the seconds it took inside the worker."""
    t = time.perf_counter()
    fn(item)
    return time.perf_counter() - t


def _warm(modules: tuple[str, ...]) -> None:
    """Import what the tasks import, then hold the worker a moment, so that each worker gets one."""
    import importlib

    for m in modules:
        importlib.import_module(m)
    time.sleep(0.5)


def _sessions(out: Path, n: int) -> list:
    """``n`` one-session burr chains (campaign tasks) of 1 s twin sessions into ``out``."""
    from acq.recorder import RecordConfig

    return [[RecordConfig(out=out, specimen="rib-01", v_f=3.0, n=20000.0, a_p=1.0, duration_s=1.0, seed=i,
                          session_id=f"s{i:03d}", transect=i % 8, tool_id=f"burr-{i}", tool_change=True)]
            for i in range(n)]


def measure(job: dict) -> dict:
    """One measurement in this process (a command's part): ``job`` names the section, the task kind, the
    executor, workers, the cluster's address and the folders."""
    cfg = ExecutorConfig(job["executor"], job["workers"], job.get("address"))
    t_join = time.perf_counter()
    with executor_session(cfg):
        t_join = time.perf_counter() - t_join
        if job["section"] == "throughput":
            return _throughput_run(job, cfg)
        from acq.campaign import _chain
        from features.build import _build_one
        from features.spec import FeatureSpec

        out = Path(job["out"])
        if job["kind"] == "twin":
            fn, items = _chain, _sessions(out, job["tasks"])
        else:
            fn = partial(_build_one, out=str(out), spec_dict=FeatureSpec().to_dict())
            items = sorted(str(p.parent) for p in Path(job["sessions"]).glob("*/session.json"))
        if job.get("warm"):  # start the workers and their imports first
            list(map_tasks(_warm, [("acq.campaign", "features.build")] * cfg.workers, cfg))
        t = time.perf_counter()
        inner = [o for _, o in map_tasks(partial(_timed, fn), items, cfg) if not isinstance(o, BaseException)]
        wall = time.perf_counter() - t
    if len(inner) != len(items):
        raise RuntimeError(f"{len(items) - len(inner)} task(s) failed")
    return {"wall_s": wall, "inner_s": inner, "tasks": len(items), "join_s": t_join}


def _throughput_run(job: dict, cfg: ExecutorConfig) -> dict:
    from acq.campaign import CampaignConfig, run_campaign
    from features.build import BuildConfig, build_dataset

    out = Path(job["out"])
    t = time.perf_counter()
    n = len(run_campaign(CampaignConfig(out=out / "sessions", specimens=("rib-01", "rib-02"), duration_s=1.0,
                                        limit=max(1, job["tasks"] // 2), tool_life=1), executor=cfg))
    t_build = time.perf_counter()
    built = len(build_dataset(BuildConfig(sessions=out / "sessions", out=out / "dataset"), executor=cfg).built)
    return {"campaign": n / (t_build - t), "features build": built / (time.perf_counter() - t_build)}


def _in_process(job: dict) -> dict:
    """:func:`measure` in a new Python process (the parent holds Ray; a command is a process of its own)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, __file__, "--measure", json.dumps(job)], capture_output=True, text=True,
                       env=env, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"measurement {job} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def task_overhead(root: Path, address: str, tasks: int, repeats: int) -> list[dict]:
    """Section 1: per-task wall time of a twin-session task and a features task, local pool vs Ray."""
    runs = (("local", "local", False), ("ray warm", "ray", True), ("ray cold", "ray", False))
    rows = []
    for kind, label in (("twin", "twin session (1 s)"), ("features", "features (one session)")):
        per = {name: [] for name, _, _ in runs}
        inner = {name: [] for name, _, _ in runs}
        joins = []
        for r in range(repeats):
            for name, executor, warm in runs:  # side by side, alternating
                job = {"section": "overhead", "kind": kind, "executor": executor, "workers": WORKERS,
                       "address": address if executor == "ray" else None, "warm": warm, "tasks": tasks,
                       "out": str(root / f"{kind}-{name.replace(' ', '-')}-{r}"), "sessions": str(root / "twin-local-0")}
                res = _in_process(job)
                per[name].append(res["wall_s"] * WORKERS / res["tasks"])
                inner[name] += res["inner_s"]
                joins += [res["join_s"]] if name == "ray cold" else []
        row = {"task": label, "join": statistics.median(joins)}
        for name, _, _ in runs:
            row[name] = statistics.median(per[name])
            row[f"{name} inner"] = statistics.median(inner[name])
        rows.append(row)
    return rows


def throughput(root: Path, address: str, sessions: int) -> list[dict]:
    """Section 2: sessions per second of a campaign and a features build at 1 and 2 workers."""
    rows = []
    for executor in ("local", "ray"):
        rate = {w: _in_process({"section": "throughput", "executor": executor, "workers": w, "tasks": sessions,
                                "address": address if executor == "ray" else None,
                                "out": str(root / f"throughput-{executor}-{w}")}) for w in (1, WORKERS)}
        for what in ("campaign", "features build"):
            r1, r2 = rate[1][what], rate[WORKERS][what]
            rows.append({"command": what, "executor": executor, "rate_1": r1, "rate_2": r2,
                         "efficiency": r2 / (WORKERS * r1)})
    return rows


def overhead_table(rows: list[dict]) -> str:
    lines = ["| task (2 workers) | local pool [s/task] | Ray warm [s/task] | ray / local | Ray cold [s/task] | "
             "cold / local | inside the task: local, warm [s] |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['task']} | {r['local']:.3f} | {r['ray warm']:.3f} | {r['ray warm'] / r['local']:.2f} | "
              f"{r['ray cold']:.3f} | {r['ray cold'] / r['local']:.2f} | {r['local inner']:.3f}, "
              f"{r['ray warm inner']:.3f} |" for r in rows]
    joins = ", ".join(f"{r['join']:.2f} s" for r in rows)
    return "\n".join(lines) + f"\n\nA command joins the running cluster in {joins} (median; not in the figures)."


def throughput_table(rows: list[dict]) -> str:
    lines = ["| command | executor | 1 worker [sessions/s] | 2 workers [sessions/s] | scaling efficiency |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['command']} | {r['executor']} | {r['rate_1']:.2f} | {r['rate_2']:.2f} | {r['efficiency']:.0%} |"
              for r in rows]
    return "\n".join(lines)


def session_bytes_per_s(root: Path) -> float:
    """Bytes on disk per second of a twin session (the section-1 sessions: 1 s each, all files)."""
    folders = [p.parent for p in root.glob("twin-local-0/*/session.json")]
    total = sum(f.stat().st_size for d in folders for f in d.rglob("*") if f.is_file())
    return total / max(1, len(folders))


def projection(overhead: list[dict], mb_per_twin_s: float, upload_mb_s: float, sessions: int, session_s: float,
               nodes: int, cores: int) -> str:
    """Section 4, on paper: the measured warm Ray per-task costs scaled to ``sessions`` sessions of
    ``session_s`` s on ``nodes`` x ``cores`` workers. A task's cost is taken as proportional to the session's
    length (the twin and the feature extractor work per sample; the fixed part of a 1 s task is counted
    ``session_s`` times, so this errs long), and the cluster's efficiency as 1 (no other work on it)."""
    per = {r["task"]: r["ray warm"] for r in overhead}
    twin_1s, feat_1s = per["twin session (1 s)"], per["features (one session)"]
    workers = nodes * cores
    twin_h = sessions * twin_1s * session_s / workers / 3600
    feat_h = sessions * feat_1s * session_s / workers / 3600
    data_gb = sessions * session_s * mb_per_twin_s / 1e3
    up_h = data_gb * 1e3 / upload_mb_s / nodes / 3600
    lines = [f"{sessions:,} sessions of {session_s:g} s on {nodes} nodes x {cores} cores = {workers} workers:",
             "",
             "| step | arithmetic | hours |", "|---|---|---|",
             f"| campaign | {sessions:,} x {twin_1s:.3f} s/task-s x {session_s:g} s / {workers} | {twin_h:.2f} |",
             f"| features build | {sessions:,} x {feat_1s:.3f} s/task-s x {session_s:g} s / {workers} | {feat_h:.2f} |",
             f"| push ({data_gb:,.0f} GB at {mb_per_twin_s:.2f} MB per twin-second) | {data_gb:,.0f} GB / "
             f"({upload_mb_s:.0f} MB/s x {nodes} nodes) | {up_h:.2f} |",
             f"| total | | {twin_h + feat_h + up_h:.2f} |"]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=8, help="tasks per command of section 1")
    ap.add_argument("--sessions", type=int, default=16, help="sessions per campaign of section 2")
    ap.add_argument("--repeats", type=int, default=3, help="commands per executor and task kind of section 1")
    ap.add_argument("--ray-address", default=None, help="a Ray cluster to join [default: start a local Ray]")
    ap.add_argument("--storage-mb", type=float, default=64, help="bytes moved in section 3 [MB]")
    ap.add_argument("--project-sessions", type=int, default=10000, help="section 4: sessions of the campaign")
    ap.add_argument("--project-session-s", type=float, default=30.0,
                    help="section 4: seconds per session (the random grid's schedules span 30 s)")
    ap.add_argument("--project-nodes", type=int, default=16)
    ap.add_argument("--project-cores", type=int, default=32)
    ap.add_argument("--measure", default=None, help=argparse.SUPPRESS)  # one measurement (a child process)
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(json.loads(args.measure))))
        return
    import ray

    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        t = time.perf_counter()
        with executor_session(ExecutorConfig("ray", WORKERS, args.ray_address)):
            start = time.perf_counter() - t
            address = args.ray_address or ray.get_runtime_context().gcs_address
            overhead = task_overhead(Path(tmp), address, args.tasks, args.repeats)
            rates = throughput(Path(tmp), address, args.sessions)
        per_s = session_bytes_per_s(Path(tmp))
    from storage import markdown, storage_rates

    store = storage_rates(args.storage_mb, 8, 3)
    upload = next(r["mb_s"] for r in store if r["what"].startswith("upload"))
    print(f"{os.cpu_count()} cores, 1-minute load {os.getloadavg()[0]:.1f}; Ray "
          f"{'joined' if args.ray_address else 'started'} in {start:.1f} s (once, not in the figures)\n")
    print("## 1. Per-task overhead\n\n" + overhead_table(overhead) + "\n")
    print("## 2. Throughput\n\n" + throughput_table(rates) + "\n")
    print("## 3. Object storage\n\n" + markdown(store, args.storage_mb, 8)
          + f"\n\nA 1 s twin session takes {per_s / 1e6:.2f} MB on disk (all its files).\n")
    print("## 4. Projection\n\n" + projection(overhead, per_s / 1e6, upload, args.project_sessions,
                                                args.project_session_s, args.project_nodes, args.project_cores))


if __name__ == "__main__":
    main()
