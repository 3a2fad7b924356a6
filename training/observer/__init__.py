"""CNN-LSTM temperature observer (paper sec. IV-A)."""

from training.observer.infer import Observer, load_observer
from training.observer.model import CausalConvBlock, GatedResidualFusion, ObserverNet

__all__ = ["CausalConvBlock", "GatedResidualFusion", "Observer", "ObserverNet", "load_observer"]
