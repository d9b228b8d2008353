"""Perception: (RGB, depth, goal) -> what the mapping layer consumes. See ``interface.py``.

``build_perception(cfg)`` gives the configured backend (``onnx``: YOLO-World + MobileSAM + CLIP on
onnxruntime; ``none``); ``sim``, the simulated perception, implements it in ``sim_harness``.
"""

from edge.perception.errors import InputError, ModelError, PerceptionError
from edge.perception.factory import NoPerception, build_perception, check_models
from edge.perception.interface import Perception, PerceptionInput, PerceptionOutput

__all__ = [
    "InputError",
    "ModelError",
    "NoPerception",
    "Perception",
    "PerceptionError",
    "PerceptionInput",
    "PerceptionOutput",
    "build_perception",
    "check_models",
]
