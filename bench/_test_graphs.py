"""The stand-in models of a benchmark run without full-size ones: the tests' graphs (the real
models' signatures with trivial compute), always labelled so that no timing of theirs passes for a
network's."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

TEST_GRAPHS = (
    "TEST GRAPHS (tests/perception_graphs.py: the real models' signatures with trivial compute; NOT "
    "full-size models: the timings are the chain's plumbing, not the networks)"
)


def say_missing(bench: str, manifest: Path) -> None:
    print(
        f"{bench}: no manifest at {manifest}: full-size models come from `python -m models.export` in the "
        "export venv (torch, ultralytics); running the tests' small graphs instead (NOT full-size)",
        file=sys.stderr,
    )


def test_graph_models(prefix: str) -> tuple[str, dict]:
    """(manifest of freshly built test graphs, the perception keys those graphs need)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from perception_fixtures import build_model_set, overrides

    manifest = build_model_set(Path(tempfile.mkdtemp(prefix=prefix)))
    need = {
        k.split(".")[1]: v
        for k, v in overrides().items()
        if k in ("perception.text_prompt", "perception.vocabulary")
    }
    return str(manifest), need
