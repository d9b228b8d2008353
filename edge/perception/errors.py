"""The two ways perception fails: the models (at start) and the inputs (per call).

Both are ``ValueError``s whose ``str()`` is one line naming the file or field at fault, so the
robot service can print it and exit with a code (``ModelError``) or drop one frame or goal with
a log line (``InputError``) instead of showing a traceback.
"""

from __future__ import annotations


class PerceptionError(ValueError):
    """Base of every perception error; ``str()`` is one line."""


class ModelError(PerceptionError):
    """A model file or the manifest is missing, corrupt, or does not match: fatal at start.

    ``problems`` holds every problem found (one line each); the message is the first of them.
    """

    def __init__(self, problems: list[str] | str):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        if not self.problems:
            raise ValueError("ModelError needs at least one problem")
        more = len(self.problems) - 1
        suffix = (
            f" (and {more} more problem{'s' if more > 1 else ''}: run `edge models check`)" if more else ""
        )
        super().__init__(self.problems[0] + suffix)


class InputError(PerceptionError):
    """A frame, a goal or a vocabulary perception cannot use; names the field and what was expected."""
