"""A frame field that may be computed on first read: colour the simulator casts only when looked at.

A source whose image is costly and seldom read (a ray caster's colour frame, read by the VLM
judge at a decision) hands a zero-argument callable instead of the array; the first read of the
field calls it once and keeps the array, so every reader sees an ordinary ``np.ndarray`` (or None)
and nothing downstream needs to know. ``raw`` forwards the field unevaluated to the next frame
type, so one handle serves them all and the work happens at most once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

Image = np.ndarray | None
ImageSource = np.ndarray | Callable[[], Image] | None


class Deferred:
    """Data descriptor for a dataclass field: holds an array, None, or a callable that produces
    one; reading the field evaluates the callable once and keeps the result. The field defaults to
    None unless ``required`` (the dataclass then finds no default: the class attribute raises).

    Works on frozen dataclasses: ``__init__`` sets fields through ``object.__setattr__``, which
    goes through this descriptor; later assignment is still refused by the dataclass."""

    def __init__(self, required: bool = False):
        self.required = required

    def __set_name__(self, owner: type, name: str) -> None:
        self._slot = f"_deferred_{name}"

    def __get__(self, obj: Any, owner: type | None = None) -> Image:
        if obj is None:  # the dataclass reads the class attribute as the field's default
            if self.required:
                raise AttributeError("no default")
            return None
        value = obj.__dict__.get(self._slot)
        if callable(value):
            value = value()
            obj.__dict__[self._slot] = value
        return value

    def __set__(self, obj: Any, value: ImageSource) -> None:
        obj.__dict__[self._slot] = value

    def peek(self, obj: Any) -> ImageSource:
        return obj.__dict__.get(self._slot)


def raw(obj: Any, name: str) -> ImageSource:
    """The field as stored, a callable not yet evaluated included (to hand on to another frame)."""
    desc = None
    for klass in type(obj).__mro__:
        desc = klass.__dict__.get(name)
        if desc is not None:
            break
    if isinstance(desc, Deferred):
        return desc.peek(obj)
    return getattr(obj, name)


def pending(obj: Any, name: str) -> bool:
    """Whether the field is a callable not yet evaluated (nothing has read it)."""
    return callable(raw(obj, name))
