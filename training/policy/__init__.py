"""Classifier-guided dual-head IQL policy (paper sec. IV-B, Algorithm 1)."""

from training.policy.infer import Policy, load_policy

__all__ = ["Policy", "load_policy"]
