"""The ``explain`` subcommand: print every failure's funnel; ``--out DIR``: ``explain.md`` and pictures.

Kept apart from ``cli.py`` so that file only registers it (``add_parser``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim_harness.explain import ExplainError, RunExplained, explain_run
from sim_harness.explain_report import markdown, text_report


def add_parser(sub) -> None:
    """Register ``explain`` on the ``python -m sim_harness`` subparsers."""
    e = sub.add_parser("explain", help="why each failed subtask of a run failed (its funnel), from the logs")
    e.add_argument("run_dir", metavar="RUN_DIR", help="a directory written by 'run --out'")
    e.add_argument("--out", default=None, help="write explain.md and one picture per failure here")
    e.add_argument(
        "--scenes", default=None, help="scene bundles for the pictures (default: the run's, from run.json)"
    )
    e.set_defaults(func=cmd_explain)


def cmd_explain(args: argparse.Namespace) -> int:
    try:
        rx = explain_run(Path(args.run_dir))
    except ExplainError as exc:
        print(f"sim_harness explain: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text_report(rx))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        pictures = write_pictures(rx, out, args.scenes)
        (out / "explain.md").write_text(markdown(rx, pictures), encoding="utf-8")
        print(f"wrote {out / 'explain.md'} and {len(pictures)} pictures")
    return 0


def write_pictures(rx: RunExplained, out: Path, scenes_dir: str | None = None) -> dict[int, str]:
    """One PNG per failure whose scene bundle can be found (builtin scenes); failure index -> path
    relative to ``out``. A scene that cannot be read costs its pictures, with a note on stderr."""
    from sim_harness.explain_viz import failure_picture
    from sim_harness.scene import SceneError, find_scene, load_scene

    scenes_dir = scenes_dir or rx.run.get("scenes")
    if not scenes_dir or rx.run.get("backend", "builtin") != "builtin":
        print("sim_harness explain: no builtin scenes for this run: no pictures", file=sys.stderr)
        return {}
    scenes: dict[str, object] = {}
    pictures: dict[int, str] = {}
    for k, f in enumerate(rx.failures):
        sid = f.outcome.scene_id
        if sid not in scenes:
            try:
                scenes[sid] = load_scene(find_scene(scenes_dir, sid))
            except SceneError as exc:
                print(f"sim_harness explain: {exc}: no pictures of it", file=sys.stderr)
                scenes[sid] = None
        if scenes[sid] is None or f.funnel is None:
            continue
        name = f"pictures/{Path(sid).name.split('.')[0]}_ep{f.outcome.episode_id}_st{f.position}.png"
        failure_picture(scenes[sid], f, out / name)
        pictures[k] = name
    return pictures
