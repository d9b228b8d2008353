"""Names the config must get right before anything starts: ROS 2 topic names (the rules of rcl's
``validate_topic_name``, checked here without rclpy so ``edge config check`` and ``edge service
install`` refuse what the node would) and the RealSense depth filters."""

from __future__ import annotations

import re

REALSENSE_FILTERS = ("threshold", "spatial", "temporal", "hole_filling")

_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*|\{[A-Za-z_][A-Za-z0-9_]*\}")


def topic_name_problem(name: str) -> str | None:
    """Why ``name`` is not a valid ROS 2 topic name, or None. Relative names, ``~/private`` names
    and ``{substitutions}`` are valid, as in rcl."""
    if not name:
        return "it is empty"
    body = name
    if body.startswith("~"):
        if body == "~":
            return None
        if body[1] != "/":
            return "'~' must be followed by '/'"
        body = body[2:]
    elif body.startswith("/"):
        body = body[1:]
    if not body or body.endswith("/"):
        return "it must not end with '/'"
    for token in body.split("/"):
        if not token:
            return "it must not contain '//'"
        if _TOKEN.fullmatch(token):
            continue
        bad = next((c for c in token if not (c.isascii() and (c.isalnum() or c in "_{}"))), None)
        if bad is not None:
            return f"character {bad!r} is not allowed (letters, digits, '_', '/', '~', '{{}}')"
        if token[0].isdigit():
            return f"the part {token!r} must not start with a digit"
        return f"the part {token!r} has unbalanced braces"
    return None


def filter_names_problem(spec: str) -> str | None:
    """Why ``realsense.filters`` is not a comma list of known filters, each at most once, or None."""
    names = [n.strip() for n in spec.split(",") if n.strip()]
    for n in names:
        if n not in REALSENSE_FILTERS:
            return f"unknown filter {n!r}; expected some of {', '.join(REALSENSE_FILTERS)}"
    if len(set(names)) != len(names):
        return "a filter is listed twice"
    return None
