"""The twin's closed loop as a Gymnasium environment: one step is one decision period.

Inside runs what ``runtime run`` runs (features, observer, planner, velocity servo, safety supervisor and,
with ``safety_filter=True``, the safety filter); the agent replaces the policy's actor. The observation
is the belief the policy sees (``training.policy.infer.Policy.belief``: dT_hat [C], F_rms [N], S_ent, the
regime probabilities p_1..p_K), or with ``obs_mode="features"`` the observer's input window (H feature rows,
oldest first, left-padded as the observer pads). With ``policy=None`` there is no policy bundle: the belief
has no regimes, o = (dT_hat, F_rms, S_ent), the observation of the offline transitions before a policy's
classifier exists (``training.minari_io``, a Minari dataset's environment). The action is (v_f mm/s, n rpm,
a_p mm) within the rig's limits (``schemas.rig.RIG_LIMITS``); the reward is eq. 9
(``training.policy.reward.reward`` with the policy bundle's settings, or ``reward``) of the action and the
F_rms and dT_hat it led to at the next decision, as the policy's transitions pair them. ``info["cost"]`` is
the step's safety cost (:class:`~runtime.envs.episode.StepCost`).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from schemas.rig import ACTION_RANGES, rig_limits_low_high
from training.dataset import pad_history
from training.policy.reward import reward

from ..belief import Decision
from ..config import TrialConfig
from ..kinematics import IiwaKinematics
from ..safety_filter import FilterConfig
from ..summary import reward_settings
from ..trial import Bundles, load_bundles
from .episode import SOURCE, Episode

OBS_MODES = ("belief", "features")
RESET_OPTIONS = ("specimen", "transect", "twin_profile", "max_duration_s")


class NoPolicy:
    """What an episode needs of a policy bundle where the env has none (``policy=None``): the belief
    without regimes, o = (dT_hat [C], F_rms [N], S_ent), eq. 9's settings, the decision period and the
    action before the first decision (``initial_action``; default the middle of the paper's grid)."""

    n_clusters = 0

    def __init__(self, reward: dict, initial_action: tuple[float, float, float] | None, decision_hz: float) -> None:
        self.config = {**reward_settings(reward), "decision_period_s": 1.0 / float(decision_hz)}
        mid = tuple(0.5 * (ACTION_RANGES[k][0] + ACTION_RANGES[k][1]) for k in ("v_f", "n", "a_p"))
        self.constant_action = tuple(float(x) for x in (initial_action or mid))

    def belief(self, dT_hat: float, f_rms: float, s_ent: float) -> np.ndarray:
        return np.array([dT_hat, f_rms, s_ent], dtype=np.float64)

    def act(self, belief):
        raise RuntimeError("no policy bundle: the agent acts (runtime.envs.MillingEnv(policy=None))")


class MillingEnv(gym.Env):
    """A rib line cut or a skull spiral on the twin, stepped one decision period (0.1 s at 10 Hz) at a time.

    Parameters
    ----------
    specimen : str
        Twin specimen id (``rib-...`` with ``protocol="line"``, ``skull-...`` with ``"spiral"``).
    protocol : str
        ``"line"`` (rib) or ``"spiral"`` (skull).
    observer, policy : path
        The bundles (the policy's classifier makes the belief; its config holds eq. 9's weights). ``policy``
        None: no policy bundle, the observation (``"belief"``) is o = (dT_hat, F_rms, S_ent) without regimes.
    bundles : Bundles, optional
        Already loaded bundles (``runtime.trial.load_bundles``) instead of the two paths.
    twin_profile : str
        ``"realistic"`` or ``"ideal"`` (the twin's nuisances).
    transect : int
        The specimen's transect (another line across the rib, another flap position).
    obs_mode : str
        ``"belief"`` or ``"features"``.
    max_duration_s : float, optional
        Time limit of an episode [s] (None: four times the nominal path time, at least 30 s); reaching it
        truncates the episode (the supervisor retracts on ``timeout``).
    safety_filter : bool
        Pass the agent's action through the runtime's safety filter (default False: the agent's own action
        goes to the robot; the supervisor acts either way).
    out : path, optional
        Where the episodes' session folders go (kept); None: a temporary folder holding only the newest
        episode, removed by ``close()``.
    record : bool, optional
        Record each episode's session (MCAP file and tables, as ``runtime run`` does); False: route the
        devices through the session pipeline without writing (the folder holds the manifest and
        ``acq.log``). None (default): record when ``out`` is given.
    decision_hz : float
        Decision rate [Hz] (the policy bundle's decision period).
    initial_action : (3,), optional
        The action before the first decision (default: the policy bundle's constant action; without a policy
        the middle of the paper's grid, ``schemas.rig.ACTION_RANGES``).
    reward : dict, optional
        Eq. 9's settings (``w_eff``, ``w_safe``, ``f_max_n``, ``dT_max_c``, ``cutter_radius_mm``; missing keys
        take their defaults); None: the policy bundle's (without a policy, the defaults).
    overwrite : bool
        Replace a session folder of the same name under ``out``.
    """

    metadata = {"render_modes": []}

    def __init__(self, specimen: str = "rib-02", protocol: str = "line", observer: str | Path = "models/observer",
                 policy: str | Path | None = "models/policy", bundles: Bundles | None = None,
                 twin_profile: str = "realistic", transect: int = 0, obs_mode: str = "belief",
                 max_duration_s: float | None = None, safety_filter: bool = False, out: str | Path | None = None,
                 decision_hz: float = 10.0, initial_action: tuple[float, float, float] | None = None,
                 overwrite: bool = False, record: bool | None = None, reward: dict | None = None) -> None:
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
        initial_action = None if initial_action is None else tuple(float(x) for x in initial_action)
        self._tmp = None if out is not None else Path(tempfile.mkdtemp(prefix="rlmacro-env-"))
        self.cfg = TrialConfig(policy=None if policy is None else Path(policy), observer=Path(observer),
                               out=Path(out or self._tmp), specimen=specimen, protocol=protocol, trials=1,
                               decision_hz=decision_hz, max_duration_s=max_duration_s, twin_profile=twin_profile,
                               overwrite=overwrite, initial_action=initial_action,
                               filter=FilterConfig(enabled=safety_filter))
        self.transect, self.obs_mode = int(transect), obs_mode
        self.record = out is not None if record is None else bool(record)
        self.bundles = bundles or load_bundles(self.cfg)
        if self.bundles.policy is None:
            self.bundles = replace(self.bundles, policy=NoPolicy(reward or {}, initial_action, decision_hz))
        self._reward_kw = reward_settings(reward if reward is not None else self.bundles.policy.config)
        self._kin = IiwaKinematics()
        low, high = rig_limits_low_high()
        self.action_space = spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)
        self.observation_space = self._observation_space()
        self._episode: Episode | None = None
        self._decision: Decision | None = None  # the decision the agent acts on next
        self._count = 0

    def _observation_space(self) -> spaces.Box:
        if self.obs_mode == "features":
            obs = self.bundles.observer
            shape = (int(obs.history), len(obs.input_columns))
            return spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)
        k = int(self.bundles.policy.n_clusters)
        low = np.array([-np.inf, 0.0, 0.0] + [0.0] * k, np.float32)
        high = np.array([np.inf, np.inf, np.inf] + [1.0] * k, np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    # ---- the Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a new trial: seed ``seed`` for the twin (None: drawn from the env's generator), and for this
        episode the ``options`` ``specimen``, ``transect``, ``twin_profile``, ``max_duration_s``."""
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = sorted(set(opts) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; known: {list(RESET_OPTIONS)}")
        twin_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        transect = int(opts.pop("transect", self.transect))
        cfg = replace(self.cfg, seed=twin_seed, **opts)
        self._end_episode()
        self._count += 1
        name = f"{cfg.specimen}_{cfg.protocol}_{SOURCE}_t{transect}_s{twin_seed}_e{self._count:04d}"
        self._episode = Episode(cfg, self.bundles, self._kin, twin_seed, transect, name, record=self.record)
        self._decision = self._episode.advance()
        if self._decision is None:
            raise RuntimeError(f"episode {name} ended before its first decision ({self._episode.loop.rec.end_reason})")
        self._episode.cost()  # what came before the first decision is not the agent's
        info = {"t_s": self._episode.t_s, "phase": self._episode.loop.phase.value, "seed": twin_seed,
                "transect": transect, "specimen": cfg.specimen, "session": str(self._episode.folder)}
        return self._observe(self._decision), info

    def step(self, action):
        """Send ``action`` (clipped to the action space) and run one decision period."""
        ep = self._episode
        if ep is None or self._decision is None:
            raise ResetNeeded("Cannot call env.step() before calling env.reset() or after the episode ended "
                              "(terminated or truncated): call env.reset()")
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), self.action_space.low, self.action_space.high)
        act = (float(a[0]), float(a[1]), float(a[2]))
        sent, nxt = ep.step(act)
        self._decision = nxt
        state = nxt if nxt is not None else ep.latest()
        r = float(reward(act[0], act[2], state.f_rms, state.dT_hat, **self._reward_kw))
        cost = ep.cost()
        rec = ep.loop.rec
        truncated = nxt is None and not rec.completed and ep.loop.safety.retract_cause == "timeout"
        terminated = nxt is None and not truncated
        info = {"cost": cost.total, "cost_force": cost.force_n, "cost_temperature": cost.temperature_c,
                "cost_dura": cost.dura_mm, "f_rms_max": cost.f_rms_max, "dT_true_max": cost.dT_true_max,
                "dT_hat": state.dT_hat, "f_rms": state.f_rms, "s_ent": state.s_ent, "action": act, "sent": tuple(sent),
                "t_s": ep.t_s, "phase": ep.loop.phase.value}
        if nxt is None:
            info.update(completed=rec.completed, end_reason=rec.end_reason, session=str(ep.folder),
                        session_status=ep.session.outcome.status if ep.session.outcome else None)
        return self._observe(state), r, terminated, truncated, info

    def close(self) -> None:
        """Finish the open episode's session and remove the temporary folder (if the env made one)."""
        self._end_episode()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    # ---- helpers -----------------------------------------------------------------------------
    def _end_episode(self) -> None:
        """Finish the previous episode's session; in the temporary folder, remove it."""
        ep, self._episode, self._decision = self._episode, None, None
        if ep is None:
            return
        ep.abandon()
        if self._tmp is not None:
            shutil.rmtree(ep.folder, ignore_errors=True)

    def _observe(self, d: Decision) -> np.ndarray:
        if self.obs_mode == "features":
            return pad_history(self._episode.loop.decision.history(), self.observation_space.shape[0]).astype(np.float32)
        return np.array([d.dT_hat, d.f_rms, d.s_ent, *d.p], dtype=np.float32)

    @property
    def reward_kwargs(self) -> dict:
        """Eq. 9's settings of the reward (keyword arguments of ``training.policy.reward.reward``)."""
        return dict(self._reward_kw)

    @property
    def episode(self) -> Episode | None:
        """The current episode (its loop, record and session), None before the first reset."""
        return self._episode
