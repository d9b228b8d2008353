"""The documentation (issue 23): README.md and docs/*.md say only what exists.

- Every relative link (and image) resolves to a file of the repository, and a ``#anchor`` names a
  heading of its target (GitHub's slugs).
- Every ``edge ...`` and ``python -m <this project's module> ...`` command shown in code (fenced
  blocks and inline code) exists: ``<command> --help`` exits 0, and each word after the program is a
  subcommand that the help's usage line names, or an argument of a command that takes positional
  arguments. A word that is neither (``edge frobnicate``, ``python -m calibration.gate frobnicate``)
  fails. The commands run as ``sys.executable -m ...`` in the repository root with the test's
  environment, each distinct one once, two at a time.
- ``python path/to/script.py`` names an existing script and ``make TARGET`` a target of the Makefile.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from importlib.util import find_spec
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))

# This project's command-line modules (``python -m``); other modules (pip, pytest) are not checked.
PACKAGES = ("edge", "sim_harness", "calibration", "models")
PYTHON = re.compile(r"(\S*/)?python3?")
# Entry points the harness starts itself (not user commands, no --help of their own): only their
# existence is checked.
INTERNAL = {"sim_harness.robot_process": "the harness's robot process of --distributed"}
# More distinct --help runs than this is a slow test: show fewer variants of the same command.
MAX_HELP_RUNS = 25

FENCE = re.compile(r"^\s*(```|~~~)")
INLINE = re.compile(r"`([^`\n]+)`")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
WORD = re.compile(r"^[a-z][a-z0-9_-]*$")
ALTERNATIVES = re.compile(r"^[a-z][a-z0-9_-]*(\|[a-z][a-z0-9_-]*)+$")


# --- reading markdown --------------------------------------------------------------------------


def split_fences(text: str) -> tuple[list[str], list[str]]:
    """(lines outside fenced code blocks, lines inside them)."""
    prose, code, inside = [], [], False
    for line in text.splitlines():
        if FENCE.match(line):
            inside = not inside
            continue
        (code if inside else prose).append(line)
    return prose, code


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: the rendered text, lower case, punctuation dropped, spaces as -."""
    text = re.sub(r"`([^`]*)`", r"\1", heading)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"[^\w\- ]", "", text.strip().lower())
    return text.replace(" ", "-")


def heading_anchors(text: str) -> frozenset[str]:
    """Every heading anchor of a markdown text (a repeated heading gets -1, -2, ... as on GitHub)."""
    seen: dict[str, int] = {}
    out = set()
    for line in split_fences(text)[0]:
        m = HEADING.match(line)
        if not m:
            continue
        s = slug(m.group(2))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return frozenset(out)


@cache
def anchors(path: Path) -> frozenset[str]:
    return heading_anchors(path.read_text(encoding="utf-8"))


def link_problems(path: Path, text: str) -> list[str]:
    """What is wrong with the relative links of one markdown text that lives at ``path``."""
    problems = []
    prose = "\n".join(INLINE.sub("code", line) for line in split_fences(text)[0])
    for target in LINK.findall(prose):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        where = f"{path.relative_to(ROOT)}: ({target})"
        if not file_part:  # a heading of this text
            if anchor not in heading_anchors(text):
                problems.append(f"{where}: no heading #{anchor} here")
            continue
        dest = (path.parent / file_part).resolve()
        if not dest.exists():
            problems.append(f"{where}: no file {file_part}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{where}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    return problems


# --- commands ----------------------------------------------------------------------------------


def code_texts(text: str) -> list[str]:
    """Every line of fenced code and every inline code span outside the fences."""
    prose, code = split_fences(text)
    return code + [span for line in prose for span in INLINE.findall(line)]


def commands(text: str) -> set[tuple[str, tuple[str, ...]]]:
    """(program, words) for each ``edge ...`` / ``python -m MODULE ...`` shown: ``program`` is "edge"
    or the module; ``words`` the plain words after it, up to the first option, path or placeholder
    (``a|b`` alternatives give one command each)."""
    found = set()
    for code in code_texts(text):
        tokens = code.split()
        for i, tok in enumerate(tokens):
            if tok == "edge" or tok.endswith("/edge"):
                prog, rest = "edge", tokens[i + 1 :]
            elif PYTHON.fullmatch(tok) and tokens[i + 1 : i + 2] == ["-m"] and i + 2 < len(tokens):
                prog, rest = tokens[i + 2].strip("'\""), tokens[i + 3 :]
                if prog.split(".")[0] not in PACKAGES:
                    continue
            else:
                continue
            words: list[list[str]] = [[]]
            for t in rest:
                t = t.strip("'\"")
                if WORD.match(t):
                    words = [[*w, t] for w in words]
                elif ALTERNATIVES.match(t):
                    words = [[*w, a] for w in words for a in t.split("|")]
                else:
                    break
            found.update((prog, tuple(w)) for w in words)
    return found


def scripts(text: str) -> set[str]:
    """``python path/to/script.py`` and ``make TARGET`` shown in code, as "script:PATH" / "make:TARGET"."""
    out = set()
    for code in code_texts(text):
        tokens = code.split()
        for a, b in zip(tokens, [t.rstrip(",;:)") for t in tokens[1:]], strict=False):
            if PYTHON.fullmatch(a) and b.endswith(".py"):
                out.add(f"script:{b}")
            elif a == "make" and WORD.match(b):
                out.add(f"make:{b}")
    return out


def argv(prog: str, words: tuple[str, ...]) -> list[str]:
    return [sys.executable, "-m", prog, *words, "--help"]


@cache
def run_help(prog: str, words: tuple[str, ...]) -> tuple[int, str]:
    proc = subprocess.run(
        argv(prog, words), cwd=ROOT, env=os.environ.copy(), capture_output=True, text=True, timeout=120
    )
    return proc.returncode, proc.stdout + proc.stderr


def usage_words(help_text: str) -> list[str]:
    """The program and subcommand words of the usage line: ``usage: edge config check [-h] file``
    gives edge, config, check."""
    for line in help_text.splitlines():
        if line.startswith("usage:"):
            out = []
            for tok in line.split()[1:]:
                if tok.startswith(("[", "{", "(")) or (tok.startswith("-") and out[-1:] != ["python"]):
                    break  # the first option, choice or group (python's own -m is the program)
                out.append(tok)
            return out
    return []


def command_problem(prog: str, words: tuple[str, ...], rc: int, help_text: str) -> str | None:
    """Why ``prog words`` is not a command of this project (None when it is)."""
    shown = " ".join([prog, *words] if prog == "edge" else ["python -m", prog, *words])
    if rc != 0:
        last = (help_text.strip().splitlines() or ["(no output)"])[-1]
        return f"`{shown} --help` exited {rc}: {last}"
    usage = usage_words(help_text)
    k = next(k for k in range(len(words), -1, -1) if k == 0 or usage[-k:] == list(words[:k]))
    rest = words[k:]
    if rest and "positional arguments:" not in help_text:
        return f"`{shown}`: {rest[0]!r} is not a subcommand of `{' '.join(usage)}` (which takes no arguments)"
    return None


def check_commands(found: set[tuple[str, tuple[str, ...]]]) -> list[str]:
    problems = []
    runnable = []
    for prog, words in sorted(found):
        if prog in INTERNAL:
            if find_spec(prog) is None:
                problems.append(f"`python -m {prog}` ({INTERNAL[prog]}): no such module")
        else:
            runnable.append((prog, words))
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda c: run_help(*c), runnable))
    for (prog, words), (rc, out) in zip(runnable, results, strict=True):
        why = command_problem(prog, words, rc, out)
        if why:
            problems.append(why)
    return problems


def script_problems(found: set[str]) -> list[str]:
    targets = set(re.findall(r"^([A-Za-z0-9_-]+):", (ROOT / "Makefile").read_text(), re.M))
    problems = []
    for item in sorted(found):
        kind, name = item.split(":", 1)
        if kind == "script" and not (ROOT / name).is_file():
            problems.append(f"`python {name}`: no such script")
        elif kind == "make" and name not in targets:
            problems.append(f"`make {name}`: no such target in the Makefile")
    return problems


# --- the tests ---------------------------------------------------------------------------------


def _all_text() -> str:
    return "\n".join(p.read_text(encoding="utf-8") for p in DOCS)


def test_the_docs_exist():
    names = {p.name for p in DOCS}
    assert {"README.md", "design.md"} <= names, names
    assert len((ROOT / "README.md").read_text().splitlines()) <= 250


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    assert link_problems(path, path.read_text(encoding="utf-8")) == []


def test_every_command_shown_exists():
    found = set()
    for p in DOCS:
        found |= commands(p.read_text(encoding="utf-8"))
    runs = [c for c in found if c[0] not in INTERNAL]
    assert len(runs) <= MAX_HELP_RUNS, f"{len(runs)} distinct commands to run: {sorted(runs)}"
    assert check_commands(found) == []


def test_every_script_and_make_target_shown_exists():
    assert script_problems(scripts(_all_text())) == []


def test_the_checks_catch_a_bad_link_and_a_bogus_command():
    """The checks themselves: a link to a missing file or heading, and commands that do not exist."""
    text = "See [x](missing.md), [y](design.md#no-such-heading) and [z](#here).\n\n## Here\n"
    problems = link_problems(ROOT / "docs" / "planted.md", text)
    assert len(problems) == 2 and "no file missing.md" in problems[0] and "#no-such-heading" in problems[1]
    bogus = commands("`edge frobnicate --now` and `python -m calibration.gate frobnicate --out x`")
    assert bogus == {("edge", ("frobnicate",)), ("calibration.gate", ("frobnicate",))}
    problems = check_commands(bogus)
    assert len(problems) == 2, problems
    assert "is not a subcommand" in problems[0] and "exited 2" in problems[1], problems
    assert commands("`.venv/bin/edge config show go1` `python -m pip install x`") == {
        ("edge", ("config", "show", "go1"))
    }
