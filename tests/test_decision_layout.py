"""The agent's layout (issue 23): a short loop over policies in their own modules. The policies
import (at run time) from geometry, mapping and decision only, in one direction (no cycles among
the decision modules); no module under edge/ exceeds 700 lines but the one another change owns;
no policy keeps mutable state on its class (it would leak between agents and episodes)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DECISION = ROOT / "edge" / "decision"
POLICIES = ("state", "marks", "motion", "questions", "late", "pursuit", "exploration", "stopping", "recovery")
# edge.deferred: the lazily read frame field (a numpy-only leaf) the observation carries
ALLOWED = ("edge.geometry", "edge.mapping", "edge.decision", "edge.deferred")


def _runtime_imports(path: Path) -> set[str]:
    """The edge.* modules ``path`` imports at run time (not under ``if TYPE_CHECKING``)."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            continue
        for n in ast.walk(node):
            if isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("edge"):
                out.add(n.module)
            elif isinstance(n, ast.Import):
                out.update(a.name for a in n.names if a.name.startswith("edge"))
    return out


@pytest.mark.parametrize("name", POLICIES)
def test_policies_import_geometry_mapping_and_decision_only(name):
    imports = _runtime_imports(DECISION / f"{name}.py")
    assert all(m.startswith(ALLOWED) for m in imports), sorted(imports)


def test_no_import_cycle_among_the_decision_modules():
    graph = {
        p.stem: {m.rsplit(".", 1)[1] for m in _runtime_imports(p) if m.startswith("edge.decision.")}
        for p in DECISION.glob("*.py")
        if p.stem != "__init__"
    }
    done: set[str] = set()

    def visit(node, path):
        assert node not in path, " -> ".join([*path, node])
        if node in done:
            return
        for nxt in graph.get(node, ()):
            visit(nxt, [*path, node])
        done.add(node)

    for node in graph:
        visit(node, [])


def test_the_agent_is_short_and_no_module_is_long():
    assert len((DECISION / "agent.py").read_text().splitlines()) <= 300
    long = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "edge").rglob("*.py")
        if len(p.read_text().splitlines()) > 700
    ]
    assert long == []


@pytest.mark.parametrize("name", [*POLICIES, "agent"])
def test_no_mutable_state_at_class_level(name):
    tree = ast.parse((DECISION / f"{name}.py").read_text())
    for cls in (n for n in tree.body if isinstance(n, ast.ClassDef)):
        for stmt in cls.body:
            value = stmt.value if isinstance(stmt, (ast.Assign, ast.AnnAssign)) else None
            if _per_instance(value):
                continue
            assert not isinstance(value, (ast.List, ast.Dict, ast.Set, ast.Call)), (cls.name, ast.dump(stmt))


def _per_instance(value) -> bool:
    """``dataclasses.field(default_factory=...)``: a fresh value for every instance; an
    ``edge.deferred.Deferred()`` descriptor keeps its value in the instance's own ``__dict__``."""
    if not isinstance(value, ast.Call):
        return False
    name = getattr(value.func, "attr", getattr(value.func, "id", None))
    return name == "Deferred" or (name == "field" and any(k.arg == "default_factory" for k in value.keywords))
