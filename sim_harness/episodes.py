"""GOAT-Bench episode files, read exactly as the benchmark ships them, and written the same way.

Layout: ``{split}/{split}.json.gz`` (episodes usually empty) plus ``{split}/content/{scene}.json.gz``,
each with ``episodes`` and ``goals`` keyed ``"{scene}_{category}"``. Quirks of the benchmark's
own loader that we reproduce: description subtasks whose ``lang_desc`` has more than 55 words
(split on single spaces) are dropped; episode ids are renumbered ``str(i)`` within each file
(so they restart per content file); object subtasks accept every instance of the category and
of its ``children_object_categories``, image and description subtasks only ``object_id``.
"""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAX_DESCRIPTION_WORDS = 55
MODALITIES = ("object", "image", "description")


class EpisodeError(ValueError):
    pass


@dataclass(frozen=True)
class ImageGoalParams:
    position: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    hfov: float
    dimensions: tuple[int, int]  # (height, width), as habitat's sensor resolution


@dataclass(frozen=True)
class GoalInstance:
    category: str
    object_id: int
    position: tuple[float, float, float]
    view_points: tuple[tuple[tuple[float, float, float], tuple[float, float, float, float]], ...]
    lang_desc: str = ""
    image_goals: tuple[ImageGoalParams, ...] = ()
    children: tuple[str, ...] = ()


@dataclass(frozen=True)
class Subtask:
    index: int
    category: str
    modality: str
    object_id: int | None
    image_index: int
    instances: tuple[GoalInstance, ...]  # every instance that counts as success

    @property
    def target(self) -> GoalInstance | None:
        """The exact instance for image and description subtasks."""
        return next((g for g in self.instances if g.object_id == self.object_id), None)


@dataclass(frozen=True)
class Episode:
    episode_id: str
    scene_id: str
    start_position: tuple[float, float, float]
    start_rotation: tuple[float, float, float, float]
    subtasks: tuple[Subtask, ...]
    source: str = ""
    dropped_subtasks: int = 0
    info: dict = field(default_factory=dict)


def _open_json(path: Path) -> Any:
    if not path.is_file():
        raise EpisodeError(f"{path}: file not found")
    try:
        raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
        return json.loads(raw)
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise EpisodeError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise EpisodeError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from None


def _get(src: str, d: Any, key: str, where: str):
    if not isinstance(d, dict):
        raise EpisodeError(f"{src}: {where}: expected an object")
    if key not in d:
        raise EpisodeError(f"{src}: {where}.{key}: missing required field")
    return d[key]


def _vec(src: str, v: Any, n: int, where: str) -> tuple[float, ...]:
    if (
        not isinstance(v, (list, tuple))
        or len(v) != n
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
    ):
        raise EpisodeError(f"{src}: {where}: expected {n} numbers, got {v!r}")
    return tuple(float(x) for x in v)


def _parse_instance(src: str, g: Any, where: str) -> GoalInstance:
    if not isinstance(g, dict):
        raise EpisodeError(f"{src}: {where}: expected an object")
    vps = []
    for k, vp in enumerate(g.get("view_points") or []):
        st = _get(src, vp, "agent_state", f"{where}.view_points[{k}]")
        vps.append(
            (
                _vec(
                    src,
                    _get(src, st, "position", f"{where}.view_points[{k}].agent_state"),
                    3,
                    f"{where}.view_points[{k}].agent_state.position",
                ),
                _vec(
                    src, st.get("rotation", [0, 0, 0, 1]), 4, f"{where}.view_points[{k}].agent_state.rotation"
                ),
            )
        )
    images = []
    for k, ig in enumerate(g.get("image_goals") or []):
        w = f"{where}.image_goals[{k}]"
        dims = _get(src, ig, "image_dimensions", w)
        images.append(
            ImageGoalParams(
                _vec(src, _get(src, ig, "position", w), 3, f"{w}.position"),
                _vec(src, _get(src, ig, "rotation", w), 4, f"{w}.rotation"),
                float(_vec(src, [_get(src, ig, "hfov", w)], 1, f"{w}.hfov")[0]),
                tuple(int(x) for x in _vec(src, dims, 2, f"{w}.image_dimensions")),
            )
        )
    oid = _get(src, g, "object_id", where)
    if not isinstance(oid, int) or isinstance(oid, bool):
        raise EpisodeError(f"{src}: {where}.object_id: expected an integer, got {oid!r}")
    desc = g.get("lang_desc") or ""
    if not isinstance(desc, str):
        raise EpisodeError(f"{src}: {where}.lang_desc: expected a string, got {desc!r}")
    return GoalInstance(
        category=str(_get(src, g, "object_category", where)),
        object_id=oid,
        position=_vec(src, _get(src, g, "position", where), 3, f"{where}.position"),
        view_points=tuple(vps),
        lang_desc=desc,
        image_goals=tuple(images),
        children=tuple(g.get("children_object_categories") or ()),
    )


def parse_file(data: Any, src: str) -> list[Episode]:
    """One GOAT JSON document (a content file, or a split file that carries its episodes)."""
    episodes_raw = _get(src, data, "episodes", "top level")
    if not isinstance(episodes_raw, list):
        raise EpisodeError(f"{src}: episodes: expected a list")
    if not episodes_raw:
        return []
    goals_raw = _get(src, data, "goals", "top level")
    if not isinstance(goals_raw, dict):
        raise EpisodeError(f"{src}: goals: expected an object keyed '<scene>_<category>'")
    goals: dict[str, list[GoalInstance]] = {}
    for key, insts in goals_raw.items():
        if not isinstance(insts, list) or not insts:
            raise EpisodeError(f"{src}: goals[{key!r}]: expected a non-empty list of goal instances")
        goals[key] = [_parse_instance(src, g, f"goals[{key!r}][{i}]") for i, g in enumerate(insts)]
    by_category: dict[str, list[GoalInstance]] = {}
    for insts in goals.values():
        by_category.setdefault(insts[0].category, []).extend(insts)

    out = []
    for i, ep in enumerate(episodes_raw):
        where = f"episodes[{i}]"
        scene_id = str(_get(src, ep, "scene_id", where))
        scene_key = scene_id.split("/")[-1]
        tasks = _get(src, ep, "tasks", where)
        if not isinstance(tasks, list) or not tasks:
            raise EpisodeError(f"{src}: {where}.tasks: expected a non-empty list")
        subtasks, dropped = [], 0
        for j, t in enumerate(tasks):
            tw = f"{where}.tasks[{j}]"
            if not isinstance(t, list) or len(t) < 3:
                raise EpisodeError(
                    f"{src}: {tw}: expected [category, modality, object_id(, image_index)], got {t!r}"
                )
            category, modality, oid = t[0], t[1], t[2]
            if modality not in MODALITIES:
                raise EpisodeError(
                    f"{src}: {tw}[1]: modality must be one of {', '.join(MODALITIES)}, got {modality!r}"
                )
            same = by_category.get(category)
            if not same:
                raise EpisodeError(f"{src}: {tw}[0]: no goals for category {category!r}")
            instances = list(same)
            if modality == "object":
                for child in same[0].children:
                    instances.extend(goals.get(f"{scene_key}_{child}", []))
                subtask_oid = oid if isinstance(oid, int) else None
            else:
                exact = [g for g in same if g.object_id == oid]
                if not exact:
                    raise EpisodeError(f"{src}: {tw}[2]: no {category!r} goal with object_id {oid!r}")
                if modality == "description" and len(exact[0].lang_desc.split(" ")) > MAX_DESCRIPTION_WORDS:
                    dropped += 1
                    continue
                instances = exact
                subtask_oid = oid
            image_index = int(t[3]) if len(t) > 3 and isinstance(t[3], int) else 0
            if modality == "image":
                if not instances[0].image_goals:
                    raise EpisodeError(f"{src}: {tw}: image subtask but goal {oid} has no image_goals")
                if not 0 <= image_index < len(instances[0].image_goals):
                    raise EpisodeError(f"{src}: {tw}[3]: image index {image_index} out of range")
            subtasks.append(
                Subtask(len(subtasks), category, modality, subtask_oid, image_index, tuple(instances))
            )
        out.append(
            Episode(
                episode_id=str(i),  # the benchmark loader renumbers within each file
                scene_id=scene_id,
                start_position=_vec(
                    src, _get(src, ep, "start_position", where), 3, f"{where}.start_position"
                ),
                start_rotation=_vec(
                    src, _get(src, ep, "start_rotation", where), 4, f"{where}.start_rotation"
                ),
                subtasks=tuple(subtasks),
                source=src,
                dropped_subtasks=dropped,
                info={"original_episode_id": ep.get("episode_id")},
            )
        )
    return out


def content_files(content: Path) -> list[Path]:
    """The content files of a split, in GOAT's order (sorted scene names). GOAT reads only
    ``{scene}.json.gz``; a plain ``{scene}.json`` is read too where no ``.json.gz`` of that scene
    exists (hand-edited fixtures), never both."""
    by_scene: dict[str, Path] = {}
    for f in sorted(content.glob("*.json")):
        by_scene[f.name.removesuffix(".json")] = f
    for f in sorted(content.glob("*.json.gz")):
        by_scene[f.name.removesuffix(".json.gz")] = f
    return [by_scene[k] for k in sorted(by_scene)]


def load_episodes(path: str | Path) -> list[Episode]:
    """A split file (with its ``content/`` beside it) or a single content file.

    As habitat-lab 0.2.3 (GOAT-Bench's) does: the split file's own episodes first, then, when a
    ``content/`` directory is beside it, every content file's; ids are renumbered per file.
    """
    path = Path(path)
    eps = parse_file(_open_json(path), str(path))
    content = path.parent / "content"
    if content.is_dir():
        for f in content_files(content):
            eps.extend(parse_file(_open_json(f), str(f)))
    if not eps:
        raise EpisodeError(f"{path}: no episodes in the file and no content/*.json.gz beside it")
    return eps


def write_split(root: str | Path, split: str, per_scene: dict[str, dict]) -> Path:
    """Write ``{root}/{split}/{split}.json.gz`` and one content file per scene (GOAT layout)."""
    base = Path(root) / split
    (base / "content").mkdir(parents=True, exist_ok=True)
    top = base / f"{split}.json.gz"
    top.write_bytes(gzip.compress(json.dumps({"episodes": []}).encode(), mtime=0))
    for scene, doc in sorted(per_scene.items()):
        (base / "content" / f"{scene}.json.gz").write_bytes(
            gzip.compress(json.dumps(doc, separators=(",", ":")).encode(), mtime=0)
        )
    return top
