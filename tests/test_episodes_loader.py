"""The GOAT-Bench loader's quirks, each on a split with two content files, as GOAT-Bench's
``GoatDatasetV1.from_json`` (on habitat-lab 0.2.3) reads them."""

from __future__ import annotations

import gzip
import json

import pytest
from helpers import goat_goal as _goal

from sim_harness.episodes import MAX_DESCRIPTION_WORDS, EpisodeError, content_files, load_episodes


def _episode(scene, tasks, eid):
    return {
        "episode_id": eid,
        "scene_id": f"hm3d/val/{scene}.basis.glb",
        "start_position": [0, 0, 0],
        "start_rotation": [0, 0, 0, 1],
        "tasks": tasks,
    }


def _doc(scene, episodes, goals):
    return {
        "episodes": [_episode(scene, t, f"{scene}-{k}") for k, t in enumerate(episodes)],
        "goals": {f"{scene}.basis.glb_{cat}": insts for cat, insts in goals.items()},
    }


def _split(tmp_path, docs, top=None, plain=()):
    """``val/val.json.gz`` (``top``: its own document) plus one content file per scene (``plain``:
    scenes written as uncompressed .json)."""
    base = tmp_path / "val"
    (base / "content").mkdir(parents=True)
    path = base / "val.json.gz"
    path.write_bytes(gzip.compress(json.dumps(top or {"episodes": []}).encode()))
    for scene, doc in docs.items():
        raw = json.dumps(doc).encode()
        if scene in plain:
            (base / "content" / f"{scene}.json").write_bytes(raw)
        else:
            (base / "content" / f"{scene}.json.gz").write_bytes(gzip.compress(raw))
    return path


def _words(n, sep=" "):
    return sep.join(f"w{i}" for i in range(n))


def test_descriptions_are_split_on_single_spaces_only(tmp_path):
    """GOAT counts ``lang_desc.split(" ")``: 30 words joined by double spaces are 59 'words' (dropped);
    60 words joined by newlines are one (kept); with " \t " between them 28 words are 55 (kept) and
    29 are 57 (dropped)."""
    docs = {
        "sa": _doc(
            "sa",
            [[["bed", "description", 1], ["bed", "description", 2]]],
            {"bed": [_goal("bed", 1, desc=_words(30, "  ")), _goal("bed", 2, desc=_words(60, "\n"))]},
        ),
        "sb": _doc(
            "sb",
            [[["sofa", "description", 3], ["sofa", "description", 4]]],
            {"sofa": [_goal("sofa", 3, desc=_words(28, " \t ")), _goal("sofa", 4, desc=_words(29, " \t "))]},
        ),
    }
    a, b = load_episodes(_split(tmp_path, docs))
    assert [s.object_id for s in a.subtasks] == [2] and a.dropped_subtasks == 1
    assert [s.object_id for s in b.subtasks] == [3] and b.dropped_subtasks == 1
    assert len(_words(28, " \t ").split(" ")) == MAX_DESCRIPTION_WORDS == 55


def test_the_55_word_limit_is_inclusive(tmp_path):
    docs = {
        "sa": _doc(
            "sa",
            [[["bed", "description", 1], ["bed", "description", 2]]],
            {"bed": [_goal("bed", 1, desc=_words(55)), _goal("bed", 2, desc=_words(56))]},
        ),
        "sb": _doc("sb", [[["sofa", "description", 3]]], {"sofa": [_goal("sofa", 3, desc=_words(54))]}),
    }
    a, b = load_episodes(_split(tmp_path, docs))
    assert [s.object_id for s in a.subtasks] == [1] and a.dropped_subtasks == 1
    assert [s.object_id for s in b.subtasks] == [3] and b.dropped_subtasks == 0
    assert [s.index for s in a.subtasks] == [0]  # indices count the kept subtasks


def test_child_categories_come_from_the_first_instance_only(tmp_path):
    docs = {
        "sa": _doc(
            "sa",
            [[["bed", "object", 1], ["bed", "description", 2], ["bed", "image", 2, 0]]],
            {
                "bed": [_goal("bed", 1, children=["crib"]), _goal("bed", 2, children=["cot"])],
                "crib": [_goal("crib", 9)],
                "cot": [_goal("cot", 8)],
            },
        ),
        "sb": _doc("sb", [[["bed", "object", 4]]], {"bed": [_goal("bed", 4, children=["crib"])]}),
    }
    a, b = load_episodes(_split(tmp_path, docs))
    obj, desc, img = a.subtasks
    assert sorted(g.object_id for g in obj.instances) == [1, 2, 9]  # crib (first's child), not cot
    assert [g.object_id for g in desc.instances] == [2] and [g.object_id for g in img.instances] == [2]
    assert obj.object_id == 1 and desc.target.object_id == 2
    assert [g.object_id for g in b.subtasks[0].instances] == [4]  # no crib goals in this scene


def test_episode_ids_restart_in_each_content_file(tmp_path):
    docs = {
        "sa": _doc("sa", [[["bed", "object", 1]], [["bed", "object", 1]]], {"bed": [_goal("bed", 1)]}),
        "sb": _doc("sb", [[["sofa", "object", 3]], [["sofa", "object", 3]]], {"sofa": [_goal("sofa", 3)]}),
    }
    eps = load_episodes(_split(tmp_path, docs))
    assert [e.episode_id for e in eps] == ["0", "1", "0", "1"]
    assert [e.info["original_episode_id"] for e in eps] == ["sa-0", "sa-1", "sb-0", "sb-1"]
    assert [e.source.rsplit("/", 1)[-1] for e in eps] == ["sa.json.gz"] * 2 + ["sb.json.gz"] * 2


def test_missing_image_goals(tmp_path):
    docs = {
        "sa": _doc(
            "sa",
            [[["bed", "object", 1], ["bed", "description", 1]]],
            {"bed": [_goal("bed", 1, images=False)]},
        ),
        "sb": _doc("sb", [[["sofa", "object", 3]]], {"sofa": [_goal("sofa", 3, images=None)]}),
    }
    a, b = load_episodes(_split(tmp_path, docs))
    assert a.subtasks[0].instances[0].image_goals == () and b.subtasks[0].instances[0].image_goals == ()
    docs["sb"] = _doc("sb", [[["sofa", "image", 3, 0]]], {"sofa": [_goal("sofa", 3, images=None)]})
    with pytest.raises(EpisodeError) as exc:
        load_episodes(_split(tmp_path / "img", docs))
    assert str(exc.value) == (
        f"{tmp_path / 'img' / 'val' / 'content' / 'sb.json.gz'}: episodes[0].tasks[0]: "
        "image subtask but goal 3 has no image_goals"
    )


def test_plain_json_content_files_are_read_once_in_scene_order(tmp_path):
    docs = {
        "sb": _doc("sb", [[["sofa", "object", 3]]], {"sofa": [_goal("sofa", 3)]}),
        "sa": _doc("sa", [[["bed", "object", 1]]], {"bed": [_goal("bed", 1)]}),
    }
    top = _split(tmp_path, docs, plain=("sb",))
    assert [e.scene_id for e in load_episodes(top)] == ["hm3d/val/sa.basis.glb", "hm3d/val/sb.basis.glb"]
    # the same scene as .json.gz too: read once, the .json.gz (GOAT's own format)
    other = _doc("sb", [[["sofa", "object", 3]], [["sofa", "object", 3]]], {"sofa": [_goal("sofa", 3)]})
    (top.parent / "content" / "sb.json.gz").write_bytes(gzip.compress(json.dumps(other).encode()))
    eps = load_episodes(top)
    assert [e.scene_id.split("/")[-1] for e in eps] == ["sa.basis.glb", "sb.basis.glb", "sb.basis.glb"]
    assert [f.name for f in content_files(top.parent / "content")] == ["sa.json.gz", "sb.json.gz"]


def test_split_file_with_its_own_episodes(tmp_path):
    """habitat-lab 0.2.3 reads the split file's episodes, then every content file beside it."""
    own = _doc("sz", [[["lamp", "object", 5]]], {"lamp": [_goal("lamp", 5)]})
    docs = {
        "sa": _doc("sa", [[["bed", "object", 1]]], {"bed": [_goal("bed", 1)]}),
        "sb": _doc("sb", [[["sofa", "object", 3]]], {"sofa": [_goal("sofa", 3)]}),
    }
    eps = load_episodes(_split(tmp_path, docs, top=own))
    assert [(e.episode_id, e.subtasks[0].category) for e in eps] == [
        ("0", "lamp"),
        ("0", "bed"),
        ("0", "sofa"),
    ]
    assert eps[0].source.endswith("val.json.gz")
    alone = tmp_path / "alone" / "val.json.gz"  # no content/ beside it: its own episodes only
    alone.parent.mkdir()
    alone.write_bytes((tmp_path / "val" / "val.json.gz").read_bytes())
    assert [e.subtasks[0].category for e in load_episodes(alone)] == ["lamp"]


def test_empty_split_with_an_empty_content_dir(tmp_path):
    top = _split(tmp_path, {})
    with pytest.raises(EpisodeError, match="no episodes in the file and no content"):
        load_episodes(top)
