"""IR frames -> temperature (deg C) -> temperature-rise labels with quality flags. Imports ``schemas`` only."""

from .camera import CameraModel
from .labels import LabelConfig, SessionLabels, estimate_latency, fresh_surface_rise, label_session, labels_at
from .radiometry import celsius_to_raw, raw_to_celsius

__all__ = ["CameraModel", "LabelConfig", "SessionLabels", "celsius_to_raw", "estimate_latency", "fresh_surface_rise",
           "label_session", "labels_at", "raw_to_celsius"]
