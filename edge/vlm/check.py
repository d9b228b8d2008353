"""``edge vlm check``: run the chain once against a server and report each stage, or say what failed."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.frontiers import Frontier
from edge.decision.goals import Goal
from edge.decision.judge import JudgeRequest
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.vlm.judge import VLMJudge

KIND_TEXT = {"unreachable": "unreachable", "timeout": "timeout", "late": "timeout", "tls": "TLS failure"}


def sample_request(cfg: EdgeConfig, rgb: np.ndarray, goal: Goal) -> JudgeRequest:
    """A fixed decision: three frontiers ahead-left, ahead and ahead-right of the robot."""
    grid = GridSpec.from_config(cfg.map)
    r0, c0 = (int(v) for v in grid.world_to_cell(0.0, 0.0))
    occ = np.full(grid.shape, -1, np.int8)
    occ[r0 - 40 : r0 + 40, c0 - 10 : c0 + 50] = 0
    cells = [(r0 + 30, c0 + 50), (r0, c0 + 50), (r0 - 30, c0 + 50)]
    frontiers = tuple(Frontier(c, 20, 0.5, 0.5, 50.0) for c in cells)
    xs, ys = grid.cell_to_world([c[0] for c in cells], [c[1] for c in cells])
    return JudgeRequest(
        1,
        0,
        0,
        goal,
        Pose2D(0.0, 0.0, 0.0),
        frontiers,
        tuple(zip(map(float, xs), map(float, ys), strict=True)),
        rgb,
        0,
        cfg.nav.max_steps,
        occ,
        grid,
        (intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera)),
        (),
    )


def run_check(
    cfg: EdgeConfig, url: str, model: str | None, image: str | None, goal_text: str
) -> tuple[int, list[str], str]:
    """(exit code, report lines, one-line failure)."""
    v = dataclasses.replace(
        cfg.vlm,
        enabled=True,
        base_url=url,
        model=model or cfg.vlm.model,
        max_retries=0,
        decision_budget_s=max(cfg.vlm.timeout_s, 1.0) * 2,
    )
    cfg = dataclasses.replace(cfg, vlm=v)
    if image:
        bgr = cv2.imread(image)
        if bgr is None:
            return 2, [], f"vlm check failed: cannot read image {image}"
        rgb = bgr[..., ::-1].copy()
    else:
        rgb = np.full((cfg.camera.height, cfg.camera.width, 3), 128, np.uint8)
    judge = VLMJudge(cfg)
    try:
        req = sample_request(cfg, rgb, Goal("object", goal_text))
        result = judge.run_chain(req, judge.clock() + v.decision_budget_s)
    finally:
        judge.close()
    lines = []
    for st in judge.stages:
        lat = result.latency_s.get(st)
        ans = result.answers.get(st, result.failures.get(st, "late" if st in result.late else "?"))
        src = result.sources.get(st, "")
        lines.append(f"{st:9s} {'-' if lat is None else f'{lat * 1000:8.1f} ms'}  {ans!r} {src}".rstrip())
    failed = {st: k for st, k in result.failures.items()}
    failed.update({st: "late" for st in result.late})
    if failed:
        kind = next(iter(failed.values()))
        what = KIND_TEXT.get(kind, "bad response")
        return 1, lines, f"vlm check failed: {what} ({', '.join(f'{s}: {k}' for s, k in failed.items())})"
    if any(src == "text" for st, src in result.sources.items() if st != "caption"):
        return 1, lines, "vlm check failed: no logprobs (answers parsed from text)"
    return 0, lines, ""


def main_check(cfg: EdgeConfig, url: str, model: str | None, image: str | None, goal: str) -> int:
    import logging
    import sys

    logging.getLogger("edge.vlm").setLevel(logging.ERROR)  # the one-line verdict says it all
    code, lines, failure = run_check(cfg, url, model, image, goal)
    for line in lines:
        print(line)
    if failure:
        print(failure, file=sys.stderr)
    return code
