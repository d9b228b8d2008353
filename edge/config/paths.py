"""``~`` in an operator's path, as a clear error where it cannot be expanded.

pathlib raises a bare RuntimeError for ``~name`` of a user this machine does not have (a config
written on a laptop, a unit copied between robots); every caller turns this ValueError into its
own start-up error, so the operator gets one line naming the setting, not a traceback.
"""

from __future__ import annotations

import os
from pathlib import Path


def expand_home(path: str | Path, what: str) -> Path:
    """``Path(path).expanduser()``; ValueError naming ``what`` when its ``~user`` is unknown here."""
    try:
        return Path(path).expanduser()
    except RuntimeError:
        text = str(path)
        own = text == "~" or text.startswith(("~/", "~" + os.sep))
        why = "HOME is unset and this user has no home in the password database" if own else "no such user"
        raise ValueError(
            f"{what} {text!r}: no home directory to expand its '~' to ({why} on this machine)"
        ) from None
