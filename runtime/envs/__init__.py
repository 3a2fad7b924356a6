"""Gymnasium environments of the twin's closed loop (``docs/runtime.md``, "Gymnasium environments").

Importing this module registers two environments with Gymnasium's registry:

``rlmacro/RibLine-v0``
    a line cut across a rib (default ``rib-02``);
``rlmacro/SkullSpiral-v0``
    a spiral craniotomy on a skull (default ``skull-a``).

so ``gymnasium.make("runtime.envs:rlmacro/RibLine-v0", observer=..., policy=...)`` works in a fresh
interpreter (Gymnasium imports the module named before the colon). The keyword arguments are those of
:class:`~runtime.envs.env.MillingEnv`.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from .collect import record_minari
from .env import MillingEnv, NoPolicy
from .episode import Episode, StepCost

RIB_LINE = "rlmacro/RibLine-v0"
SKULL_SPIRAL = "rlmacro/SkullSpiral-v0"
ENTRY_POINT = "runtime.envs.env:MillingEnv"

_KWARGS = {RIB_LINE: {"specimen": "rib-02", "protocol": "line"},
           SKULL_SPIRAL: {"specimen": "skull-a", "protocol": "spiral"}}

for _id, _kw in _KWARGS.items():
    if _id not in registry:  # registering is the point of the import; once per process
        register(id=_id, entry_point=ENTRY_POINT, kwargs=_kw, disable_env_checker=False)

__all__ = ["ENTRY_POINT", "RIB_LINE", "SKULL_SPIRAL", "Episode", "MillingEnv", "NoPolicy", "StepCost", "record_minari"]
