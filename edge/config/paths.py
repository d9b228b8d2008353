"""``~`` in an operator's path, as a clear error where it cannot be expanded.

pathlib raises a bare RuntimeError for ``~name`` of a user this machine does not have (a config
written on a laptop, a unit copied between robots); every caller turns this ValueError into its
own start-up error, so the operator gets one line naming the setting, not a traceback.
"""

from __future__ import annotations

from pathlib import Path


def expand_home(path: str | Path, what: str) -> Path:
    """``Path(path).expanduser()``; ValueError naming ``what`` when its ``~user`` is unknown here."""
    try:
        return Path(path).expanduser()
    except RuntimeError:
        raise ValueError(
            f"{what} {str(path)!r}: no home directory to expand its '~' to (no such user on this machine)"
        ) from None
