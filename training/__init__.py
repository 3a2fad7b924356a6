"""Training: the CNN-LSTM temperature observer and the classifier-guided dual-head IQL policy.

Public API: ``load_observer(path, expected_spec_hash=None)`` -> ``Observer`` with ``predict(df)`` and
``predict_latest(history)``; ``load_policy(path, expected_spec_hash=None)`` -> ``Policy`` with
``belief(dT_hat, f_rms, s_ent)``, ``act(belief)`` and ``constant_action``.
"""

from training.errors import DataError, SpecMismatchError, TrainingError, UsageError
from training.observer.infer import Observer, load_observer
from training.policy.infer import Policy, load_policy

__all__ = [
           "DataError",
           "Observer",
           "Policy",
           "SpecMismatchError",
           "TrainingError",
           "UsageError",
           "load_observer",
           "load_policy",
]
