"""The offline transitions of ``train policy`` as Minari datasets (docs/interfaces.md, "Minari datasets").

``features export DATASET --format minari --observer DIR --out ROOT`` (:func:`export`) writes the
transitions that ``train policy DATASET --observer DIR`` trains on (``training.policy.train.
offline_transitions``: the same code, nothing recomputed another way) into the Minari root ``ROOT``, as the
dataset ``rlmacro/ribline/<name>-v0``: ``ROOT/rlmacro/ribline/<name>-v0/data/`` (``metadata.json`` and
``main_data.hdf5``). ``train policy`` reads it back (:func:`policy_source`) and trains the same policy;
:func:`transitions` gives it as plain numpy arrays for other learners (``bench``).

One transition is one decision period (``decision_period_s``, a whole number of 50 ms feature hops), and
every feature window starts one, so the transitions of one recorded episode form ``stride`` interleaved
chains (stride 2 at 0.1 s: windows 0, 2, 4, ... and 1, 3, 5, ...); each chain is one Minari episode, in the
order of its first window. Per episode:

- ``observations`` (T+1, 3) float32: o = [dT_hat C (the observer's), F_rms N, S_ent] (``OBS_LAYOUT``), the
  belief without the regime probabilities (``train policy`` fits the regimes itself);
- ``actions`` (T, 3) float32: [v_f mm/s, n rpm, a_p mm], the action chosen after o_t;
- ``rewards`` (T,) float64: eq. 9 as the trainer computes it (from the float64 values);
- ``terminations`` (T,): True at the step the recorded episode ends with (the trainer takes the value
  after it as 0); ``truncations`` all False;
- ``infos`` (T+1 entries each, ``[0]`` the reset's, ``[t+1]`` step t's, as Minari's collector stores
  them): ``cost`` = ``cost_force`` (largest F_rms of the step over F_max [N]) + ``cost_temperature``
  (largest IR-label rise of the step over dT_max [C]; the recording's measurement of what the environment
  takes from the twin's truth), and ``row``, the features dataset's row of the observation;
- the episode's ``seed`` (the session's twin seed, where ``features build`` recorded it) and ``options``
  (``specimen``, ``transect``: the environment's reset options), and ``session_id``.

The dataset's metadata holds, under ``"rlmacro"``, the FeatureSpec (and its hash), the source features
dataset (path and ``dataset.json`` SHA-256), the observer bundle (path and :func:`training.bundle.
bundle_sha256`), eq. 9's settings and the decision period; its ``env_spec`` is ``rlmacro/RibLine-v0``
(entry point ``runtime.envs.env:MillingEnv``) with ``policy=None``, the observer path as given to
``features export`` and the dataset's reward settings, so ``dataset.recover_environment()`` builds, in a
fresh process, the environment whose observation, action and reward are the dataset's.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas import SOFTWARE_VERSION
from schemas.rig import rig_limits_low_high
from training.errors import DataError, SpecMismatchError, UsageError
from training.scoped import env_var, torch_threads

ENV_ID = "rlmacro/RibLine-v0"
"""The environment of the exported transitions (``runtime.envs.RIB_LINE``): line cuts on ribs."""
ENV_ENTRY_POINT = "runtime.envs.env:MillingEnv"
"""Its entry point (``runtime.envs.ENTRY_POINT``), imported by Gymnasium when the env is made."""
NAMESPACE = "rlmacro/ribline"
META_KEY = "rlmacro"
FORMAT = "rl-macro-minari/1"
DATA_FORMAT = "hdf5"
INFO_KEYS = ("cost", "cost_force", "cost_temperature", "row")
ROOT_VARIABLE = "MINARI_DATASETS_PATH"


def default_id(dataset: str | Path) -> str:
    """``rlmacro/ribline/<name>-v0`` with ``<name>`` the features dataset's folder name (characters
    Minari does not allow in a name become ``_``).

    >>> default_id("data/datasets/ribs")
    'rlmacro/ribline/ribs-v0'
    """
    name = re.sub(r"[^\w-]", "_", Path(dataset).resolve().name) or "dataset"
    return f"{NAMESPACE}/{name}-v0"


_ID = re.compile(r"(?:[\w-]+/)*[\w-]+-v\d+")
"""Minari's dataset ids as its documentation gives them: ``(namespace/)name-v<version>``, the namespace
itself possibly nested (``rlmacro/ribline``)."""


def check_id(dataset_id: str) -> str:
    """``dataset_id`` if it follows Minari's ``(namespace/)name-v<version>``; else ``UsageError``.

    >>> check_id("rlmacro/ribline/ribs-v0")
    'rlmacro/ribline/ribs-v0'
    >>> check_id("ribs")
    Traceback (most recent call last):
    ...
    training.errors.UsageError: dataset id 'ribs' is not a Minari id (namespace/name-v<version>, e.g. rlmacro/ribline/ribs-v0)
    """
    if not isinstance(dataset_id, str) or not _ID.fullmatch(dataset_id):
        raise UsageError(f"dataset id {dataset_id!r} is not a Minari id (namespace/name-v<version>, "
                         "e.g. rlmacro/ribline/ribs-v0)")
    return dataset_id


# ---- the dataset's environment ---------------------------------------------------------------------
def spaces():
    """The observation and action spaces of the exported transitions, those of ``MillingEnv(policy=None)``:
    o in ``Box([-inf, 0, 0], inf)`` and the action in the rig's limits (``schemas.rig.RIG_LIMITS``), float32."""
    from gymnasium import spaces as sp

    low, high = rig_limits_low_high()
    obs = sp.Box(np.array([-np.inf, 0.0, 0.0], np.float32), np.full(3, np.inf, np.float32), dtype=np.float32)
    return obs, sp.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


def env_spec(observer: str | Path, specimen: str, reward: dict, decision_period_s: float,
             initial_action) -> object:
    """``rlmacro/RibLine-v0`` without a policy bundle: the observer at ``observer`` (the path as given),
    eq. 9's ``reward`` settings, the decision rate and the action before the first decision."""
    from gymnasium.envs.registration import EnvSpec

    kwargs = {"specimen": specimen, "protocol": "line", "observer": str(observer), "policy": None,
              "obs_mode": "belief", "decision_hz": 1.0 / float(decision_period_s), "reward": dict(reward),
              "initial_action": [float(x) for x in initial_action]}
    return EnvSpec(id=ENV_ID, entry_point=ENV_ENTRY_POINT, kwargs=kwargs, disable_env_checker=False)


def _as_env(spec, observation_space, action_space):
    """What Minari reads of an environment to write a dataset (its ``spec`` and two spaces), without building
    it: building ``MillingEnv`` loads the bundles and a twin, and ``runtime`` sits above ``training``."""
    import gymnasium as gym

    class SpecOnly(gym.Env):
        def __init__(self) -> None:
            self.spec, self.observation_space, self.action_space = spec, observation_space, action_space

    return SpecOnly()


# ---- export -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExportResult:
    """What :func:`export` wrote: the dataset id, its folder, episodes and steps."""

    dataset_id: str
    path: Path
    episodes: int
    steps: int


def export(dataset: str | Path, observer: str | Path, out: str | Path, dataset_id: str | None = None,
           w_safe: float = 1.0, decision_period_s: float = 0.1, author: str | None = None,
           author_email: str | None = None, overwrite: bool = False, threads: int | None = None) -> ExportResult:
    """Write the offline transitions of ``train policy dataset --observer observer`` (with ``w_safe`` and
    ``decision_period_s``, the same options of ``train policy``) as a Minari dataset into the root ``out``.

    Raises
    ------
    UsageError
        The observer was trained for another FeatureSpec than the dataset's; a malformed id; the dataset
        already exists under ``out`` (without ``overwrite``); bad reward settings.
    DataError
        The features dataset or the observer bundle is unusable.
    """
    from training.bundle import bundle_sha256
    from training.dataset import load_dataset
    from training.observer.infer import load_observer
    from training.policy.train import PolicyConfig, offline_transitions, reward_kwargs

    dataset_id = check_id(dataset_id or default_id(dataset))
    target = Path(out) / dataset_id
    if target.exists() and not overwrite:
        raise UsageError(f"{target} already exists; pass --overwrite to replace it")
    ds = load_dataset(dataset)
    try:
        obs = load_observer(observer, expected_spec_hash=ds.feature_spec_hash)
    except SpecMismatchError:
        got = _bundle_spec_hash(observer)
        raise UsageError(f"the observer {observer} was trained for FeatureSpec {got}, but the dataset {dataset} "
                         f"has {ds.feature_spec_hash}; export with the observer trained on it") from None
    cfg = PolicyConfig(dataset=str(dataset), observer=str(observer), out=str(out), w_safe=w_safe,
                       decision_period_s=decision_period_s)
    with torch_threads(threads):
        data = offline_transitions(ds, obs, cfg)
    buffers, sessions = episodes(ds, data, cfg)
    meta = {"format": FORMAT, "software_version": SOFTWARE_VERSION, "feature_spec_hash": ds.feature_spec_hash,
            "feature_spec": ds.manifest.get("feature_spec"), "source_dataset": str(dataset),
            "source_dataset_manifest_sha256": ds.manifest_sha256, "observer": str(observer),
            "observer_sha256": bundle_sha256(observer),
            "observer_dataset_manifest_sha256": obs.config.get("dataset_manifest_sha256"),
            "reward": reward_kwargs(cfg), "decision_period_s": float(decision_period_s),
            "obs_layout": ["dT_hat", "f_rms", "s_ent"], "action_layout": ["v_f", "n", "a_p"],
            "info_keys": list(INFO_KEYS)}
    spec = env_spec(observer, ds.specimens[0], reward_kwargs(cfg), decision_period_s, data.actions.mean(0))
    description = (f"RL-MACRO offline transitions of the features dataset {Path(dataset).name} "
                   f"({len(ds.sessions)} twin sessions on {', '.join(ds.specimens)}), observer {observer}")
    path = write(dataset_id, buffers, spec, out, meta, description=description, author=author,
                 author_email=author_email, overwrite=overwrite, episode_metadata=sessions)
    return ExportResult(dataset_id, path, len(buffers), int(sum(len(b.rewards) for b in buffers)))


def _bundle_spec_hash(path: str | Path) -> str:
    import json

    try:
        return str(json.loads((Path(path) / "config.json").read_text()).get("feature_spec_hash"))
    except (OSError, ValueError):
        return "?"


def chains(nxt: np.ndarray, done: np.ndarray) -> list[np.ndarray]:
    """Transitions linked into episodes (``i -> nxt[i]`` while ``i`` is not done), by their first one; every
    transition lies in exactly one (the trainer's ``transitions`` steps ``stride`` rows on, never back).

    >>> [c.tolist() for c in chains(np.array([2, 3, 3, 3]), np.array([0, 0, 1, 1]))]
    [[0, 2], [1, 3]]
    """
    nxt, done = np.asarray(nxt), np.asarray(done) > 0
    n = len(nxt)
    linked = np.zeros(n, dtype=bool)
    linked[nxt[~done]] = True
    out = []
    for head in np.flatnonzero(~linked):
        idx = [int(head)]
        while not done[idx[-1]] and len(idx) <= n:
            idx.append(int(nxt[idx[-1]]))
        out.append(np.array(idx))
    if sum(len(c) for c in out) != n:
        raise DataError("the transitions do not form chains (a transition is reached twice or never)")
    return out


def step_costs(frame, nxt: np.ndarray, stride: int, f_max_n: float, dT_max_c: float) -> tuple[np.ndarray, np.ndarray]:
    """Per transition i: largest F_rms over ``f_max_n`` [N] and largest IR label (``label_ok``) over
    ``dT_max_c`` [C] among the windows that arrived during the step (rows i+1 .. nxt[i]; nxt[i] itself at a
    self-loop), 0 when safe (the environment's ``cost_force`` and ``cost_temperature``)."""
    f = frame.get_column("f_rms").to_numpy().astype(np.float64)
    lab = frame.get_column("dT_label").to_numpy().astype(np.float64)
    lab = np.where(frame.get_column("label_ok").to_numpy().astype(bool) & np.isfinite(lab), lab, -np.inf)
    i = np.arange(len(nxt))
    rows = [np.where(nxt > i, np.minimum(i + k, nxt), nxt) for k in range(1, stride + 1)]
    f_top = np.max([f[r] for r in rows], axis=0)
    t_top = np.max([lab[r] for r in rows], axis=0)
    return np.maximum(f_top - f_max_n, 0.0), np.maximum(t_top - dT_max_c, 0.0)


def episodes(ds, data, config) -> tuple[list, list[dict]]:
    """Minari episode buffers of a features dataset's transitions (:func:`offline_transitions`), and each
    one's extra metadata (``session_id``)."""
    from minari.data_collector import EpisodeBuffer

    from training.policy.train import decision_stride

    if not np.array_equal(data.start, np.arange(len(data))):
        raise ValueError("a features dataset's transitions start at every row")
    stride = decision_stride(config.decision_period_s, ds.hop_s)
    c_f, c_t = step_costs(ds.frame, data.nxt, stride, config.f_max_n, config.dT_max_c)
    sid = ds.frame.get_column("session_id").to_numpy()
    spec = ds.frame.get_column("specimen").to_numpy()
    inputs = {v.get("session_id", k): v for k, v in (ds.manifest.get("inputs") or {}).items()}
    buffers, extra = [], []
    for c in chains(data.nxt, data.done):
        rows = np.append(c, data.nxt[c[-1]])
        info = {"cost": np.append(0.0, c_f[c] + c_t[c]), "cost_force": np.append(0.0, c_f[c]),
                "cost_temperature": np.append(0.0, c_t[c]), "row": rows.astype(np.int64)}
        rec = inputs.get(str(sid[c[0]]), {})
        options = {"specimen": str(spec[c[0]])}
        if rec.get("transect") is not None:
            options["transect"] = int(rec["transect"])
        buffers.append(EpisodeBuffer(
            seed=None if rec.get("seed") is None else int(rec["seed"]), options=options,
            observations=data.states[rows].astype(np.float32), actions=data.actions[c].astype(np.float32),
            rewards=data.rewards[c].astype(np.float64), terminations=data.done[c] > 0,
            truncations=np.zeros(len(c), dtype=bool), infos=info))
        extra.append({"session_id": str(sid[c[0]])})
    return buffers, extra


def write(dataset_id: str, buffers: list, spec, out: str | Path, meta: dict, description: str,
          author: str | None = None, author_email: str | None = None, overwrite: bool = False,
          episode_metadata: list[dict] | None = None, algorithm: str | None = None,
          space_pair: tuple | None = None) -> Path:
    """Write ``buffers`` (``minari.EpisodeBuffer``) as the Minari dataset ``dataset_id`` in the root ``out``
    with the environment ``spec``, the spaces ``space_pair`` (observation, action; default :func:`spaces`)
    and ``meta`` under ``"rlmacro"``; returns its folder ``out/dataset_id``.

    The dataset is made in a temporary root beside it (``MINARI_DATASETS_PATH`` pointing there for the
    call, then restored) and moved into place complete; an existing one is only replaced with ``overwrite``.
    """
    from minari import create_dataset_from_buffers

    check_id(dataset_id)
    out = Path(out)
    obs_space, act_space = space_pair or spaces()
    target = out / dataset_id
    if target.exists() and not overwrite:
        raise UsageError(f"{target} already exists; pass --overwrite to replace it")
    _check_in_space(buffers, obs_space, act_space)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".minari-", dir=out))
    try:
        env = _as_env(spec, obs_space, act_space)
        with env_var(ROOT_VARIABLE, str(tmp)), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Minari's notes on fields left out (code_permalink ...)
            made = create_dataset_from_buffers(
                dataset_id, buffers, env=env, eval_env=env, algorithm_name=algorithm or "recorded twin sessions "
                "(acq record, acq campaign) -> features build -> training.policy.train.offline_transitions",
                author=author, author_email=author_email, description=description, data_format=DATA_FORMAT)
            made.storage.update_metadata({META_KEY: meta})
            if episode_metadata:
                made.storage.update_episode_metadata(episode_metadata, range(len(episode_metadata)))
        _move_into(tmp, out, dataset_id)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _check_in_space(buffers: list, obs_space, act_space) -> None:
    for b in buffers:
        if not (np.all(np.asarray(b.actions) >= act_space.low) and np.all(np.asarray(b.actions) <= act_space.high)):
            raise DataError("an action lies outside the rig's limits (schemas.rig.RIG_LIMITS)")
        o = np.asarray(b.observations)
        if not (np.all(np.isfinite(o)) and np.all(o >= obs_space.low)):
            raise DataError("an observation is not finite, or has a negative F_rms or S_ent")


def _move_into(tmp: Path, out: Path, dataset_id: str) -> None:
    """``tmp/dataset_id`` -> ``out/dataset_id`` (replacing an old one only once the new one is there) and the
    namespace metadata files Minari wrote that ``out`` lacks."""
    for f in sorted(tmp.rglob("namespace_metadata.json")):
        dest = out / f.relative_to(tmp)
        if not dest.exists():
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dest)
    target = out / dataset_id
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists():
        trash = Path(tempfile.mkdtemp(prefix=".minari-old-", dir=out))
        target.rename(trash / "old")
        (tmp / dataset_id).rename(target)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        (tmp / dataset_id).rename(target)


# ---- reading ----------------------------------------------------------------------------------------
def local_root() -> Path:
    """The local Minari root, as Minari finds it: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``."""
    return Path(os.environ.get(ROOT_VARIABLE) or Path.home() / ".minari" / "datasets")


def data_dir(path_or_id: str | Path) -> Path | None:
    """The ``data`` folder of a Minari dataset: ``path_or_id`` itself or its ``data/`` when one holds
    Minari's ``metadata.json``, else the dataset of that id in the local Minari root (``MINARI_DATASETS_PATH``
    or ``~/.minari/datasets``); None when neither is one."""
    p = Path(path_or_id)
    for d in (p / "data", p):
        if (d / "metadata.json").is_file():
            return d
    if p.exists() or not isinstance(path_or_id, str):
        return None
    try:
        check_id(path_or_id)
    except UsageError:
        return None
    d = local_root() / path_or_id / "data"
    return d if (d / "metadata.json").is_file() else None


def is_minari(path_or_id: str | Path) -> bool:
    """Whether ``path_or_id`` names a Minari dataset (and not a features dataset)."""
    return not (Path(path_or_id) / "dataset.json").is_file() and data_dir(path_or_id) is not None


def open_dataset(path_or_id: str | Path):
    """The ``minari.MinariDataset`` at a path (its folder or its ``data/``) or of an id in the local root."""
    from minari import MinariDataset

    d = data_dir(path_or_id)
    if d is None:
        raise DataError(f"{path_or_id} is not a Minari dataset (no metadata.json in it or in its data/, and no "
                        f"such id under ${ROOT_VARIABLE} or ~/.minari/datasets)")
    try:
        return MinariDataset(d)
    except (ValueError, KeyError, OSError, AssertionError) as exc:
        raise DataError(f"cannot open the Minari dataset {path_or_id}: {exc}") from None


def metadata(dataset) -> dict:
    """The dataset's ``"rlmacro"`` metadata (FeatureSpec, source dataset, observer, reward settings)."""
    meta = dataset.storage.metadata.get(META_KEY)
    if not isinstance(meta, dict) or "feature_spec_hash" not in meta:
        raise DataError(f"the Minari dataset {dataset.id} was not written by RL-MACRO (no {META_KEY!r} metadata "
                        "with its FeatureSpec hash)")
    return meta


def dataset_sha256(dataset) -> str:
    """SHA-256 over the files of the dataset's ``data`` folder (relative names and bytes, sorted)."""
    root = Path(dataset.spec.data_path)
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        data = f.read_bytes()
        h.update(f"{f.relative_to(root).as_posix()}:{len(data)}:".encode())
        h.update(data)
    return h.hexdigest()


@dataclass(frozen=True)
class Transitions:
    """A Minari dataset's transitions as numpy arrays, episode after episode (:func:`transitions`).

    ``obs``, ``next_obs`` (N, 3) float32 [dT_hat C, F_rms N, S_ent]; ``actions`` (N, 3) float32
    [v_f mm/s, n rpm, a_p mm]; ``rewards`` (N,) eq. 9; ``terminals``, ``truncations`` (N,) bool; ``costs``
    (N,) the step's ``info["cost"]`` (0 where the dataset has none); ``episode`` (N,) the Minari episode id;
    ``row``, ``next_row`` (N,) the features dataset's rows of ``obs`` and ``next_obs`` (-1 where the dataset
    has none)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminals: np.ndarray
    truncations: np.ndarray
    costs: np.ndarray
    episode: np.ndarray
    row: np.ndarray
    next_row: np.ndarray

    def __len__(self) -> int:
        return len(self.rewards)


def transitions(dataset) -> Transitions:
    """Every transition of ``dataset`` (a ``minari.MinariDataset``, or a path or id for
    :func:`open_dataset`) as numpy arrays: what an offline learner needs (``bench/offline_rl.py``)."""
    ds = open_dataset(dataset) if isinstance(dataset, (str, Path)) else dataset
    parts = {k: [] for k in Transitions.__dataclass_fields__}
    for ep in ds.iterate_episodes():
        obs, n = np.asarray(ep.observations, np.float32), len(ep.rewards)
        infos = ep.infos or {}
        parts["obs"].append(obs[:-1])
        parts["next_obs"].append(obs[1:])
        parts["actions"].append(np.asarray(ep.actions, np.float32))
        parts["rewards"].append(np.asarray(ep.rewards, np.float64))
        parts["terminals"].append(np.asarray(ep.terminations, bool))
        parts["truncations"].append(np.asarray(ep.truncations, bool))
        cost = infos.get("cost")
        parts["costs"].append(np.zeros(n) if cost is None else np.asarray(cost, np.float64)[1:n + 1])
        parts["episode"].append(np.full(n, ep.id, np.int64))
        row = np.full(n + 1, -1, np.int64) if infos.get("row") is None else np.asarray(infos["row"], np.int64)
        parts["row"].append(row[:n])
        parts["next_row"].append(row[1:n + 1])
    if not parts["obs"]:
        raise DataError(f"the Minari dataset {ds.id} holds no episodes")
    return Transitions(**{k: np.concatenate(v) for k, v in parts.items()})


def offline(dataset):
    """``training.policy.train.OfflineTransitions`` of a Minari dataset: the states, each transition's state
    and next state, action, reward, done (``terminations``). With ``row`` infos (an exported dataset) the
    states are the features dataset's rows and the transitions come in its row order, as ``train policy``
    orders them from the features dataset; otherwise episode after episode."""
    from training.policy.train import OfflineTransitions

    t = transitions(dataset)
    both = np.concatenate([t.obs, t.next_obs]).astype(np.float64)
    if np.all(t.row >= 0) and np.all(t.next_row >= 0):
        uniq, inv = np.unique(np.concatenate([t.row, t.next_row]), return_inverse=True)
        states = np.zeros((len(uniq), 3))
        states[inv] = both
        if not np.array_equal(states[inv], both):
            raise DataError("two observations of one row of the features dataset differ")
        start, nxt, order = inv[: len(t)], inv[len(t):], np.argsort(t.row, kind="stable")
    else:
        states, n = both, len(t)
        start, nxt, order = np.arange(n), np.arange(n, 2 * n), np.arange(n)
    return OfflineTransitions(states, start[order], nxt[order], t.actions[order].astype(np.float64),
                              t.rewards[order], t.terminals[order].astype(np.float32))


def policy_source(config) -> tuple[object, Callable]:
    """``train policy`` on a Minari dataset: its :class:`~training.policy.train.OfflineSource` (FeatureSpec,
    provenance, the observer whose dT_hat it holds) and its transitions. The dataset's rewards are
    ``config``'s only if made with the same eq. 9 settings and decision period; else ``UsageError``."""
    from training.policy.train import OfflineSource, reward_kwargs

    ds = open_dataset(config.dataset)
    meta = metadata(ds)
    want = {**reward_kwargs(config), "decision_period_s": float(config.decision_period_s)}
    got = {**(meta.get("reward") or {}), "decision_period_s": meta.get("decision_period_s")}
    for key, value in want.items():
        if got.get(key) is None or float(got[key]) != value:
            raise UsageError(f"{config.dataset} holds transitions made with {key} {got.get(key)}, not {value:g}: "
                             "train with the dataset's settings, or export it again with yours")
    if ds.observation_space.shape != (3,) or ds.action_space.shape != (3,):
        raise DataError(f"{config.dataset}: observations {ds.observation_space.shape} and actions "
                        f"{ds.action_space.shape}, not (3,) and (3,)")
    source = OfflineSource(str(meta["feature_spec_hash"]), meta.get("feature_spec"),
                           {"dataset_format": "minari", "minari_dataset_id": ds.id,
                            "minari_dataset_sha256": dataset_sha256(ds),
                            "dataset_manifest_sha256": meta.get("source_dataset_manifest_sha256")},
                           meta.get("observer_sha256"))
    return source, lambda observer: offline(ds)
