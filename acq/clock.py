"""Session clocks. Every loop and device takes a clock; nothing else reads the time.

A session clock is int64 nanoseconds since the Unix epoch, taken once from the wall clock at start and
advanced by the monotonic clock (wall) or by the loop itself (virtual, for the twin).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """``now_ns()`` and ``sleep_until(t_ns)`` on the session clock."""

    kind: str

    def __init__(self, origin_unix_ns: int | None = None):
        self.origin_unix_ns = time.time_ns() if origin_unix_ns is None else int(origin_unix_ns)
        self.origin_monotonic_ns = time.monotonic_ns()

    @abstractmethod
    def now_ns(self) -> int: ...

    @abstractmethod
    def sleep_until(self, t_ns: int) -> None: ...

    def elapsed_s(self) -> float:
        return (self.now_ns() - self.origin_unix_ns) / 1e9

    def describe(self) -> dict:
        return {"kind": self.kind, "origin_unix_ns": self.origin_unix_ns,
                "origin_monotonic_ns": self.origin_monotonic_ns}


class VirtualClock(Clock):
    """Deterministic time that moves only when the loop sleeps: runs as fast as the CPU allows."""

    kind = "virtual"

    def __init__(self, origin_unix_ns: int | None = None):
        super().__init__(origin_unix_ns)
        self._now = self.origin_unix_ns

    def now_ns(self) -> int:
        return self._now

    def sleep_until(self, t_ns: int) -> None:
        self._now = max(self._now, int(t_ns))


class WallClock(Clock):
    """Real time: the wall-clock origin advanced by the monotonic clock. Sleeps, then spins the last
    ``spin_ns`` so wake-ups land within tens of microseconds."""

    kind = "wall"

    def __init__(self, origin_unix_ns: int | None = None, spin_ns: int = 200_000):
        super().__init__(origin_unix_ns)
        self.spin_ns = int(spin_ns)

    def now_ns(self) -> int:
        return self.origin_unix_ns + (time.monotonic_ns() - self.origin_monotonic_ns)

    def sleep_until(self, t_ns: int) -> None:
        remaining = int(t_ns) - self.now_ns()
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) / 1e9)
        while self.now_ns() < t_ns:
            pass
