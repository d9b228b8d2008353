"""GOAT episode loading (with the benchmark loader's quirks), metrics by hand, oracle, generator."""

from __future__ import annotations

import gzip
import json
from collections import Counter

import cv2
import numpy as np
import pytest
from helpers import goat_goal as _goal

from sim_harness.episodes import EpisodeError, load_episodes, write_split
from sim_harness.generator import generate_episodes, generate_scene
from sim_harness.metrics import SPL, DistanceToGoal, SoftSPL, SubtaskOutcome, aggregate, outcome_kind
from sim_harness.oracle import OracleConfig, OraclePerception
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.scene import load_scene


def _content(tasks, long_words=60):
    return {
        "episodes": [
            {
                "episode_id": "orig-17",
                "scene_id": "hm3d/val/sc.basis.glb",
                "start_position": [0, 0, 0],
                "start_rotation": [0, 0, 0, 1],
                "tasks": tasks,
            },
            {
                "episode_id": "orig-42",
                "scene_id": "hm3d/val/sc.basis.glb",
                "start_position": [0, 0, 0],
                "start_rotation": [0, 0, 0, 1],
                "tasks": [["bed", "object", 1]],
            },
        ],
        "goals": {
            "sc.basis.glb_bed": [
                _goal("bed", 1, children=["crib"]),
                _goal("bed", 2, desc=" ".join(["w"] * long_words)),
            ],
            "sc.basis.glb_crib": [_goal("crib", 9)],
        },
    }


def _write(tmp_path, doc):
    top = write_split(tmp_path, "val", {"sc": doc})
    return top


def test_goat_layout_quirks(tmp_path):
    tasks = [
        ["bed", "object", 1],
        ["bed", "description", 2],
        ["bed", "description", 1],
        ["bed", "image", 1, 0],
    ]
    eps = load_episodes(_write(tmp_path, _content(tasks)))
    assert [e.episode_id for e in eps] == ["0", "1"]  # renumbered str(i), the original kept in info
    assert eps[0].info["original_episode_id"] == "orig-17"
    subs = eps[0].subtasks
    assert [s.modality for s in subs] == ["object", "description", "image"]  # the 60-word one dropped
    assert eps[0].dropped_subtasks == 1
    assert {g.object_id for g in subs[0].instances} == {1, 2, 9}  # any bed, plus the child category
    assert [g.object_id for g in subs[1].instances] == [1]  # exact instance only
    assert subs[2].target.image_goals[0].dimensions == (224, 224)
    assert [s.index for s in subs] == [0, 1, 2]


def test_exactly_55_words_is_kept(tmp_path):
    eps = load_episodes(_write(tmp_path, _content([["bed", "description", 2]], long_words=55)))
    assert len(eps[0].subtasks) == 1


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda d: d["episodes"][0].pop("start_position"),
            r"episodes\[0\]\.start_position: missing required field",
        ),
        (
            lambda d: d["episodes"][0]["tasks"].append(["bed", "smell", 1]),
            r"episodes\[0\]\.tasks\[1\]\[1\]: modality must be one of",
        ),
        (
            lambda d: d["episodes"][0]["tasks"].append(["sofa", "object", 1]),
            r"episodes\[0\]\.tasks\[1\]\[0\]: no goals for category 'sofa'",
        ),
        (
            lambda d: d["episodes"][0]["tasks"].append(["bed", "image", 7]),
            r"tasks\[1\]\[2\]: no 'bed' goal with object_id 7",
        ),
        (
            lambda d: d["goals"]["sc.basis.glb_bed"][0].pop("position"),
            r"goals\['sc.basis.glb_bed'\]\[0\]\.position: missing",
        ),
        (
            lambda d: d["goals"]["sc.basis.glb_bed"][0].__setitem__("position", [1, 2]),
            r"\.position: expected 3 numbers",
        ),
    ],
)
def test_bad_episode_files_name_file_and_field(tmp_path, mutate, message):
    doc = _content([["bed", "object", 1]])
    mutate(doc)
    top = _write(tmp_path, doc)
    with pytest.raises(EpisodeError, match=message) as exc:
        load_episodes(top)
    assert "content/sc.json.gz" in str(exc.value)


def test_unreadable_files(tmp_path):
    bad = tmp_path / "x.json.gz"
    bad.write_bytes(b"not gzip")
    with pytest.raises(EpisodeError, match="cannot read"):
        load_episodes(bad)
    empty = tmp_path / "e" / "e.json.gz"
    empty.parent.mkdir()
    empty.write_bytes(gzip.compress(b'{"episodes": []}'))
    with pytest.raises(EpisodeError, match="no episodes in the file and no content"):
        load_episodes(empty)


def _o(success, stopped, d, p, dtg, modality="object", ep="0", steps=10):
    return SubtaskOutcome(ep, "s", 0, modality, "bed", stopped, success, d, p, dtg, steps, 0)


def test_measures_by_hand():
    ok = _o(True, True, 4.0, 5.0, 0.0)
    assert SPL.value(ok) == pytest.approx(0.8)
    assert SoftSPL.value(ok) == pytest.approx(0.8)
    straight = _o(True, True, 4.0, 3.5, 0.0)  # a path shorter than the geodesic (cut a corner)
    assert SPL.value(straight) == pytest.approx(1.0)
    fail = _o(False, True, 4.0, 5.0, 1.0)
    assert SPL.value(fail) == 0.0
    assert SoftSPL.value(fail) == pytest.approx((1 - 1.0 / 4.0) * 4.0 / 5.0)
    away = _o(False, False, 4.0, 8.0, 6.0)
    assert SoftSPL.value(away) == 0.0 and DistanceToGoal.value(away) == 6.0
    assert [outcome_kind(o) for o in (ok, fail, away)] == ["success", "false_stop", "budget_exhausted"]


def test_aggregate_by_hand():
    outs = [
        _o(True, True, 4.0, 5.0, 0.0, "object", "0", 10),
        _o(False, True, 2.0, 2.0, 1.0, "image", "0", 20),
        _o(True, True, 2.0, 2.0, 0.0, "description", "1", 30),
        _o(False, False, 3.0, 9.0, 3.0, "object", "1", 500),
        _o(False, False, 3.0, 9.0, 2.0, "object", "2", 500),
    ]
    m = aggregate(outs)
    assert m["subtask_sr"] == pytest.approx(0.4)
    assert m["spl"] == pytest.approx((0.8 + 1.0) / 5)
    assert m["episode_sr"] == 0.0 and m["n_episodes"] == 3 and m["n_subtasks"] == 5
    assert m["per_modality"] == {"object": pytest.approx(1 / 3), "image": 0.0, "description": 1.0}
    assert m["false_stop_share"] == pytest.approx(1 / 3) and m["budget_exhausted_share"] == pytest.approx(
        2 / 3
    )
    assert m["dtg"] == pytest.approx((0 + 1 + 0 + 3 + 2) / 5)
    assert m["steps"]["histogram_100"] == [3, 0, 0, 0, 0, 2]


def test_oracle_object_vs_instance_goals_and_noise():
    eps = load_episodes(BUNDLED_EPISODES)
    ep = eps[0]
    scene = load_scene(BUNDLED_SCENES / ep.scene_id)
    sub = next(s for s in ep.subtasks if s.modality == "object")
    ids = [g.object_id for g in sub.instances]
    other = next(o.id for o in scene.objects if o.id not in ids)
    img = np.zeros((64, 64), np.int32)
    img[:20, :20] = ids[0]
    img[40:, 40:] = other
    oracle = OraclePerception(OracleConfig(min_area_px=50), seed=1)
    dets = oracle.detect(img, sub, scene)
    assert len(dets) == 1 and dets[0].mask.sum() == 400
    assert oracle.relevance(img, sub) == 0.9
    blind = OraclePerception(OracleConfig(miss_rate=1.0, min_area_px=50), seed=1)
    assert blind.detect(img, sub, scene) == ()
    liar = OraclePerception(OracleConfig(miss_rate=1.0, false_positive_rate=1.0, min_area_px=50), seed=1)
    (fp,) = liar.detect(img, sub, scene)
    assert fp.mask[50, 50] and not fp.mask[5, 5]
    labels = {d.label for d in oracle.objects(img, scene)}
    assert scene.by_id[other].category in labels
    with pytest.raises(ValueError, match="oracle miss_rate must be in"):
        OracleConfig(miss_rate=1.5)


def test_generator_is_seeded_and_valid():
    a, b = generate_scene(3), generate_scene(3)
    assert json.dumps(a) == json.dumps(b)
    assert json.dumps(generate_scene(4)) != json.dumps(a)
    doc = generate_episodes(a, 3, 2)
    assert [5 <= len(e["tasks"]) <= 10 for e in doc["episodes"]] == [True, True]


def test_bundled_set_meets_the_brief():
    eps = load_episodes(BUNDLED_EPISODES)
    assert len(eps) >= 30
    scenes = {e.scene_id for e in eps}
    assert len(scenes) >= 10
    cats = Counter()
    modalities = Counter()
    for sid in scenes:
        sc = load_scene(BUNDLED_SCENES / sid)
        cats.update(o.category for o in sc.objects)
        assert len({r.name for r in sc.rooms}) >= 3
        # Doorways connect every room: one navigable component touches them all.
        nav, x0, y0, res = sc.nav_grid(0.17, 1.41)
        _, labels = cv2.connectedComponents(nav.astype(np.uint8), connectivity=8)
        main = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
        for room in sc.rooms:
            cx, cy = room.polygon.mean(axis=0)
            r0, c0 = round((cy - y0) / res), round((cx - x0) / res)
            win = labels[max(0, r0 - 20) : r0 + 21, max(0, c0 - 20) : c0 + 21]
            assert (win == main).any(), f"{sid}: room {room.name} is cut off"
    for e in eps:
        assert 5 <= len(e.subtasks) <= 10
        modalities.update(s.modality for s in e.subtasks)
        sc = load_scene(BUNDLED_SCENES / e.scene_id)
        from sim_harness.frames import hab_pose

        p = hab_pose(e.start_position, e.start_rotation)
        assert sc.navigable(np.array([p.x]), np.array([p.y]), 0.17, 1.41)[0]
    assert len(cats) >= 15 and sum(c >= 2 for c in cats.values()) >= 10
    assert set(modalities) == {"object", "image", "description"}
