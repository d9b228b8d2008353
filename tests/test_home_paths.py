"""``~user`` of a user this machine lacks, in every operator path: one line naming the setting
and the start-up error of its kind (pathlib's bare RuntimeError was a traceback before)."""

from __future__ import annotations

import pytest

from edge.cli import main
from edge.config.paths import expand_home
from edge.config.schema import OnnxConfig
from edge.perception.errors import ModelError
from edge.perception.manifest import load_manifest
from edge.perception.session import tensorrt_options
from edge.runtime.checkpoint import Checkpointer
from edge.runtime.errors import EXIT_CHECKPOINT, CheckpointStorageError

NOBODY = "~no_such_user_q7/x"
SAYS = "no home directory to expand its '~' to (no such user on this machine)"


def test_expand_home_names_the_setting(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    assert expand_home("~/a/b", "x") == tmp_path / "a" / "b"
    assert str(expand_home("rel/p", "x")) == "rel/p"
    with pytest.raises(ValueError) as info:
        expand_home(NOBODY, "manifest")
    assert str(info.value) == f"manifest '{NOBODY}': {SAYS}"


@pytest.mark.parametrize(
    "call,error,setting",
    [
        (lambda: load_manifest(NOBODY), ModelError, "manifest"),
        (lambda: tensorrt_options(OnnxConfig(trt_cache_dir=NOBODY), None), ModelError, "onnx.trt_cache_dir"),
        (lambda: Checkpointer(NOBODY), CheckpointStorageError, "checkpoint dir"),
    ],
)
def test_each_path_gives_its_own_startup_error(call, error, setting):
    with pytest.raises(error) as info:
        call()
    assert str(info.value) == f"{setting} '{NOBODY}': {SAYS}"


def test_a_bare_tilde_without_a_home_says_so(monkeypatch):
    import pwd

    def no_entry(uid):
        raise KeyError(uid)

    monkeypatch.delenv("HOME", raising=False)
    monkeypatch.setattr(pwd, "getpwuid", no_entry)  # a container's uid with no passwd line
    with pytest.raises(ValueError) as info:
        expand_home("~/maps", "checkpoint dir")
    assert str(info.value) == (
        "checkpoint dir '~/maps': no home directory to expand its '~' to (HOME is unset and this user has"
        " no home in the password database on this machine)"
    )


@pytest.mark.parametrize("source", ["--checkpoint-dir", "runtime.checkpoint_dir", "$STATE_DIRECTORY"])
def test_the_checkpoint_dir_of_edge_run_names_where_it_came_from(source, monkeypatch):
    import dataclasses

    from edge.config.loader import load_profile
    from edge.runtime.app import checkpoint_dir

    cfg = load_profile("go1")
    override = NOBODY if source == "--checkpoint-dir" else None
    if source == "runtime.checkpoint_dir":
        cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, checkpoint_dir=NOBODY))
    monkeypatch.setenv("STATE_DIRECTORY", NOBODY if source == "$STATE_DIRECTORY" else "")
    with pytest.raises(CheckpointStorageError) as info:
        checkpoint_dir(cfg, override)
    assert str(info.value) == f"{source} '{NOBODY}': {SAYS}" and info.value.exit_code == EXIT_CHECKPOINT


@pytest.mark.parametrize("flag", ["--profile", "--goals", "--checkpoint-dir", "--working-directory"])
def test_service_install_refuses_it_in_one_line(flag, tmp_path, capsys):
    units = tmp_path / "units"
    value = NOBODY + ".yaml" if flag == "--profile" else NOBODY
    assert main(["service", "install", "--unit-dir", str(units), flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"edge service install: {flag} '{value}': {SAYS}"]
    assert not units.exists()


def test_service_install_expands_home_in_the_goals_path(tmp_path, capsys, monkeypatch):
    # The goals file was tested for existence before '~' was expanded: '~/goals.yaml' was "missing".
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "goals.yaml").write_text("- {object: chair}\n")
    (tmp_path / "robot.yaml").write_text("extends: go1\n")
    assert (
        main(["service", "install", "--dry-run", "--profile", "~/robot.yaml", "--goals", "~/goals.yaml"]) == 0
    )
    out = capsys.readouterr().out
    assert f"--goals {tmp_path / 'goals.yaml'}" in out and f"--profile {tmp_path / 'robot.yaml'}" in out
