"""Mutation score of the core with mutmut: one JSON line ``{"killed": K, "survived": S, "score": K/(K+S)}``.

mutmut works on a copy of the project (``out/mutation/work``) configured for the modules asked for, so
the worktree never holds ``mutants/`` and the module list is an argument, not a fixed setting:

    python scripts/mutation.py edge/decision/allocator.py sim_harness/episodes.py
    python scripts/mutation.py --resume ...      # keep earlier results: finish what is unchecked,
                                                 # re-check the survivors (after adding tests)

Modules run one at a time (chunks) under ``nice``; each mutant runs only the selected tests that
executed its function. Killed counts timeouts and crashes (the tests did not pass); survived counts
mutants no test covered and those that only finished suspiciously slowly. The survivors' diffs go to
``out/mutation/survivors.txt``; a progress line per module goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAPPING = [
    "edge/mapping/tiles.py",
    "edge/mapping/frame.py",
    "edge/mapping/occupancy.py",
    "edge/mapping/value_map.py",
    "edge/mapping/goal_projector.py",
    "edge/mapping/mapper.py",
    "edge/mapping/peer.py",
]
# The core of issue 14: everything ``make mutation`` measures when no module is named.
DEFAULT_MODULES = [
    *MAPPING,
    "edge/decision/allocator.py",
    "edge/decision/scoring.py",
    "edge/decision/stop_gate.py",
    "sim_harness/metrics.py",
    "sim_harness/episodes.py",
    "sim_harness/recording.py",
]
# The fast tests that exercise each module (prefix match); --tests replaces the whole selection.
TESTS_FOR = {
    "edge/decision/allocator.py": ["tests/test_frontiers_scoring_allocation.py"],
    "edge/decision/scoring.py": ["tests/test_frontiers_scoring_allocation.py"],
    "edge/decision/stop_gate.py": ["tests/test_stop_gate.py"],
    "sim_harness/episodes.py": [
        "tests/test_episodes_loader.py",
        "tests/test_sim_episodes_metrics.py::test_goat_layout_quirks",
        "tests/test_sim_episodes_metrics.py::test_exactly_55_words_is_kept",
        "tests/test_sim_episodes_metrics.py::test_bad_episode_files_name_file_and_field",
        "tests/test_sim_episodes_metrics.py::test_unreadable_files",
    ],
    "sim_harness/recording.py": ["tests/test_recording.py"],
    "sim_harness/metrics.py": [
        "tests/test_sim_episodes_metrics.py",
        "tests/test_sim_metrics.py",
        "tests/test_metrics_branches.py",
    ],
    "edge/mapping/": [
        "tests/test_tiles.py",
        "tests/test_occupancy.py",
        "tests/test_value_map.py",
        "tests/test_goal_projector.py",
        "tests/test_mapper.py",
        "tests/test_geometry.py",
        "tests/test_checkpoint.py",
        "tests/test_team_link.py",
        "tests/test_mapping_cells.py",
        "tests/test_projector_numbers.py",
        "tests/test_tile_store_cells.py",
        "tests/test_mapper_state.py",
        "tests/test_frame_visibility.py",
    ],
}


# Selected tests that cannot check a mutant, deselected in every run (node id: why).
NOT_UNDER_MUTMUT = {
    # A timing benchmark run as a subprocess: mutmut's copy of the tree (mutants/) holds only the
    # source paths and tests/, not bench/, and its assertions are on speed ratios, not on maps.
    "tests/test_mapper.py::test_mapping_bench_prints_its_json_line": "benchmark subprocess",
}


def default_tests(modules: list[str]) -> list[str]:
    tests = [t for m in modules for prefix, ts in TESTS_FOR.items() if m.startswith(prefix) for t in ts]
    return list(dict.fromkeys(tests)) or ["tests"]


# Address space of mutmut and its mutant children: a mutant that loops allocating (e.g. a span
# counter that never advances) fails with MemoryError, counted killed, instead of filling the machine.
MEMORY_CAP = 6 << 30


def _cap_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


KILLED = {"killed", "timeout", "segfault", "caught by type check"}
SURVIVED = {"survived", "no tests", "suspicious"}


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


def pytest_args() -> list[str]:
    args = ["-p", "no:cacheprovider"]
    for test in NOT_UNDER_MUTMUT:
        args += ["--deselect", test]
    return args


def prepare(work: Path, modules: list[str], tests: list[str], resume: bool) -> None:
    """A copy of the tracked and unignored files (mtimes kept, so mutmut sees what changed)."""
    if work.exists() and not resume:
        shutil.rmtree(work)
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout.split(b"\0")
    for raw in filter(None, files):
        rel = Path(raw.decode())
        src, dst = ROOT / rel, work / rel
        if not src.is_file():
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)
    sources = sorted({m.split("/")[0] for m in modules})
    config = (
        "\n[tool.mutmut]\n"
        f"source_paths = {_toml_list(sources)}\n"
        f"only_mutate = {_toml_list(modules)}\n"
        f"pytest_add_cli_args_test_selection = {_toml_list(tests)}\n"
        f"pytest_add_cli_args = {_toml_list(pytest_args())}\n"
    )
    with (work / "pyproject.toml").open("a", encoding="utf-8") as f:
        f.write(config)


def module_name(path: str) -> str:
    return path.removesuffix(".py").replace("/", ".")


def statuses(work: Path, module: str) -> dict[str, str]:
    """mutant name -> mutmut status, from mutmut's own records of one module."""
    meta = work / "mutants" / (module + ".meta")
    if not meta.is_file():
        return {}
    from mutmut.stats import status_by_exit_code

    codes = json.loads(meta.read_text())["exit_code_by_key"]
    return {name: status_by_exit_code[code] for name, code in codes.items()}


def run_module(work: Path, module: str, children: int, names: list[str] | None = None) -> None:
    """All of a module's mutants, or only ``names`` (mutmut re-checks mutants it is given by name)."""
    targets = [module_name(module) + ".*"] if names is None else names
    cmd = [
        "nice",
        "-n",
        "15",
        sys.executable,
        "-m",
        "mutmut",
        "run",
        "--max-children",
        str(children),
        *targets,
    ]
    log = (work.parent / "mutmut.log").open("a", encoding="utf-8")
    log.write(f"\n=== {' '.join(cmd[:9])} ({len(targets)} targets)\n")
    log.flush()
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run(
        cmd, cwd=work, stdout=log, stderr=subprocess.STDOUT, env=env, preexec_fn=_cap_memory
    )
    if proc.returncode != 0:
        sys.exit(f"mutation: mutmut failed on {module} (exit {proc.returncode}); see {log.name}")


def survivors_report(work: Path, names: list[str]) -> str:
    out = []
    for name in names:
        shown = subprocess.run(
            [sys.executable, "-m", "mutmut", "show", name], cwd=work, capture_output=True, text=True
        )
        out.append(f"### {name}\n{shown.stdout.strip()}\n")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("modules", nargs="*", default=DEFAULT_MODULES, help="source files to mutate")
    p.add_argument("--tests", nargs="+", default=None, help="test files mutants are checked with")
    p.add_argument("--out", default=str(ROOT / "out" / "mutation"))
    p.add_argument("--children", type=int, default=max(1, (os.cpu_count() or 2) // 2))
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep earlier results; run what is unchecked, re-check survivors",
    )
    args = p.parse_args(argv)
    for m in args.modules:
        if not (ROOT / m).is_file() or not m.endswith(".py"):
            p.error(f"not a Python source file of this project: {m}")
    out = Path(args.out)
    work = out / "work"
    out.mkdir(parents=True, exist_ok=True)
    tests = args.tests or default_tests(args.modules)
    prepare(work, args.modules, [t for t in tests if (ROOT / t.split("::")[0]).exists()], args.resume)
    killed = survived = 0
    survivors: list[str] = []
    if args.resume:  # first what is unchecked (new modules, functions changed since): mutmut's default
        run_module(work, "the unchecked mutants", args.children, [])
    for m in args.modules:
        st = statuses(work, m)
        if not args.resume:
            run_module(work, m, args.children)
        else:  # the survivors again, by name: tests may have been added since
            again = sorted(n for n, s in st.items() if s in SURVIVED)
            if again:
                run_module(work, m, args.children, again)
        st = statuses(work, m)
        k = sum(s in KILLED for s in st.values())
        s_names = sorted(n for n, s in st.items() if s in SURVIVED)
        unchecked = sum(s not in KILLED | SURVIVED for s in st.values())
        killed, survived = killed + k, survived + len(s_names)
        survivors += s_names
        note = f", {unchecked} unchecked" if unchecked else ""
        print(f"mutation: {m}: {k} killed, {len(s_names)} survived{note}", file=sys.stderr)
    (out / "survivors.txt").write_text(survivors_report(work, survivors))
    total = killed + survived
    print(
        json.dumps(
            {"killed": killed, "survived": survived, "score": round(killed / total, 4) if total else None}
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
