"""Goals as a stream: the parser's accepted forms and its exact reasons for malformed goals, the
queue (preemption, caps, stale generations), goals files, and the goal part of checkpoints."""

from __future__ import annotations

import asyncio

import cv2
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from edge.runtime.clock import ManualClock
from edge.runtime.errors import EXIT_GOALS, GoalFileError
from edge.runtime.goals import GoalManager, ScriptedGoalSource, load_goal_script
from edge.runtime.interfaces import GoalError, GoalRequest, parse_goal
from tests.helpers import make_cfg
from tests.runtime_fakes import async_test


def test_accepted_forms():
    assert parse_goal("chair") == GoalRequest("object", "chair")
    assert parse_goal(b"  sofa ") == GoalRequest("object", "sofa")
    assert parse_goal('{"object": "bed", "id": 7, "max_steps": 20}', "ros").goal_id == "7"
    assert parse_goal("object: tv\nmax_wall_s: 60").max_wall_s == 60.0
    d = parse_goal({"description": "  the red chair by the window "})
    assert (d.kind, d.name, d.text) == (
        "description",
        "the red chair by the window",
        "the red chair by the window",
    )
    d = parse_goal({"description": "the red chair", "name": "chair", "preempt": True})
    assert d.name == "chair" and d.preempt
    img = np.zeros((32, 48, 3), np.uint8)
    g = parse_goal({"image": img, "name": "mug"}).to_goal()
    assert g.modality == "image" and g.image is img and g.category == "mug"
    assert parse_goal({"image": img}).name == "object"


def test_image_goal_file_is_loaded_as_rgb_relative_to_the_goals_file(tmp_path):
    bgr = np.zeros((20, 30, 3), np.uint8)
    bgr[..., 2] = 255  # red in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "red.png"), bgr)
    req = parse_goal({"image": "red.png", "name": "apple"}, "f#0", base_dir=tmp_path)
    assert req.image.shape == (20, 30, 3) and req.image[0, 0].tolist() == [255, 0, 0]
    assert req.image_path == str(tmp_path / "red.png")
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(GoalError, match="is not a readable image"):
        parse_goal({"image": str(tmp_path / "junk.png")})


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        ("", "empty goal"),
        ("   ", "empty goal"),
        (b"\xff\xfe", "goal is not UTF-8 text (invalid start byte)"),
        ('{"object": ', "goal is not valid JSON (Expecting value at column 11)"),
        ("object: [unclosed", "goal is not valid YAML (while parsing a flow sequence)"),
        (42, "a goal must be a name or a mapping, got int"),
        (["chair"], "a goal must be a name or a mapping, got list"),
        ({}, "a goal needs exactly one of 'object', 'description', 'image'"),
        ({"name": "chair"}, "a goal needs exactly one of 'object', 'description', 'image'"),
        (
            {"object": "a", "description": "b"},
            "a goal needs exactly one of 'object', 'description', 'image' (got object, description)",
        ),
        (
            {"object": "chair", "colour": "red"},
            "unknown goal key(s) colour; allowed: description, id, image, max_steps, max_wall_s, name, "
            "object, preempt",
        ),
        ({"object": None}, "'object' must be a non-empty object name, got None"),
        ({"object": "chair", "name": "sofa"}, "'object' 'chair' and 'name' 'sofa' disagree"),
        ({"description": ""}, "'description' must be a non-empty sentence, got ''"),
        ({"description": "x", "name": ""}, "goal 'name' must be non-empty text, got ''"),
        ({"image": 5}, "'image' must be a file path or an RGB array, got 5"),
        (
            {"image": np.zeros((32, 32), np.uint8)},
            "an image goal must be HxWx3 uint8 RGB, got uint8 (32, 32)",
        ),
        (
            {"image": np.zeros((32, 32, 3), np.float32)},
            "an image goal must be HxWx3 uint8 RGB, got float32 (32, 32, 3)",
        ),
        ({"image": np.zeros((8, 64, 3), np.uint8)}, "image goal is 64x8; at least 16 px a side"),
        ({"image": "/no/such.png"}, "image goal file '/no/such.png' does not exist"),
        ({"image": "~no_such_user_x/a.png"}, "image goal path '~no_such_user_x/a.png': no home directory"),
        ({"object": "chair", "max_steps": 0}, "goal 'max_steps' must be a positive integer, got 0"),
        ({"object": "chair", "max_steps": 2.5}, "goal 'max_steps' must be a positive integer, got 2.5"),
        ({"object": "chair", "max_steps": True}, "goal 'max_steps' must be a positive integer, got True"),
        (
            {"object": "chair", "max_wall_s": -1},
            "goal 'max_wall_s' must be a positive number of seconds, got -1",
        ),
        (
            {"object": "chair", "max_wall_s": float("nan")},
            "goal 'max_wall_s' must be a positive number of seconds, got nan",
        ),
        ({"object": "chair", "preempt": "yes"}, "goal 'preempt' must be true or false, got 'yes'"),
        ({"object": "chair", "id": [1]}, "goal 'id' must be text or an integer, got [1]"),
    ],
)
def test_malformed_goals_name_the_reason(raw, reason):
    with pytest.raises(GoalError) as info:
        parse_goal(raw, "ros:/goal")
    assert info.value.reason.startswith(reason), info.value.reason
    assert str(info.value).startswith("ros:/goal: ")


@settings(max_examples=150, deadline=None)
@given(
    st.one_of(
        st.text(max_size=40),
        st.binary(max_size=20),
        st.integers(),
        st.dictionaries(
            st.sampled_from(["object", "description", "image", "name", "id", "max_steps", "x"]),
            st.one_of(st.none(), st.text(max_size=8), st.integers(-3, 3), st.floats(), st.booleans()),
            max_size=4,
        ),
    )
)
@example({"image": "~0"})  # a user "0" that does not exist: pathlib's RuntimeError, now a GoalError
def test_anything_either_parses_to_a_startable_goal_or_raises_goal_error(raw):
    try:
        req = parse_goal(raw)
    except GoalError as exc:
        assert exc.reason
        return
    goal = req.to_goal()  # a parsed goal always starts
    assert goal.category.strip() and goal.modality == req.kind


def manager(**over):
    events = []
    cfg = make_cfg("go1", **over)
    return GoalManager(cfg, events.append, ManualClock()), events


def test_queue_preempt_and_stale_generations():
    m, events = manager()
    m.submit("chair")
    m.submit("bed")
    assert m.current.request.name == "chair" and [r.name for r in m.queue] == ["bed"]
    first = m.current.gen
    m.finish(first + 5, "stopped")  # another goal's generation: ignored
    assert m.current.gen == first
    m.finish(first, "stopped")
    assert m.current.request.name == "bed" and m.current.gen == first + 1
    m.submit({"object": "sink", "preempt": True})
    assert m.current.request.name == "sink" and not m.queue
    assert [(e.kind, e.request.name, e.reason) for e in events if e.kind == "finished"] == [
        ("finished", "chair", "stopped"),
        ("finished", "bed", "preempted"),
    ]
    m.finish(m.current.gen, "budget_exhausted:step_budget")
    assert m.current is None and m.finished == 3


def test_full_queue_rejects_with_the_limit():
    m, events = manager(**{"runtime.goal_queue": 2})
    for name in ("a", "b", "c"):
        m.submit(name)
    with pytest.raises(GoalError, match=r"goal queue is full \(2 waiting\)"):
        m.submit("d")
    assert events[-1].kind == "rejected" and events[-1].raw == "d"
    m.submit({"object": "e", "preempt": True})  # a preempting goal always gets in
    assert m.current.request.name == "e"


def test_goal_state_roundtrip_keeps_order_images_and_spent_budget():
    m, _ = manager()
    img = np.full((20, 20, 3), 7, np.uint8)
    m.submit({"object": "chair", "max_steps": 100, "max_wall_s": 50})
    m.submit({"image": img, "name": "mug", "id": "m"})
    m.submit({"description": "the blue sofa", "name": "sofa"})
    meta, arrays = m.export_state((m.current.gen, 30, 12.5))
    n, _ = manager()
    n.import_state(meta, arrays)
    assert n.current.request.name == "chair"
    assert n.current.budget(n.cfg) == (70, 37.5)
    q = list(n.queue)
    assert [r.kind for r in q] == ["image", "description"]
    assert np.array_equal(q[0].image, img) and q[0].goal_id == "m" and q[1].text == "the blue sofa"
    # a goal the profile caps (go1: 300 actions, 600 s) keeps what is left of the profile's caps
    k, _ = manager()
    k.submit("tv")
    meta, arrays = k.export_state((k.current.gen, 290, 599.0))
    j, _ = manager()
    j.import_state(meta, arrays)
    assert j.current.budget(j.cfg) == (10, pytest.approx(1.0))


def test_goals_file_structure_errors_are_goal_file_errors(tmp_path):
    p = tmp_path / "g.yaml"
    with pytest.raises(GoalFileError, match="No such file or directory") as info:
        load_goal_script(p)
    assert info.value.exit_code == EXIT_GOALS
    p.write_text("goals: [chair\n")
    with pytest.raises(GoalFileError, match="is not valid YAML"):
        load_goal_script(p)
    p.write_text("chair: 3\n")
    with pytest.raises(GoalFileError, match=r"expected a list of goals \(or 'goals:' holding one\)"):
        load_goal_script(p)
    p.write_text("- object: chair\n  at_s: -1\n")
    with pytest.raises(GoalFileError, match="goal 0: at_s must be seconds >= 0, got -1"):
        load_goal_script(p)


@async_test
async def test_scripted_goals_arrive_at_their_times(tmp_path):
    p = tmp_path / "goals.yaml"
    p.write_text("goals:\n  - object: chair\n  - {object: bed, at_s: 2.0}\n  - {object: '', at_s: 1.0}\n")
    clock = ManualClock(10.0)
    src = ScriptedGoalSource(p, clock)
    got = []

    async def consume():
        async for raw in src.goals():
            got.append((clock.now(), raw))

    task = asyncio.create_task(consume())
    for k in range(1, 31):
        for _ in range(4):
            await asyncio.sleep(0)
        clock.set(round(10.0 + 0.1 * k, 9))
    await task
    assert [(round(t, 6), r["object"]) for t, r in got] == [(10.0, "chair"), (11.0, ""), (12.0, "bed")]
