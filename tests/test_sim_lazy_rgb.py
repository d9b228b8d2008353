"""Colour only when something looks at it: the built-in renderer's lazy RGB (issue 26, section 1).

The field protocol (``edge.deferred``) evaluates a callable once at its first read; the renderer's
lazy frame casts the very pixels of the eager one; and a ``--vlm sim`` run with lazy colour writes
byte for byte what the eager run (``BuiltinBackend.eager_rgb``, the old behaviour) writes, showing
the judge the same images, while casting colour on a fraction of the steps.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest

from edge.config import load_profile
from edge.decision.questions import Questions
from edge.decision.state import Observation
from edge.deferred import Deferred, ImageSource, pending, raw
from edge.geometry.transforms import Pose2D
from edge.perception.interface import PerceptionInput
from sim_harness.backend import BuiltinBackend
from sim_harness.cli import main
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.renderer import Renderer


class _Counter:
    def __init__(self, value):
        self.calls, self.value = 0, value

    def __call__(self):
        self.calls += 1
        return self.value


def test_a_deferred_field_is_evaluated_once_at_its_first_read_and_handed_on_unevaluated():
    img = np.arange(12, dtype=np.uint8).reshape(2, 2, 3)
    src = _Counter(img)
    obs = Observation(depth=np.zeros((2, 2), np.float32), pose=Pose2D(0, 0, 0), stamp=0.0, rgb=src)
    inp = PerceptionInput(raw(obs, "rgb"), obs.depth, 0.0)
    assert src.calls == 0 and pending(obs, "rgb") and pending(inp, "rgb")
    assert raw(obs, "rgb") is src  # handed on as the callable, not its value
    assert obs.rgb is img and obs.rgb is img and src.calls == 1
    assert not pending(obs, "rgb") and pending(inp, "rgb")  # each holder keeps its own result
    assert inp.rgb is img and src.calls == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        obs.rgb = img
    plain = Observation(depth=obs.depth, pose=obs.pose, stamp=0.0)
    assert plain.rgb is None and not pending(plain, "rgb")
    assert Observation(obs.depth, obs.pose, 0.0, img).rgb is img  # positional, as before
    with pytest.raises(TypeError):
        PerceptionInput(depth=obs.depth, stamp=0.0)  # still required where it was

    @dataclasses.dataclass(frozen=True)
    class Plain:
        rgb: ImageSource = Deferred()  # noqa: RUF009 (the descriptor under test)

    assert [f.name for f in dataclasses.fields(Plain)] == ["rgb"]
    assert raw(Plain(src), "rgb") is src and raw(inp, "depth") is inp.depth


@pytest.fixture(scope="module")
def scene_backend():
    cfg = load_profile("sim_goat")
    backend = BuiltinBackend(cfg, str(BUNDLED_SCENES), rgb=True)
    backend.load(load_episodes(BUNDLED_EPISODES)[0], 1)
    return backend


def test_a_lazy_frame_casts_the_pixels_of_the_eager_one_only_when_read(scene_backend, monkeypatch):
    b = scene_backend
    r: Renderer = b.renderer
    assert b.stride == 4 and b.lazy_rgb  # sim_goat strides depth by 4; the sim models read no colour
    casts = []
    cast = Renderer._cast  # every cast; full-resolution ones have step 1
    monkeypatch.setattr(Renderer, "_cast", lambda self, *a: casts.append(a[3]) or cast(self, *a))
    colours = []
    for dx, dy, yaw in [(0.0, 0.0, 0.0), (0.7, -0.4, 1.3), (-0.5, 0.3, -2.6)]:
        p = b.pose(0)
        pose = Pose2D(p.x + dx, p.y + dy, p.yaw + yaw)
        eager = r.render(b.intr, b.mount, pose, b.stride, rgb=True)
        lazy = r.render(b.intr, b.mount, pose, b.stride, rgb=True, lazy=True)
        casts.clear()
        assert pending(lazy, "rgb")
        np.testing.assert_array_equal(lazy.depth, eager.depth)
        np.testing.assert_array_equal(lazy.instance, eager.instance)
        held = raw(lazy, "rgb")
        assert not held.cast and casts == []  # nothing cast colour yet
        assert lazy.rgb.dtype == np.uint8 and np.array_equal(lazy.rgb, eager.rgb)
        assert held.cast and casts == [1]
        obs = Observation(depth=lazy.depth, pose=pose, stamp=0.0, rgb=held)
        assert obs.rgb is lazy.rgb and casts == [1]  # a second holder reads the one cast
        colours.append(len(np.unique(eager.rgb.reshape(-1, 3), axis=0)))
    assert max(colours) > 5  # views of more than one wall face: a comparison that could fail


def _digest(a: np.ndarray | None) -> str | None:
    return None if a is None else hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _run(out: Path, eager: bool, monkeypatch) -> tuple[list, int]:
    """One ``--vlm sim`` run: (digest of each image the judge was shown, colour casts at full size)."""
    shown, casts = [], []
    request = Questions.request
    cast = Renderer._cast

    def spy_request(self, st, obs, *a, **k):
        req = request(self, st, obs, *a, **k)
        shown.append((req.decision_id, req.purpose, req.step, _digest(req.rgb)))
        return req

    def spy_cast(self, intr, mount, pose, step):
        if step == 1:
            casts.append(pose)
        return cast(self, intr, mount, pose, step)

    with monkeypatch.context() as m:
        m.setattr(BuiltinBackend, "eager_rgb", eager)
        m.setattr(Questions, "request", spy_request)
        m.setattr(Renderer, "_cast", spy_cast)
        args = ["run", "--limit", "1", "--max-steps", "40", "--vlm", "sim", "--out", str(out)]
        assert main(args) == 0
    return shown, len(casts)


def _files(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_a_vlm_run_with_lazy_colour_writes_byte_for_byte_what_the_eager_run_writes(tmp_path, monkeypatch):
    shown_eager, casts_eager = _run(tmp_path / "eager", True, monkeypatch)
    shown_lazy, casts_lazy = _run(tmp_path / "lazy", False, monkeypatch)
    files = _files(tmp_path / "eager")
    assert {"subtasks.csv", "metrics.json", "decisions.jsonl", "confirms.jsonl"} <= {str(f) for f in files}
    assert _files(tmp_path / "lazy") == files
    for f in files:
        assert (tmp_path / "lazy" / f).read_bytes() == (tmp_path / "eager" / f).read_bytes(), f
    # The judge saw the same images at the same questions, every one of them a real frame.
    assert shown_lazy == shown_eager and len(shown_eager) >= 5
    assert all(d is not None for *_, d in shown_eager)
    assert {p for _, p, _, _ in shown_eager} == {"explore", "confirm"}
    # Eager: one full-size colour cast per step (5 subtasks x up to 41 frames); lazy: one per frame
    # a question read (a confirm and a decision on one step share it), plus the image goals' photos.
    assert casts_eager >= 5 * 30
    assert casts_lazy <= len(shown_lazy) + 5 and casts_lazy < math.ceil(casts_eager / 4)


def test_the_runtime_path_hands_colour_on_unread(monkeypatch):
    """``edge run --source sim``: the frame's colour handle travels through CameraFrame, the
    pipeline's PerceptionInput and the Observation unevaluated; with nothing reading colour only
    the image goals' photos are cast, and the actions are those of the eager run."""
    from sim_harness.runner import RunOptions
    from sim_harness.runtime_source import run_episode
    from tests.runtime_fakes import Recorder as Events

    cfg = load_profile("sim_goat")
    ep = load_episodes(str(BUNDLED_EPISODES))[1]  # image, description and object subtasks
    n_image = sum(s.modality == "image" for s in ep.subtasks)
    cast = Renderer._cast
    runs = []
    for eager in (True, False):
        casts = []

        def spy(self, intr, mount, pose, step, casts=casts):
            casts.append(step == 1)  # a full-resolution (colour) cast
            return cast(self, intr, mount, pose, step)

        with monkeypatch.context() as m:
            m.setattr(BuiltinBackend, "eager_rgb", eager)
            m.setattr(Renderer, "_cast", spy)
            events = Events()
            log = run_episode(
                ep,
                BuiltinBackend(cfg, str(BUNDLED_SCENES), rgb=True),
                cfg,
                RunOptions(max_steps=6),
                events=[events],
            )
        runs.append((log.outcomes, [c.action for c in events.actions], sum(casts)))
    (out_e, act_e, casts_e), (out_l, act_l, casts_l) = runs
    assert out_l == out_e and act_l == act_e and len(act_e) >= 20
    # Eager: a cast per rendered frame (the source re-renders only when the pose changed).
    assert n_image >= 1 and casts_l == n_image and casts_e > n_image + len(act_e) // 2
