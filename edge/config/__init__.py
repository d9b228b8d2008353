"""Typed runtime configuration: defaults in ``schema``, profiles and validation in ``loader``."""

from edge.config.loader import (
    ConfigError,
    apply_overrides,
    load,
    load_file,
    load_profile,
    profile_names,
)
from edge.config.schema import EdgeConfig

__all__ = [
    "ConfigError",
    "EdgeConfig",
    "apply_overrides",
    "load",
    "load_file",
    "load_profile",
    "profile_names",
]
