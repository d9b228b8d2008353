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


def test_view_points_are_parsed_with_a_default_rotation(tmp_path):
    g = _goal("bed", 1)
    g["view_points"] = [
        {"agent_state": {"position": [1, 0, 2], "rotation": [0, 0.5, 0, 0.5]}},
        {"agent_state": {"position": [3.5, 0, -1]}},
    ]
    bare = _goal("sofa", 3)
    del bare["view_points"]
    docs = {
        "sa": _doc("sa", [[["bed", "object", 1]]], {"bed": [g]}),
        "sb": _doc("sb", [[["sofa", "object", 3]]], {"sofa": [bare]}),
    }
    a, b = load_episodes(_split(tmp_path, docs))
    assert a.subtasks[0].instances[0].view_points == (
        ((1.0, 0.0, 2.0), (0.0, 0.5, 0.0, 0.5)),
        ((3.5, 0.0, -1.0), (0.0, 0.0, 0.0, 1.0)),
    )
    assert b.subtasks[0].instances[0].view_points == ()
    ig = a.subtasks[0].instances[0].image_goals[0]
    assert (ig.position, ig.rotation, ig.hfov, ig.dimensions) == (
        (1.0, 1.31, 1.0),
        (0.0, 0.0, 0.0, 1.0),
        42.0,
        (224, 224),
    )


def _bad(change):
    g = _goal("sofa", 3)
    change(g)
    return {"sofa": [g]}


@pytest.mark.parametrize(
    ("goals", "field", "problem"),
    [
        (
            _bad(lambda g: g["view_points"][0].pop("agent_state")),
            ".view_points[0].agent_state",
            "missing required field",
        ),
        (
            _bad(lambda g: g["view_points"][0]["agent_state"].pop("position")),
            ".view_points[0].agent_state.position",
            "missing required field",
        ),
        (
            _bad(lambda g: g["view_points"][0]["agent_state"].__setitem__("position", [1, True, 2])),
            ".view_points[0].agent_state.position",
            "expected 3 numbers, got [1, True, 2]",
        ),
        (
            _bad(lambda g: g["view_points"][0]["agent_state"].__setitem__("rotation", [0, 0, 1])),
            ".view_points[0].agent_state.rotation",
            "expected 4 numbers, got [0, 0, 1]",
        ),
        (
            _bad(lambda g: g["image_goals"][0].pop("image_dimensions")),
            ".image_goals[0].image_dimensions",
            "missing required field",
        ),
        (
            _bad(lambda g: g["image_goals"][0].__setitem__("position", [1, float("nan"), 1])),
            ".image_goals[0].position",
            "expected 3 numbers, got [1, nan, 1]",
        ),
        (
            _bad(lambda g: g["image_goals"][0].__setitem__("rotation", [0, 0, 0])),
            ".image_goals[0].rotation",
            "expected 4 numbers, got [0, 0, 0]",
        ),
        (
            _bad(lambda g: g["image_goals"][0].__setitem__("hfov", "42")),
            ".image_goals[0].hfov",
            "expected 1 numbers, got ['42']",
        ),
        (
            _bad(lambda g: g["image_goals"][0].__setitem__("image_dimensions", [224])),
            ".image_goals[0].image_dimensions",
            "expected 2 numbers, got [224]",
        ),
        (
            _bad(lambda g: g["image_goals"][0].pop("position")),
            ".image_goals[0].position",
            "missing required field",
        ),
        (
            _bad(lambda g: g["image_goals"][0].pop("rotation")),
            ".image_goals[0].rotation",
            "missing required field",
        ),
        (_bad(lambda g: g["image_goals"][0].pop("hfov")), ".image_goals[0].hfov", "missing required field"),
        (_bad(lambda g: g.pop("object_id")), ".object_id", "missing required field"),
        (_bad(lambda g: g.__setitem__("object_id", "3")), ".object_id", "expected an integer, got '3'"),
        (_bad(lambda g: g.__setitem__("object_id", True)), ".object_id", "expected an integer, got True"),
        (_bad(lambda g: g.__setitem__("lang_desc", 7)), ".lang_desc", "expected a string, got 7"),
        (_bad(lambda g: g.pop("object_category")), ".object_category", "missing required field"),
        ({"sofa": ["a sofa"]}, "", "expected an object"),
        ({"sofa": []}, None, "expected a non-empty list of goal instances"),
    ],
)
def test_bad_goal_instances_name_the_field(tmp_path, goals, field, problem):
    docs = {
        "sa": _doc("sa", [[["bed", "object", 1]]], {"bed": [_goal("bed", 1)]}),
        "sb": _doc("sb", [[["sofa", "object", 3]]], goals),
    }
    with pytest.raises(EpisodeError) as exc:
        load_episodes(_split(tmp_path, docs))
    src = tmp_path / "val" / "content" / "sb.json.gz"
    where = "goals['sb.basis.glb_sofa']" + ("" if field is None else f"[0]{field}")
    assert str(exc.value) == f"{src}: {where}: {problem}"


def test_write_split_is_byte_for_byte_reproducible(tmp_path):
    from sim_harness.episodes import write_split

    doc = _doc("sa", [[["bed", "object", 1]]], {"bed": [_goal("bed", 1)]})
    top = write_split(tmp_path, "val", {"sb": doc, "sa": doc})
    first = {p.name: p.read_bytes() for p in (tmp_path / "val").rglob("*.gz")}
    assert write_split(tmp_path, "val", {"sb": doc, "sa": doc}) == top == tmp_path / "val" / "val.json.gz"
    again = {p.name: p.read_bytes() for p in (tmp_path / "val").rglob("*.gz")}
    assert first == again and set(first) == {"val.json.gz", "sa.json.gz", "sb.json.gz"}
    assert all(raw[4:8] == b"\0\0\0\0" for raw in first.values())  # gzip mtime 0: no timestamp inside
    assert json.loads(gzip.decompress(first["val.json.gz"])) == {"episodes": []}
    assert json.loads(gzip.decompress(first["sa.json.gz"])) == doc
    assert b", " not in gzip.decompress(first["sa.json.gz"])  # compact separators


def _one(tmp_path, episodes=None, goals=None, raw=None):
    """A split whose second content file (sb) is ``raw``, or built from episodes and goals."""
    docs = {"sa": _doc("sa", [[["bed", "object", 1]]], {"bed": [_goal("bed", 1)]})}
    if raw is None:
        raw = _doc("sb", episodes or [[["sofa", "object", 3]]], goals or {"sofa": [_goal("sofa", 3)]})
    docs["sb"] = raw
    return _split(tmp_path, docs), tmp_path / "val" / "content" / "sb.json.gz"


@pytest.mark.parametrize(
    ("raw", "problem"),
    [
        ({"episodes": {}}, "episodes: expected a list"),
        ({"episodes": [{}]}, "top level.goals: missing required field"),
        ({"episodes": [{}], "goals": []}, "goals: expected an object keyed '<scene>_<category>'"),
        ([1], "top level: expected an object"),
    ],
)
def test_bad_top_level(tmp_path, raw, problem):
    top, src = _one(tmp_path, raw=raw)
    with pytest.raises(EpisodeError) as exc:
        load_episodes(top)
    assert str(exc.value) == f"{src}: {problem}"


@pytest.mark.parametrize(
    ("tasks", "problem"),
    [
        ([], "episodes[0].tasks: expected a non-empty list"),
        (
            [["sofa", "object"]],
            "episodes[0].tasks[0]: expected [category, modality, object_id(, image_index)], "
            "got ['sofa', 'object']",
        ),
        (
            ["sofa"],
            "episodes[0].tasks[0]: expected [category, modality, object_id(, image_index)], got 'sofa'",
        ),
        ([["sofa", "image", 3, 1]], "episodes[0].tasks[0][3]: image index 1 out of range"),
        ([["sofa", "image", 3, -1]], "episodes[0].tasks[0][3]: image index -1 out of range"),
    ],
)
def test_bad_tasks(tmp_path, tasks, problem):
    top, src = _one(tmp_path, episodes=[tasks])
    with pytest.raises(EpisodeError) as exc:
        load_episodes(top)
    assert str(exc.value) == f"{src}: {problem}"


def test_task_fields_and_episode_poses(tmp_path):
    two = _goal("sofa", 3)
    two["image_goals"] = two["image_goals"] * 2
    tasks = [
        ["sofa", "object", None],
        ["sofa", "image", 3, 1],
        ["sofa", "image", 3, "1"],
        ["sofa", "object", 3],
    ]
    top, _ = _one(tmp_path, episodes=[tasks], goals={"sofa": [two]})
    raw = json.loads(gzip.decompress((tmp_path / "val" / "content" / "sb.json.gz").read_bytes()))
    raw["episodes"][0]["start_position"] = [1.5, 0.0, -2]
    raw["episodes"][0]["start_rotation"] = [0, 1, 0, 0]
    (tmp_path / "val" / "content" / "sb.json.gz").write_bytes(gzip.compress(json.dumps(raw).encode()))
    ep = load_episodes(top)[1]
    assert (ep.start_position, ep.start_rotation) == ((1.5, 0.0, -2.0), (0.0, 1.0, 0.0, 0.0))
    assert ep.scene_id == "hm3d/val/sb.basis.glb"
    obj, img1, img_str, obj3 = ep.subtasks
    assert obj.object_id is None and obj3.object_id == 3  # an object task's id is informative only
    assert (img1.image_index, img_str.image_index) == (1, 0)  # a non-integer index reads as 0
    assert [s.index for s in ep.subtasks] == [0, 1, 2, 3]


def test_unreadable_content_file_names_the_line(tmp_path):
    top, src = _one(tmp_path)
    src.write_bytes(gzip.compress(b'{"episodes": [\n  1,\n}'))
    with pytest.raises(EpisodeError) as exc:
        load_episodes(top)
    assert str(exc.value) == f"{src}: invalid JSON at line 3: Expecting value"
    missing = tmp_path / "nope" / "val.json.gz"
    with pytest.raises(EpisodeError) as exc:
        load_episodes(missing)
    assert str(exc.value) == f"{missing}: file not found"


def test_a_goal_without_a_description_has_an_empty_one(tmp_path):
    quiet = _goal("sofa", 3)
    del quiet["lang_desc"]
    top, _ = _one(tmp_path, goals={"sofa": [quiet]})
    assert load_episodes(top)[1].subtasks[0].instances[0].lang_desc == ""


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (lambda ep: ep.pop("scene_id"), "episodes[0].scene_id: missing required field"),
        (lambda ep: ep.pop("tasks"), "episodes[0].tasks: missing required field"),
        (lambda ep: ep.pop("start_rotation"), "episodes[0].start_rotation: missing required field"),
        (
            lambda ep: ep.__setitem__("start_position", [0, 0]),
            "episodes[0].start_position: expected 3 numbers, got [0, 0]",
        ),
        (
            lambda ep: ep.__setitem__("start_rotation", [0, 0, 0, "1"]),
            "episodes[0].start_rotation: expected 4 numbers, got [0, 0, 0, '1']",
        ),
        (
            lambda ep: ep["tasks"].append(["sofa", "smell", 3]),
            "episodes[0].tasks[1][1]: modality must be one of object, image, description, got 'smell'",
        ),
    ],
)
def test_bad_episode_fields(tmp_path, change, problem):
    raw = _doc("sb", [[["sofa", "object", 3]]], {"sofa": [_goal("sofa", 3)]})
    change(raw["episodes"][0])
    top, src = _one(tmp_path, raw=raw)
    with pytest.raises(EpisodeError) as exc:
        load_episodes(top)
    assert str(exc.value) == f"{src}: {problem}"


def test_dropped_descriptions_are_counted_and_object_ids_kept_only_when_integers(tmp_path):
    goals = {"sofa": [_goal("sofa", 3, desc=_words(56)), _goal("sofa", 4, desc=_words(60))]}
    tasks = [["sofa", "description", 3], ["sofa", "object", "3"], ["sofa", "description", 4]]
    top, _ = _one(tmp_path, episodes=[tasks], goals=goals)
    ep = load_episodes(top)[1]
    assert ep.dropped_subtasks == 2
    (obj,) = ep.subtasks
    assert obj.object_id is None and obj.target is None  # "3" is not an object id
