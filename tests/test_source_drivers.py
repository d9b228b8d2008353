"""``edge run --source sim`` reaches the simulator only through the entry point group
``anygoal_edge.sources`` (edge never imports the harness): the driver pyproject.toml declares is an
importable callable, ``edge run`` finds it through ``importlib.metadata``, passes it the profile and
the arguments and returns its exit code; where no package registers ``sim`` it is one line and exit 2.

Until the package is installed again (``pip install -e .``, which ``make`` does when pyproject.toml
changes) the installed metadata lacks the group: the tests here that need it patch
``importlib.metadata.entry_points``; ``test_the_installed_metadata_registers_the_declared_driver``
says when the installation is stale."""

from __future__ import annotations

import importlib
import importlib.metadata as md
from pathlib import Path

import pytest

from edge.cli import main as edge_main
from edge.config.loader import load_profile
from edge.runtime import app, errors

ROOT = Path(__file__).resolve().parents[1]
CALLS: list = []  # what ``fake_driver`` was given


def fake_driver(cfg, args) -> int:
    CALLS.append((cfg, args.source, args.limit))
    return errors.EXIT_CHECKPOINT


def _declared() -> dict[str, str]:
    tomllib = pytest.importorskip("tomllib", reason="Python 3.11+ reads TOML")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return project.get("entry-points", {}).get(app.SOURCE_DRIVERS, {})


def _serve(monkeypatch, points: dict[str, str]) -> None:
    """``importlib.metadata.entry_points`` answering with ``points`` in the drivers' group only."""
    eps = md.EntryPoints(md.EntryPoint(n, v, app.SOURCE_DRIVERS) for n, v in points.items())
    monkeypatch.setattr(md, "entry_points", lambda **select: eps.select(**select))


def test_pyproject_declares_sim_as_an_importable_callable():
    value = _declared().get("sim")
    assert value == "sim_harness.edge_run:run_sim"
    module, _, attr = value.partition(":")
    driver = getattr(importlib.import_module(module), attr)
    assert callable(driver)


def test_no_sim_driver_is_one_line_and_exit_2(monkeypatch, tmp_path, capsys):
    _serve(monkeypatch, {})
    out = tmp_path / "out"
    assert edge_main(["run", "--source", "sim", "--limit", "1", "--out", str(out)]) == errors.EXIT_CONFIG == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("edge run: --source sim needs the simulator harness")
    assert app.SOURCE_DRIVERS in err[0] and "pip install -e ." in err[0]
    assert not out.exists()


def test_the_driver_gets_the_profile_and_arguments_and_its_exit_code_is_the_run_s(monkeypatch):
    CALLS.clear()
    _serve(monkeypatch, {"sim": f"{__name__}:fake_driver"})
    assert edge_main(["run", "--source", "sim", "--limit", "3"]) == errors.EXIT_CHECKPOINT
    ((cfg, source, limit),) = CALLS  # called once
    assert (source, limit) == ("sim", 3) and cfg == load_profile("sim_goat")


def test_the_declared_driver_runs_the_harness_through_the_lookup(monkeypatch, tmp_path, capsys):
    _serve(monkeypatch, _declared())
    out = tmp_path / "r"
    assert edge_main(["run", "--source", "sim", "--limit", "1", "--max-steps", "3", "--out", str(out)]) == 0
    assert (out / "metrics.json").is_file() and (out / "subtasks.csv").is_file()
    assert capsys.readouterr().out.splitlines()[-1].startswith("results: ")


def test_the_installed_metadata_registers_the_declared_driver():
    installed = {ep.name: ep.value for ep in md.entry_points(group=app.SOURCE_DRIVERS)}
    if installed != _declared():
        pytest.fail(
            f"the installed entry points of {app.SOURCE_DRIVERS} are {installed}, pyproject.toml declares "
            f"{_declared()}: the installation is stale; run `make` (or pip install -e .) again"
        )
