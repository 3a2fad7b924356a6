"""Process-wide settings, scoped: each context manager restores what it found.

Library code never sets a thread count, a determinism flag, the random seed or an environment variable
for the whole process; a trainer or the runtime wraps its work in these instead, and entry points may set
what they like.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)`` (at least 1), then restore the previous count.

    ``n=None`` runs the block with the process's count as it is (a config that leaves the choice to its
    caller).

    >>> import torch
    >>> before = torch.get_num_threads()
    >>> with torch_threads(1):
    ...     torch.get_num_threads()
    1
    >>> torch.get_num_threads() == before
    True
    """
    import torch

    if n is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextmanager
def deterministic_torch(enabled: bool = True) -> Iterator[None]:
    """Run the block with ``torch.use_deterministic_algorithms(enabled)``, then restore the previous mode.

    >>> import torch
    >>> before = torch.are_deterministic_algorithms_enabled()
    >>> with deterministic_torch():
    ...     torch.are_deterministic_algorithms_enabled()
    True
    >>> torch.are_deterministic_algorithms_enabled() == before
    True
    """
    import torch

    before = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(enabled)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=warn_only)


@contextmanager
def seeded_torch(seed: int) -> Iterator[None]:
    """Run the block with PyTorch's CPU generator seeded with ``seed``, then restore its previous state.

    Inside the block the draws are those after ``torch.manual_seed(seed)``; outside it, the process's
    generator carries on as if the block had drawn nothing.

    >>> import torch
    >>> before = torch.random.get_rng_state()
    >>> with seeded_torch(0):
    ...     a = torch.rand(2)
    >>> with seeded_torch(0):
    ...     torch.equal(torch.rand(2), a)
    True
    >>> torch.equal(torch.random.get_rng_state(), before)
    True
    """
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


@contextmanager
def env_var(name: str, value: str) -> Iterator[None]:
    """Run the block with the environment variable ``name`` set to ``value``, then restore it (or unset it
    again): for a library that reads a setting only from the environment (Minari's dataset root,
    ``MINARI_DATASETS_PATH``). Not for threads that read the variable meanwhile.

    >>> import os
    >>> with env_var("RLMACRO_DOCTEST_VAR", "x"):
    ...     os.environ["RLMACRO_DOCTEST_VAR"]
    'x'
    >>> "RLMACRO_DOCTEST_VAR" in os.environ
    False
    """
    import os

    before = os.environ.get(name)
    os.environ[name] = str(value)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = before
