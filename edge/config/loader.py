"""Build an EdgeConfig from the defaults, a named profile and/or a YAML file, and validate it.

Every mistake raises ConfigError with one line naming the key, the bad value and what is
allowed, so a robot service fails at start instead of misbehaving later.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from edge.config.names import filter_names_problem, topic_name_problem
from edge.config.schema import VLM_REQUIRED_STAGES, VLM_STAGES, EdgeConfig

PROFILE_DIR = Path(__file__).parent / "profiles"
# Keys whose null means "no limit": YAML's .inf says the same and is read as null.
NO_LIMIT_KEYS = frozenset({"nav.max_wall_s"})


class ConfigError(ValueError):
    """A configuration mistake; ``str()`` is the one line to show the user."""


def profile_names() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def _where(source: str | None) -> str:
    return f" (in {source})" if source else ""


def _section_types() -> dict[str, type]:
    hints = typing.get_type_hints(EdgeConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(EdgeConfig)}


def _all_keys() -> list[str]:
    keys = []
    for name, cls in _section_types().items():
        keys.append(name)
        keys.extend(f"{name}.{f.name}" for f in dataclasses.fields(cls))
    return keys


def _suggest(key: str) -> str:
    close = difflib.get_close_matches(key, _all_keys(), n=1, cutoff=0.6)
    if not close:
        tail = key.rsplit(".", 1)[-1]
        close = [k for k in _all_keys() if k.rsplit(".", 1)[-1] == tail][:1]
    return f"; did you mean '{close[0]}'?" if close else ""


# Keys that were removed or renamed, and what replaces each: a profile or field file written for an
# older version fails with this sentence instead of a bare "unknown key".
RENAMED_KEYS = {
    "map.size_cells": (
        "the map grows with the explored area and has no fixed window; set map.max_extent_m"
        " (the hard limit, metres) and map.tile_cells (the allocation unit) instead"
    ),
    "map.origin_xy": (
        "cells are indexed from the map-frame origin, which never moves; the hard limit"
        " map.max_extent_m is a square centred on it"
    ),
    # Appendix rows of models this runtime does not run (issue 25): nothing read them.
    "perception.sam3_min_confidence": (
        "no SAM3 runs here; the simulated SAM3 (sam3_like) keeps its threshold in its preset"
        " (--perception-param detector.score_threshold=0.30)"
    ),
    "perception.gdino_box_threshold": "no GroundingDINO runs here (the onboard detector is YOLO-World)",
    "perception.gdino_text_threshold": "no GroundingDINO runs here (the onboard detector is YOLO-World)",
    "perception.yolo_coco_confidence": (
        "the onboard YOLO-World has one threshold, perception.yolo_confidence; the simulated one"
        " (yolo_world_like) keeps its own in its preset (--perception-param detector.score_threshold)"
    ),
    "perception.yolo_text_confidence": (
        "the onboard YOLO-World has one threshold, perception.yolo_confidence; the simulated one"
        " (yolo_world_like) keeps its own in its preset (--perception-param detector.score_threshold)"
    ),
    "vlm.blip2_itm_threshold": (
        "no BLIP2 fallback runs here; image and description goals use perception.match_threshold"
    ),
}

# Values that were renamed: (key, old value) -> the new value.
RENAMED_VALUES = {("perception.backend", "oracle"): "sim"}
# Removed keys that nothing ever read: a recording's config made before their removal replays the same
# without them, so ``load_recorded`` drops them (a file someone writes still fails on them).
UNREAD_REMOVED_KEYS = frozenset(
    {
        "perception.sam3_min_confidence",
        "perception.gdino_box_threshold",
        "perception.gdino_text_threshold",
        "perception.yolo_coco_confidence",
        "perception.yolo_text_confidence",
        "vlm.blip2_itm_threshold",
    }
)


def renamed_key_error(key: str, source: str | None = None) -> ConfigError | None:
    """The error for a removed key (``section.name``), or None if ``key`` was never removed."""
    why = RENAMED_KEYS.get(key)
    if why is None:
        return None
    return ConfigError(f"config error: {key}{_where(source)} was removed: {why}")


def renamed_value_error(key: str, value: Any, source: str | None = None) -> ConfigError | None:
    """The error for a renamed value of ``key``, or None if ``value`` was never renamed.

    An error, not an alias: ``oracle`` read as the ground-truth oracle, which in this harness is the
    ``ideal`` preset; the backend has always meant the simulated perception, so the old word is refused
    with its new name rather than kept alive with a warning a service log may hide.
    """
    new = RENAMED_VALUES.get((key, value)) if isinstance(value, str) else None
    if new is None:
        return None
    return ConfigError(f"config error: {key} = {value!r}{_where(source)} was renamed: write {new!r}")


def _describe_allowed(meta: Mapping[str, Any], kind: str) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if kind == "pair":
        bounds = "" if lo is None or hi is None else f", each finite and in [{lo:g}, {hi:g}]"
        return f"a list of {meta.get('length') or 2} numbers{bounds}"
    article = "an" if kind[0] in "aeiou" else "a"
    if lo is None and hi is None:
        return f"{article} {kind}"
    if hi is None:
        return f"{article} {kind} {'>' if meta.get('lo_open') else '>='} {lo:g}"
    if lo is None:
        return f"{article} {kind} <= {hi:g}"
    left = "(" if meta.get("lo_open") else "["
    return f"{article} {kind} in {left}{lo:g}, {hi:g}]"


def _coerce(key: str, value: Any, hint: Any, meta: Mapping[str, Any], source: str | None) -> Any:
    """Check one value against its annotation and bounds; return it in canonical form."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    optional = (origin is typing.Union or origin is types.UnionType) and type(None) in args
    if optional:
        if value is None:
            return None
        hint = next(a for a in args if a is not type(None))
        origin = typing.get_origin(hint)

    def fail(kind: str) -> ConfigError:
        allowed = _describe_allowed(meta, kind)
        if key in NO_LIMIT_KEYS:
            allowed += ", or .inf or null for no limit"
        elif optional:
            allowed += " or null"
        return ConfigError(f"config error: {key} = {value!r}{_where(source)}: expected {allowed}")

    if hint is bool:
        if not isinstance(value, bool):
            raise fail("boolean (true/false)")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise fail("string")
        if meta.get("choices") and value not in meta["choices"]:
            raise fail("string")
        return value
    if origin is tuple:
        n = meta.get("length") or len(args)
        if not isinstance(value, (list, tuple)) or len(value) != n or not all(_is_number(v) for v in value):
            raise fail("pair")
        lo, hi = meta.get("lo"), meta.get("hi")
        if not all(math.isfinite(v) for v in value) or (
            lo is not None and hi is not None and not all(lo <= v <= hi for v in value)
        ):
            raise fail("pair")
        return tuple(float(v) for v in value)
    if hint in (int, float):
        kind = "integer" if hint is int else "number"
        if isinstance(value, str) and _EXPONENT.fullmatch(value.strip()):
            value = float(value)  # YAML 1.1 reads 1e9 (no '.') as a string; it is the number 1e9
        if _is_number(value) and not math.isfinite(value):
            if key in NO_LIMIT_KEYS and value > 0:
                return None  # .inf: no limit
            raise fail(f"finite {kind}")
        if not _is_number(value) or (hint is int and float(value) != int(value)):
            raise fail(kind)
        num = int(value) if hint is int else float(value)
        lo, hi = meta.get("lo"), meta.get("hi")
        too_low = lo is not None and (num <= lo if meta.get("lo_open") else num < lo)
        if too_low or (hi is not None and num > hi):
            raise fail(kind)
        return num
    raise TypeError(f"unsupported config annotation {hint!r} for {key}")  # programming error


_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def apply_overrides(base: EdgeConfig, overrides: Mapping[str, Any], source: str | None = None) -> EdgeConfig:
    """Return ``base`` with a nested mapping of overrides applied, each value validated."""
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"config error: top level{_where(source)}: expected a mapping of sections")
    sections = _section_types()
    new_sections = {}
    for sec_name, sec_values in overrides.items():
        if sec_name not in sections:
            raise ConfigError(
                f"config error: unknown section '{sec_name}'{_where(source)}{_suggest(str(sec_name))}"
            )
        if not isinstance(sec_values, Mapping):
            raise ConfigError(
                f"config error: {sec_name} = {sec_values!r}{_where(source)}: expected a mapping of keys"
            )
        sec_cls = sections[sec_name]
        hints = typing.get_type_hints(sec_cls)
        fields = {f.name: f for f in dataclasses.fields(sec_cls)}
        changes = {}
        for key, value in sec_values.items():
            full = f"{sec_name}.{key}"
            if key not in fields:
                removed = renamed_key_error(full, source)
                if removed is not None:
                    raise removed
                raise ConfigError(f"config error: unknown key '{full}'{_where(source)}{_suggest(full)}")
            renamed = renamed_value_error(full, value, source)
            if renamed is not None:
                raise renamed
            changes[key] = _coerce(full, value, hints[key], fields[key].metadata, source)
        new_sections[sec_name] = dataclasses.replace(getattr(base, sec_name), **changes)
    cfg = dataclasses.replace(base, **new_sections)
    check_consistency(cfg, source)
    return cfg


def load_recorded(config: Any, source: str | None = None) -> EdgeConfig:
    """The full config a recording carries (``to_dict`` of the recording version), read by this one:
    keys nothing ever read are dropped and renamed values take their new name, since neither changes a
    replayed action; any other removed or unknown key still fails as in a file."""
    if isinstance(config, Mapping):
        config = {
            sec: (
                {
                    k: RENAMED_VALUES.get((f"{sec}.{k}", v), v) if isinstance(v, str) else v
                    for k, v in values.items()
                    if f"{sec}.{k}" not in UNREAD_REMOVED_KEYS
                }
                if isinstance(values, Mapping)
                else values
            )
            for sec, values in config.items()
        }
    return apply_overrides(EdgeConfig(), config, source)


def parse_stages(text: str, source: str | None = None) -> list[str]:
    """``vlm.stages``: known stage names, each once, including the required ones."""
    stages = [st.strip() for st in text.split(",") if st.strip()]
    unknown = [st for st in stages if st not in VLM_STAGES]
    twice = sorted({st for st in stages if stages.count(st) > 1})
    missing = [st for st in VLM_REQUIRED_STAGES if st not in stages]
    problem = (
        f"unknown {', '.join(unknown)}"
        if unknown
        else f"{', '.join(twice)} twice"
        if twice
        else f"{', '.join(missing)} missing"
        if missing
        else None
    )
    if problem:
        raise ConfigError(
            f"config error: vlm.stages = {text!r}{_where(source)}: expected a comma-separated list of "
            f"{', '.join(VLM_STAGES)}, each once, with {', '.join(VLM_REQUIRED_STAGES)} ({problem})"
        )
    return stages


def check_consistency(cfg: EdgeConfig, source: str | None = None) -> None:
    """Constraints between keys (and inside one string) that per-key bounds cannot express.

    Kept apart from the key-by-key coercion so each constraint reads as one line; every one has
    its own test in tests/test_config.py.
    """
    w = _where(source)
    o, c, nav = cfg.occupancy, cfg.camera, cfg.nav

    def need(ok: bool, key: str, value: Any, allowed: str) -> None:
        if not ok:
            raise ConfigError(f"config error: {key} = {value!r}{w}: expected {allowed}")

    # Names the node and the camera would refuse at start (a restart code there): refused here.
    for sec in ("ros", "team"):
        for f in dataclasses.fields(getattr(cfg, sec)):
            if f.name.endswith("_topic"):
                name = getattr(getattr(cfg, sec), f.name)
                why = topic_name_problem(name)
                need(why is None, f"{sec}.{f.name}", name, f"a valid ROS 2 topic name ({why})")
    why = filter_names_problem(cfg.realsense.filters)
    need(why is None, "realsense.filters", cfg.realsense.filters, f"known filters ({why})")

    # Log-odds: the prior (0) lies strictly inside the clip range, and a cell can become an
    # obstacle (threshold reachable) without every unknown cell being one (threshold above 0).
    need(o.clip_min < 0, "occupancy.clip_min", o.clip_min, "a number < 0 (the unknown prior)")
    need(
        o.publish_threshold <= o.clip_max,
        "occupancy.publish_threshold",
        o.publish_threshold,
        f"a number <= occupancy.clip_max ({o.clip_max:g})",
    )
    need(
        0 < o.occupied_threshold <= o.clip_max,
        "occupancy.occupied_threshold",
        o.occupied_threshold,
        f"a number in (0, occupancy.clip_max ({o.clip_max:g})]: at 0 every unknown cell is an obstacle",
    )
    need(
        o.obstacle_min_height_m < o.obstacle_max_height_m,
        "occupancy.obstacle_min_height_m",
        o.obstacle_min_height_m,
        f"a number < occupancy.obstacle_max_height_m ({o.obstacle_max_height_m:g})",
    )
    # Camera: a depth band that is not empty, a stride and a principal point inside the image, and
    # fy/cx/cy only with fx (without fx the intrinsics come from the HFOV and they would be ignored).
    need(
        c.min_depth_m < c.max_depth_m,
        "camera.min_depth_m",
        c.min_depth_m,
        f"a number < camera.max_depth_m ({c.max_depth_m:g})",
    )
    need(
        c.depth_downsample <= min(c.width, c.height),
        "camera.depth_downsample",
        c.depth_downsample,
        f"an integer no larger than the image ({min(c.width, c.height)})",
    )
    for name, limit in (("cx", c.width), ("cy", c.height)):
        val = getattr(c, name)
        need(val is None or val <= limit, f"camera.{name}", val, f"a number in [0, {limit}] or null")
    for name in ("fy", "cx", "cy"):
        val = getattr(c, name)
        need(val is None or c.fx is not None, f"camera.{name}", val, "null while camera.fx is null")
    # Projection: a mask must be able to lie within both the camera's depth band and the projector's.
    need(
        cfg.projector.max_distance_m > c.min_depth_m,
        "projector.max_distance_m",
        cfg.projector.max_distance_m,
        f"a number > camera.min_depth_m ({c.min_depth_m:g})",
    )
    # Motion: a FORWARD that moved its full length must not count as blocked.
    need(
        nav.collision_threshold_m < nav.forward_m,
        "nav.collision_threshold_m",
        nav.collision_threshold_m,
        f"a number < nav.forward_m ({nav.forward_m:g})",
    )
    # Stopping: DistGate must accept the STOP the approach makes at nav.stop_distance_m.
    need(
        cfg.stop_gate.max_stop_distance_m >= nav.stop_distance_m,
        "stop_gate.max_stop_distance_m",
        cfg.stop_gate.max_stop_distance_m,
        f"a number >= nav.stop_distance_m ({nav.stop_distance_m:g})",
    )
    # Scoring: two ways of charging for the walk; per_metre_m would silently replace the other.
    sc = cfg.scoring
    need(
        sc.per_metre_m == 0.0 or sc.distance_weight == 0.0,
        "scoring.per_metre_m",
        sc.per_metre_m,
        f"0 while scoring.distance_weight is set ({sc.distance_weight:g}): use one of the two",
    )
    k = cfg.fmm.dilation_kernel_cells
    need(k is None or k % 2 == 1, "fmm.dilation_kernel_cells", k, "an odd integer or null")
    parse_stages(cfg.vlm.stages, source)


def load_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config error: file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"config error: {path}{at}: {problem}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config error: top level (in {path}): expected a mapping of sections")
    return data


def load_profile(name: str) -> EdgeConfig:
    """Defaults overridden by a built-in profile (``go1``, ``sim_goat``)."""
    path = PROFILE_DIR / f"{name}.yaml"
    if not path.is_file():
        close = difflib.get_close_matches(name, profile_names(), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(
            f"config error: unknown profile '{name}': expected one of {', '.join(profile_names())}{hint}"
        )
    return load_file(path)


def load_file(path: str | Path) -> EdgeConfig:
    """A YAML file of overrides; an optional top-level ``extends: PROFILE`` picks its base."""
    path = Path(path)
    data = load_yaml(path)
    base_name = data.pop("extends", None)
    if base_name is None:
        base = EdgeConfig()
    elif isinstance(base_name, str):
        if (PROFILE_DIR / f"{base_name}.yaml").resolve() == path.resolve():
            raise ConfigError(
                f"config error: extends = {base_name!r} (in {path}): a profile cannot extend itself"
            )
        base = load_profile(base_name)
    else:
        raise ConfigError(f"config error: extends = {base_name!r} (in {path}): expected a profile name")
    return apply_overrides(base, data, source=str(path))


def load(profile_or_file: str) -> EdgeConfig:
    """A built-in profile name, or a path to a YAML file."""
    if profile_or_file in profile_names():
        return load_profile(profile_or_file)
    if profile_or_file.endswith((".yaml", ".yml")) or "/" in profile_or_file:
        return load_file(profile_or_file)
    return load_profile(profile_or_file)


def to_dict(cfg: EdgeConfig) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for sec in dataclasses.fields(cfg):
        values = dataclasses.asdict(getattr(cfg, sec.name))
        out[sec.name] = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    return out


def to_yaml(cfg: EdgeConfig) -> str:
    return yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=False)
