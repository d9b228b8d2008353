"""The CLIP-like whole-view relevance: its formula by hand, errors that persist per instance and
place, and not a trace of the scene's room labels."""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import shutil

import numpy as np
import pytest

from edge.decision.goals import Goal
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from sim_harness import affinity
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.perception_models import RelevanceModel, make_preset
from sim_harness.renderer import Renderer
from sim_harness.runner import RunOptions, run_episode
from sim_harness.scene import scene_from_dict
from sim_harness.sim_perception import SimFrame, SimulatedPerception
from sim_harness.view_relevance import ViewRelevance
from tests.sim_helpers import box, perfect_preset, room_scene, small_cfg

QUIET = ["relevance.instance_sigma=0", "relevance.place_sigma=0", "relevance.frame_sigma=0"]
# A kitchen with a stove 3 m ahead; the second scene is the same floor with the rooms renamed.
KITCHEN = room_scene(
    [("kitchen", (-1.0, -2.0, 6.0, 2.0))],
    [box(1, "stove", 3.0, 0.6, 0.6, 0.6, 0.9)],
)


def _view(preset, cfg, doc, pose, goal, seed=0):
    scene = scene_from_dict(doc)
    fr = Renderer(scene, max_range=cfg.camera.max_depth_m + 5.0).render(
        intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera), pose
    )
    p = SimulatedPerception(preset, cfg, seed=seed)
    p.begin_subtask(_Sub(goal.category), scene)
    out = p.perceive(SimFrame(fr.rgb, fr.depth, 0.0, fr.instance, pose=pose), goal, detect=False)
    return fr, out.relevance


class _Sub:
    def __init__(self, category):
        self.category, self.index, self.instances, self.object_id = category, 0, (), None


def test_salience_and_affinity_by_hand():
    v = ViewRelevance(RelevanceModel(), 0, {}, None, None)
    assert v.salience(0.05, 4.0) == pytest.approx(0.5 * 0.5)  # half the full share, at the half distance
    assert v.salience(0.30, 0.0) == 1.0 and v.salience(0.10, 8.0) == pytest.approx(1 / 5)
    assert affinity.affinity("Refrigerator", "stove") == 0.75 == affinity.affinity("stove", "refrigerator")
    assert affinity.affinity("toilet", "toilet") == 1.0 and affinity.affinity("toilet", "sofa") == 0.0
    assert affinity.affinity("washbasin", "sink") == pytest.approx(0.9)  # a look-alike counts as CLIP would


def test_score_is_the_noisy_or_of_what_is_in_view_by_hand():
    cfg = small_cfg()
    pose = Pose2D(0.0, 0.0, 0.0)
    fr, rel = _view(perfect_preset(*QUIET), cfg, KITCHEN, pose, Goal("object", "refrigerator"))
    s = RelevanceModel().pixel_stride
    hit = (fr.depth > cfg.camera.min_depth_m) & (fr.depth < cfg.camera.max_depth_m)
    ids, z = fr.instance[::s, ::s][hit[::s, ::s]], fr.depth[::s, ::s][hit[::s, ::s]]
    share, dist = float(np.mean(ids == 1)), float(np.median(z[ids == 1]))
    assert 0.1 < share < 0.2 and 2.4 < dist < 3.3  # the stove's front face, about 2.7 m away: saturated
    expected = 0.2 + 0.7 * 0.75 * 1.0 / (1 + (dist / 4.0) ** 2)
    assert rel == pytest.approx(expected, abs=1e-9)
    _, bare = _view(perfect_preset(*QUIET), cfg, KITCHEN, pose, Goal("object", "toilet"))
    assert bare == pytest.approx(0.2)  # nothing in view goes with a toilet


def test_room_labels_do_not_change_relevance():
    """Same floor, rooms renamed: identical relevance with every error on; the room_oracle
    ablation (which reads them) differs, so the comparison can fail."""
    cfg = small_cfg()
    renamed = json.loads(json.dumps(KITCHEN))
    renamed["rooms"][0]["name"] = "bedroom"
    goal = Goal("object", "refrigerator")
    poses = [Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 0.5, 0.4), Pose2D(4.5, -1.0, 2.5), Pose2D(0.5, 1.5, -0.7)]
    clip = make_preset("sam3_like")
    for pose in poses:
        assert _view(clip, cfg, KITCHEN, pose, goal)[1] == _view(clip, cfg, renamed, pose, goal)[1]
    room = make_preset("sam3_like", ["relevance.noise_sigma=0", "relevance.room_accuracy=1"], "room_oracle")
    assert _view(room, cfg, KITCHEN, poses[0], goal)[1] != _view(room, cfg, renamed, poses[0], goal)[1]


def test_instance_and_place_errors_persist_and_have_their_spread():
    model = RelevanceModel()
    v = ViewRelevance(model, 7, {}, None, None)
    assert v.instance_bias(3, "bed") == v.instance_bias(3, "bed")
    assert ViewRelevance(model, 7, {}, None, None).instance_bias(3, "bed") == v.instance_bias(3, "bed")
    assert v.instance_bias(3, "bed") != v.instance_bias(4, "bed")
    assert v.place_bias(0.2, 0.3, "bed") == v.place_bias(0.9, 0.05, "bed")  # one 1 m cell
    assert v.place_bias(0.2, 0.3, "bed") != v.place_bias(1.2, 0.3, "bed")
    inst = np.array([v.instance_bias(k, "bed") for k in range(2000)])
    place = np.array([v.place_bias(float(k), 0.5, "bed") for k in range(2000)])
    # sample standard deviations of 2000 normals: within 5 % of sigma with probability > 0.99
    assert inst.std() == pytest.approx(model.instance_sigma, rel=0.05)
    assert place.std() == pytest.approx(model.place_sigma, rel=0.05)
    assert abs(inst.mean()) < 3 * model.instance_sigma / math.sqrt(2000)


def test_old_mode_name_gets_the_new_names():
    with pytest.raises(ValueError, match=r"got 'semantic' \(renamed: clip_like, or room_oracle"):
        RelevanceModel(mode="semantic")


class _Recording:
    """Perception that passes through and keeps every relevance it gave."""

    def __init__(self, inner):
        self.inner, self.values = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def perceive(self, frame, goal, detect):
        out = self.inner.perceive(frame, goal, detect)
        self.values.append(out.relevance)
        return out


def _run(scenes_dir, episode, preset):
    cfg = small_cfg()
    rec = _Recording(SimulatedPerception(preset, cfg, seed=11, objects=cfg.memory.enabled))
    opts = RunOptions(max_steps=25, perception=preset)
    log = run_episode(episode, BuiltinBackend(cfg, str(scenes_dir)), cfg, opts, perception=rec)
    return rec.values, list(log.paths[0])


def test_a_run_on_a_scene_with_other_room_labels_is_the_same_run(tmp_path):
    """The bundled first episode on its scene and on a copy whose room names are rotated: the same
    relevance at every step and the same path (clip_like); different under room_oracle."""
    ep = load_episodes(BUNDLED_EPISODES)[0]
    ep = dataclasses.replace(ep, subtasks=ep.subtasks[:2])
    stem = ep.scene_id.split("/")[-1].split(".")[0]
    src = BUNDLED_SCENES / f"{stem}.scene.json.gz"
    doc = json.loads(gzip.decompress(src.read_bytes()))
    names = [r["name"] for r in doc["rooms"]]
    assert len(set(names)) > 1
    for r, name in zip(doc["rooms"], names[1:] + names[:1], strict=True):
        r["name"] = name
    other = tmp_path / "scenes"
    other.mkdir()
    (other / src.name).write_bytes(gzip.compress(json.dumps(doc).encode()))
    same = tmp_path / "same"
    same.mkdir()
    shutil.copyfile(src, same / src.name)
    clip = make_preset("sam3_like")
    a, b = _run(same, ep, clip), _run(other, ep, clip)
    assert len(a[0]) > 20 and a == b
    room = make_preset("sam3_like", [], "room_oracle")
    assert _run(same, ep, room)[0] != _run(other, ep, room)[0]
