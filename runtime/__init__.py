"""Closed-loop runtime (paper sec. IV-C, Algorithm 2): decision loop, re-planning, velocity servo, safety, trials.

Two loops share one session clock (``acq.clock``): the decision loop (streaming features -> observer ->
classifier -> belief -> dual-head policy, default 10 Hz) and the servo loop (Algorithm 2, default 100 Hz).
A safety supervisor sits between them and the devices. Every trial is recorded as a session.

Public API: ``TrialConfig``, ``run(config)`` (trials), ``compare(dir)``; see ``docs/runtime.md``.
"""

from .config import SafetyConfig, ServoConfig, TrialConfig

__all__ = ["SafetyConfig", "ServoConfig", "TrialConfig"]
