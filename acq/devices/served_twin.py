"""Old import path of :class:`acq.devices.twins.served.ServedTwin` (kept for callers outside acq)."""

from .twins.served import ServedTwin

__all__ = ["ServedTwin"]
