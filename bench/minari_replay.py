"""How far an exported Minari episode is from its replay in the recovered environment (not a test).

The runtime tests' small chain (``tests/runtime/bundles.py``: three twin line cuts on rib-01, rib-03 and
rib-04, their dataset and observer) is exported with ``features export --format minari``; each episode is
then replayed whole in ``dataset.recover_environment()`` with its seed, options and actions. The episode
was recorded by ``acq record`` (no planner, servo or supervisor) and the replay runs the closed loop, so
the states differ; this prints by how much (docs/interfaces.md, "Minari datasets").

    PYTHONPATH=. python bench/minari_replay.py
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the project, before bench/features.py

from schemas.rig import DT_MAX_C, F_MAX_N  # noqa: E402


def replay(ds, i: int) -> dict:
    ep = ds[i]
    meta = next(iter(ds.storage.get_episode_metadata([i])))
    env = ds.recover_environment()
    try:
        obs, _ = env.reset(seed=int(meta["seed"]),
                           options={k: v.item() if hasattr(v, "item") else v for k, v in meta["options"].items()})
        o_env, r_env, end = [obs], [], None
        for a in ep.actions:
            obs, r, te, tr, info = env.step(a)
            o_env.append(obs)
            r_env.append(r)
            if te or tr:
                end = info.get("end_reason")
                break
    finally:
        env.close()
    n = len(r_env)
    o_env, o_rec = np.array(o_env), np.asarray(ep.observations)[: n + 1]
    r_env, r_rec = np.array(r_env), np.asarray(ep.rewards)[:n]
    safe = ((o_env[1:, 1] <= F_MAX_N) & (o_env[1:, 0] <= DT_MAX_C) & (o_rec[1:, 1] <= F_MAX_N)
            & (o_rec[1:, 0] <= DT_MAX_C))
    dr = np.abs(r_env - r_rec)
    return {"specimen": str(meta["options"]["specimen"]), "steps": n, "recorded": len(ep.rewards), "end": end,
            "df_mean": float(np.abs(o_env[1:, 1] - o_rec[1:, 1]).mean()),
            "df_max": float(np.abs(o_env[1:, 1] - o_rec[1:, 1]).max()),
            "ddt_mean": float(np.abs(o_env[1:, 0] - o_rec[1:, 0]).mean()),
            "dr_safe": float(dr[safe].max()) if safe.any() else 0.0,
            "dr_pen": float(dr[~safe].max()) if (~safe).any() else 0.0}


def main() -> None:
    from tests.runtime.bundles import make_bundles
    from training import minari_io

    with tempfile.TemporaryDirectory() as tmp:
        obs, _, dataset = make_bundles(Path(tmp) / "b")
        root = Path(tmp) / "minari"
        os.environ["MINARI_DATASETS_PATH"] = str(root)
        minari_io.export(dataset, obs, root, dataset_id="rlmacro/ribline/replay-v0")
        import minari

        ds = minari.load_dataset("rlmacro/ribline/replay-v0")
        print("episode | steps (replayed / recorded) | end | mean / max |dF_rms| [N] | mean |ddT_hat| [C] | "
              "max |dr| on unpenalised steps | max |dr| on penalised steps")
        for i in range(ds.total_episodes):
            r = replay(ds, i)
            print(f"{i} {r['specimen']} | {r['steps']} / {r['recorded']} | {r['end']} | {r['df_mean']:.2f} / "
                  f"{r['df_max']:.1f} | {r['ddt_mean']:.3f} | {r['dr_safe']:.2e} | {r['dr_pen']:.1f}", flush=True)


if __name__ == "__main__":
    main()
