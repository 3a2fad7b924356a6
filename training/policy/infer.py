"""Loading a policy bundle: belief construction with the frozen classifier, and actions in physical units."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from training.bundle import module_from_state, read_bundle
from training.lean import LeanDualHeadActor, LeanMLP, check_close
from training.policy.classifier import RegimeClassifier
from training.policy.iql import N_OBS, DualHeadActor

ACTION_LAYOUT = ("v_f", "n", "a_p")
"""The order of an action's components, physical [mm/s, rpm, mm] or normalised; the dataset's column names."""


def to_physical(a_norm: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Normalised actions in [-1, 1] (..., 3) -> [v_f mm/s, n rpm, a_p mm]."""
    return low + (np.asarray(a_norm, dtype=np.float64) + 1.0) * 0.5 * (high - low)


def to_normalised(a: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Physical actions (..., 3) -> [-1, 1], clipped to the configured ranges."""
    return np.clip(2.0 * (np.asarray(a, dtype=np.float64) - low) / (high - low) - 1.0, -1.0, 1.0)


class Policy:
    """Frozen classifier + dual-head actor.

    ``belief(dT_hat, f_rms, s_ent)`` -> raw belief ``[dT_hat C, F_rms N, S_ent, p_1..p_K]``;
    ``act(belief)`` -> (v_f mm/s, n rpm, a_p mm). ``constant_action`` is the temporal mean of the
    policy's actions over the training dataset (the paper's constant baseline).
    """

    def __init__(self, classifier: RegimeClassifier, actor: DualHeadActor, config: dict, normalisation: dict,
                 metrics: dict | None = None):
        self.classifier = classifier.eval()
        self.actor = actor.eval()
        self.config = config
        self.metrics = metrics or {}
        self.n_clusters = int(config["clusters"])
        self.feature_spec_hash = str(config["feature_spec_hash"])
        nm = normalisation
        self._oc_mean, self._oc_std = np.asarray(nm["oc_mean"]), np.asarray(nm["oc_std"])
        self._o_mean, self._o_std = np.asarray(nm["obs_mean"]), np.asarray(nm["obs_std"])
        self.action_low = np.asarray(nm["action_low"], dtype=np.float64)
        self.action_high = np.asarray(nm["action_high"], dtype=np.float64)
        ca = config["constant_action"]
        self.constant_action = (float(ca["v_f"]), float(ca["n"]), float(ca["a_p"]))
        # one belief per decision tick: lean NumPy passes, checked against the networks here
        self._lean_classifier = LeanMLP(self.classifier.net)
        self._lean_actor = LeanDualHeadActor(self.actor)
        probe = np.random.default_rng(0).standard_normal((4, N_OBS + self.n_clusters)).astype(np.float32)
        with torch.inference_mode():
            oc = torch.from_numpy(probe[:, :2])
            check_close("classifier", self._lean_classifier(probe[:, :2]), self.classifier(oc))
            check_close("actor", self._lean_actor(probe), self.actor(torch.from_numpy(probe)))

    def probabilities(self, f_rms, s_ent) -> np.ndarray:
        """Regime probabilities p (..., K) of the frozen classifier for F_rms [N] and S_ent."""
        oc = np.stack(np.broadcast_arrays(np.asarray(f_rms, float), np.asarray(s_ent, float)), -1)
        z = ((oc - self._oc_mean) / self._oc_std).astype(np.float32)
        if oc.ndim == 1:  # one belief (the decision tick): the lean pass
            logits = self._lean_classifier(z).astype(np.float64)
            e = np.exp(logits - logits.max())
            return e / e.sum()
        with torch.inference_mode():
            return self.classifier.probabilities(torch.from_numpy(z.reshape(-1, 2))).numpy().reshape(
                *oc.shape[:-1], self.n_clusters).astype(np.float64)

    def belief(self, dT_hat, f_rms, s_ent) -> np.ndarray:
        """b = [dT_hat, F_rms, S_ent, p] (raw units), shape (3 + K,) or (n, 3 + K) for arrays."""
        o = np.stack(np.broadcast_arrays(np.asarray(dT_hat, float), np.asarray(f_rms, float),
                                         np.asarray(s_ent, float)), -1)
        if not np.isfinite(o).all():
            raise ValueError("dT_hat, f_rms and s_ent must be finite")
        return np.concatenate([o, self.probabilities(o[..., 1], o[..., 2])], -1)

    def _network_z(self, belief: np.ndarray) -> np.ndarray:
        """Network input (n, 3 + K) float32: standardised observations, then p."""
        b = np.asarray(belief, dtype=np.float64)
        if b.shape[-1] != N_OBS + self.n_clusters:
            raise ValueError(f"belief must end in {N_OBS + self.n_clusters} values, got shape {b.shape}")
        z = np.concatenate([(b[..., :N_OBS] - self._o_mean) / self._o_std, b[..., N_OBS:]], -1)
        return z.reshape(-1, z.shape[-1]).astype(np.float32)

    def _network_input(self, belief: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(self._network_z(belief))

    def act_normalised(self, belief: np.ndarray) -> np.ndarray:
        """Actor output in [-1, 1], shape (n, 3)."""
        with torch.inference_mode():
            return self.actor(self._network_input(belief)).double().numpy()

    def act(self, belief):
        """Action for a belief: (v_f, n, a_p) floats for shape (3 + K,); an (n, 3) array for (n, 3 + K)."""
        b = np.asarray(belief, dtype=np.float64)
        if b.ndim == 1:  # one belief (the decision tick): the lean pass
            z = self._network_z(b)
            a = to_physical(self._lean_actor(z).astype(np.float64), self.action_low, self.action_high)
            return tuple(float(x) for x in a[0])
        return to_physical(self.act_normalised(b), self.action_low, self.action_high)

    def depth_per_cluster(self) -> np.ndarray:
        """a_p [mm] the depth head gives each one-hot regime, shape (K,)."""
        with torch.inference_mode():
            d = self.actor.depth(torch.eye(self.n_clusters)).double().numpy()
        return self.action_low[2] + (d + 1.0) * 0.5 * (self.action_high[2] - self.action_low[2])


def load_policy(path: str | Path, expected_spec_hash: str | None = None) -> Policy:
    """Load a policy bundle; refuse one whose FeatureSpec hash differs from ``expected_spec_hash``."""
    bnd = read_bundle(path, "policy", expected_spec_hash)
    k, hidden = int(bnd.config["clusters"]), tuple(bnd.config["hidden"])

    def part(prefix: str) -> dict:
        return {n[len(prefix):]: v for n, v in bnd.state.items() if n.startswith(prefix)}

    clf = module_from_state(lambda: RegimeClassifier(k, int(bnd.config["classifier_hidden"])), part("classifier."))
    actor = module_from_state(lambda: DualHeadActor(k, hidden), part("actor."))
    return Policy(clf, actor, bnd.config, bnd.normalisation, bnd.metrics)
