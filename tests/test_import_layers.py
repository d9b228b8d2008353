"""The import layers (issue 23), read from the source with ``ast``: every ``import`` and ``from``
statement (function-local ones and those under ``if TYPE_CHECKING`` too, and
``importlib.import_module`` of a constant name) in edge/, sim_harness/, calibration/, bench/,
scripts/ and models/.

- edge never imports the harness, the field tools, the benchmarks, the scripts or the export
  tooling: the robot package runs without them (``edge run --source sim`` reaches the harness
  through an entry point, tests/test_source_drivers.py).
- Each module imports from its own layer or a lower one: config, geometry <- mapping <- decision
  <- perception, vlm, team <- runtime, ros, service (demo, the command line) <- sim_harness,
  calibration, bench, scripts. models (export tooling) may import edge.perception and below.
  A justified exception is listed in ``EXCEPTIONS`` with its reason; there is none today.
- Inside sim_harness and calibration, imports go one way: argument parsing on top, the
  orchestration below it, one episode (one run reader) below that (``TIERS``).
- No import cycle: among the modules of each package, nor across them.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("edge", "sim_harness", "calibration", "bench", "scripts", "models")
TOOLS = ("sim_harness", "calibration", "bench", "scripts", "models")  # what edge never imports

RANKS = {
    "edge": 0,  # the package itself (its version); a subpackage not listed here fails the test
    "edge.config": 0,
    "edge.geometry": 0,
    "edge.deferred": 0,  # a frame field read lazily (numpy only): the frame types of every layer use it
    "edge.mapping": 1,
    "edge.decision": 2,
    "edge.perception": 3,
    "edge.vlm": 3,
    "edge.team": 3,
    "models": 3,  # the export tooling: edge.perception and below (edge never imports it)
    "edge.runtime": 4,
    "edge.ros": 4,
    "edge.service": 4,
    "edge.demo": 4,
    "edge.cli": 4,
    "edge.__main__": 4,
    "sim_harness": 5,
    "calibration": 5,
    "bench": 5,
    "scripts": 5,
}

# (importing module, imported layer as named in RANKS): the one-line reason it may go upwards.
EXCEPTIONS: dict[tuple[str, str], str] = {}

# Within one package: a module imports from its own tier or a lower one (unlisted modules: tier 0).
TIERS = {
    "sim_harness": {
        # argument parsing: the harness's command line, a --distributed robot's, edge run --source sim's
        "sim_harness.__main__": 2,
        "sim_harness.cli": 2,
        "sim_harness.robot_process": 2,
        "sim_harness.edge_run": 2,
        "sim_harness.explain_cli": 2,
        # orchestration: the serial run, the workers, shards and merge, the distributed team
        "sim_harness.serial": 1,
        "sim_harness.parallel": 1,
        "sim_harness.merge": 1,
        "sim_harness.distributed": 1,
    },
    "calibration": {
        "calibration.gate": 2,  # the command line
        "calibration.runs": 1,  # picks among the run types (readers.py, mcap_run.py)
    },
}


def modules(root: Path) -> dict[str, Path]:
    """Every module of the packages under ``root``, by dotted name."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> list[tuple[str, int]]:
    """(project module, line) for every import in ``path`` that names one of ``known``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    named = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            named += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join([*parts[: len(parts) - node.level + 1], *filter(None, [node.module])])
            named += [(f"{base}.{a.name}", node.lineno) for a in node.names]
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            named.append((node.args[0].value, node.lineno))
    out = []
    for target, line in named:
        while target not in known and "." in target:  # ``from pkg import name``: the module or pkg
            target = target.rpartition(".")[0]
        if target in known:
            out.append((target, line))
    return out


def graph(root: Path) -> dict[str, list[tuple[str, int]]]:
    known = modules(root)
    return {name: imports(name, path, known) for name, path in known.items()}


def layer(name: str) -> str | None:
    """The RANKS key ``name`` belongs to (its longest prefix; ``edge`` itself only by name)."""
    keys = [k for k in RANKS if name == k or (k != "edge" and name.startswith(k + "."))]
    return max(keys, key=len) if keys else None


def violations(edges: dict[str, list[tuple[str, int]]], exceptions: dict) -> list[str]:
    """Each import that goes to a higher layer, or from edge to the tools, as one line."""
    out = []
    for name, targets in edges.items():
        mine = layer(name)
        if mine is None:
            out.append(f"{name}: its layer is not in RANKS")
            continue
        for target, line in targets:
            theirs = layer(target)
            if name.startswith("edge") and target.split(".")[0] in TOOLS:
                out.append(f"{name}:{line} imports {target}: edge never imports {target.split('.')[0]}")
            elif theirs is not None and RANKS[theirs] > RANKS[mine] and (name, theirs) not in exceptions:
                out.append(f"{name}:{line} imports {target}: layer {RANKS[theirs]} above {RANKS[mine]}")
    return out


def tier_violations(edges: dict[str, list[tuple[str, int]]], tiers: dict[str, dict[str, int]]) -> list[str]:
    out = []
    for pkg, tier in tiers.items():
        for name, targets in edges.items():
            if name.split(".")[0] != pkg:
                continue
            for target, line in targets:
                if target.split(".")[0] == pkg and tier.get(target, 0) > tier.get(name, 0):
                    out.append(f"{name}:{line} imports {target}, a module above it")
    return out


def cycles(edges: dict[str, list[tuple[str, int]]], scope: str | None = None) -> list[str]:
    """One line per import cycle found (``a -> b -> a``), among the modules of ``scope`` (a package;
    None: all of them)."""

    def inside(m: str) -> bool:
        return scope is None or m.split(".")[0] == scope

    nxt = {m: sorted({t for t, _ in ts if inside(t) and t != m}) for m, ts in edges.items() if inside(m)}
    found, done = [], set()

    def visit(node: str, path: list[str]) -> None:
        if node in path:
            found.append(" -> ".join([*path[path.index(node) :], node]))
            return
        if node in done:
            return
        for t in nxt.get(node, ()):
            visit(t, [*path, node])
        done.add(node)

    for m in sorted(nxt):
        visit(m, [])
    return found


EDGES = graph(ROOT)


def test_edge_never_imports_the_simulator_or_the_tools():
    bad = [
        f"{name}:{line} imports {target}"
        for name, targets in EDGES.items()
        if name.split(".")[0] == "edge"
        for target, line in targets
        if target.split(".")[0] in TOOLS
    ]
    assert bad == []


def test_every_import_goes_to_its_own_layer_or_a_lower_one():
    assert violations(EDGES, EXCEPTIONS) == []


def test_the_listed_exceptions_are_used_and_never_let_edge_import_the_tools():
    for (name, theirs), reason in EXCEPTIONS.items():
        assert reason.strip() and "\n" not in reason, (name, theirs)
        assert not (name.startswith("edge") and theirs.split(".")[0] in TOOLS), (name, theirs)
        assert any(layer(t) == theirs for t, _ in EDGES.get(name, ())), f"unused exception {name} -> {theirs}"


def test_the_harness_and_the_calibration_tools_import_one_way():
    assert tier_violations(EDGES, TIERS) == []


@pytest.mark.parametrize("scope", ["edge", "sim_harness", "calibration", None])
def test_no_import_cycle(scope):
    assert cycles(EDGES, scope) == []


def test_the_checks_catch_what_they_forbid(tmp_path):
    """Planted: mapping importing the runtime, a function-local import of the harness in edge, a
    relative import that closes a cycle, a harness episode module importing the command line."""
    files = {
        "edge/__init__.py": "",
        "edge/mapping/__init__.py": "",
        "edge/mapping/a.py": "from edge.runtime import app\n",
        "edge/runtime/__init__.py": "",
        "edge/runtime/app.py": "def f():\n    from sim_harness.runner import run_episode\n",
        "edge/runtime/b.py": "from . import c\n",
        "edge/runtime/c.py": "import edge.runtime.b\n",
        "sim_harness/__init__.py": "",
        "sim_harness/cli.py": "",
        "sim_harness/runner.py": "import importlib\nimportlib.import_module('sim_harness.cli')\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    edges = graph(tmp_path)
    assert violations(edges, {}) == [
        "edge.mapping.a:1 imports edge.runtime.app: layer 4 above 1",
        "edge.runtime.app:2 imports sim_harness.runner: edge never imports sim_harness",
    ]
    assert violations(edges, {("edge.mapping.a", "edge.runtime"): "a reason"}) == [
        "edge.runtime.app:2 imports sim_harness.runner: edge never imports sim_harness"
    ]
    assert cycles(edges, "edge") == ["edge.runtime.b -> edge.runtime.c -> edge.runtime.b"]
    assert tier_violations(edges, TIERS) == [
        "sim_harness.runner:2 imports sim_harness.cli, a module above it"
    ]
