"""Episodes of a Gymnasium environment of this package recorded as a Minari dataset (``training.minari_io``'s
layout, without ``row`` infos): what an agent did in the env, with the env's spec, so that
``dataset.recover_environment()`` and the episodes' seeds and options replay it.

Minari's own ``DataCollector`` needs JAX (``minari[create]``), which this project does not install; this
is the same recording for this package's envs: ``infos`` keep the numeric cost entries of each step
(``cost``, ``cost_force``, ``cost_temperature``, ``cost_dura``; ``[0]`` is the reset's, 0), each episode
its ``seed`` and reset ``options``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from training.errors import UsageError

COST_KEYS = ("cost", "cost_force", "cost_temperature", "cost_dura")


def _episode(env, policy: Callable[[np.ndarray], np.ndarray], seed: int, options: dict | None,
             max_steps: int | None):
    """One episode as a ``minari`` episode buffer (its last step truncated where ``max_steps`` cut it)."""
    from minari.data_collector import EpisodeBuffer

    obs, _ = env.reset(seed=int(seed), options=options)
    o, acts, rews, terms, truncs = [obs], [], [], [], []
    infos = {k: [0.0] for k in COST_KEYS}
    while max_steps is None or len(acts) < max_steps:
        a = np.asarray(policy(obs), dtype=env.action_space.dtype).reshape(env.action_space.shape)
        obs, r, te, tr, info = env.step(a)
        o.append(obs)
        acts.append(a)
        rews.append(float(r))
        terms.append(bool(te))
        truncs.append(bool(tr))
        for k in COST_KEYS:
            infos[k].append(float(info.get(k, 0.0)))
        if te or tr:
            break
    if not (terms[-1] or truncs[-1]):
        truncs[-1] = True  # the recording stopped the episode, as a time limit would
    return EpisodeBuffer(seed=int(seed), options=dict(options) if options else None,
                         observations=np.asarray(o, env.observation_space.dtype), actions=np.asarray(acts),
                         rewards=np.asarray(rews), terminations=np.asarray(terms), truncations=np.asarray(truncs),
                         infos={k: np.asarray(v) for k, v in infos.items()})


def record_minari(env, policy: Callable[[np.ndarray], np.ndarray], seeds, dataset_id: str, out: str | Path,
                  options: dict | None = None, max_steps: int | None = None, overwrite: bool = False,
                  author: str | None = None, author_email: str | None = None) -> Path:
    """Run one episode per seed of ``seeds`` on ``env`` (made with ``gymnasium.make`` from paths, so its spec
    can be stored) with ``policy(obs) -> action``, and write them as the Minari dataset ``dataset_id`` in the
    root ``out`` (``training.minari_io.write``); returns the dataset's folder.

    ``options``: the reset options of every episode; ``max_steps``: at most this many steps per episode.
    """
    from training.minari_io import FORMAT, write

    spec = env.spec
    try:
        spec.to_json()
    except (AttributeError, TypeError, ValueError):
        raise UsageError("the env's spec cannot be stored (make it with gymnasium.make and bundle paths, "
                         "not loaded bundles)") from None
    base = env.unwrapped
    buffers = [_episode(env, policy, s, options, max_steps) for s in seeds]
    kw = spec.kwargs
    meta = {"format": FORMAT, "feature_spec_hash": base.bundles.spec.hash(),
            "feature_spec": base.bundles.spec.to_dict(), "source_dataset": None,
            "source_dataset_manifest_sha256": None, "observer": str(kw.get("observer")),
            "observer_sha256": _bundle_sha(kw.get("observer")), "reward": base.reward_kwargs,
            "decision_period_s": 1.0 / float(base.cfg.decision_hz), "obs_mode": base.obs_mode,
            "info_keys": list(COST_KEYS)}
    description = (f"episodes of {spec.id} ({len(buffers)} seeds) recorded with runtime.envs.collect."
                   "record_minari")
    return write(dataset_id, buffers, spec, out, meta, description, author=author, author_email=author_email,
                 overwrite=overwrite, algorithm="runtime.envs.collect.record_minari",
                 space_pair=(env.observation_space, env.action_space))


def _bundle_sha(path) -> str | None:
    from training.bundle import bundle_sha256

    return None if path is None else bundle_sha256(path)
