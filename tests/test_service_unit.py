"""The systemd unit shipped with the package: rendered with profile and paths, installed by
``edge service install`` (``--dry-run`` prints it), verified by systemd-analyze where it exists."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from edge.cli import main
from edge.config.loader import load_profile
from edge.service.unit import UnitOptions, install_unit, render_unit, template, verify_unit

HAVE_ANALYZE = shutil.which("systemd-analyze") is not None
NO_ANALYZE = "systemd-analyze is not installed here (the bootstrap installs it on Debian CI as root)"


def keys(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            out.setdefault(k, []).append(v)
    return out


def test_template_ships_in_the_package_and_names_the_service_semantics():
    t = template()
    for needed in (
        "Type=notify",
        "WatchdogSec={watchdog_sec}",
        "Restart=on-failure",
        "ExecStart={exec_start}",
    ):
        assert needed in t
    if sys.version_info >= (3, 11):
        import tomllib

        py = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
        assert "*.service" in py["tool"]["setuptools"]["package-data"]["edge.service"]


def test_rendered_unit_has_profile_paths_and_restart_policy(tmp_path):
    cfg = load_profile("go1")
    opts = UnitOptions(
        profile="go1",
        goals="/opt/goals with space.yaml",
        checkpoint_dir="/data/anygoal",
        user="robot",
        working_directory="/home/robot/anygoal",
        python="/home/robot/anygoal/.venv/bin/python",
        watchdog_sec=20,
        ros_domain_id=7,
    )
    k = keys(render_unit(opts, cfg))
    assert k["Type"] == ["notify"] and k["Restart"] == ["on-failure"] and k["WatchdogSec"] == ["20"]
    assert k["ExecStart"] == [
        "/home/robot/anygoal/.venv/bin/python -m edge run --profile go1 "
        "--checkpoint-dir /data/anygoal --goals '/opt/goals with space.yaml'"
    ]
    assert k["StateDirectory"] == ["anygoal-edge"]  # created by systemd for User=, even if unused here
    assert k["User"] == ["robot"] and k["WorkingDirectory"] == ["/home/robot/anygoal"]
    assert "ROS_DOMAIN_ID=7" in k["Environment"]
    assert k["RestartPreventExitStatus"] == ["2 4 7 9"]
    assert k["TimeoutStopSec"] == [str(int(3 * cfg.runtime.shutdown_timeout_s + 5))]
    assert "{" not in render_unit(opts, cfg)
    with pytest.raises(ValueError, match=r"must exceed runtime\.progress_timeout_s"):
        render_unit(UnitOptions(watchdog_sec=10), cfg)


def test_dry_run_prints_and_install_writes(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["service", "install", "--dry-run", "--profile", "go1", "--checkpoint-dir", "ck"]) == 0
    out = capsys.readouterr().out
    assert "Type=notify" in out and f"--checkpoint-dir {tmp_path / 'ck'}" in out
    assert f"WorkingDirectory={tmp_path}" in out
    units = tmp_path / "units"
    assert main(["service", "install", "--unit-dir", str(units), "--name", "edge-test"]) == 0
    written = (units / "edge-test.service").read_text()
    assert written.startswith("# AnyGoal Edge") and f"{sys.executable} -m edge run --profile go1" in written
    msg = capsys.readouterr().out
    assert "sudo systemctl enable --now edge-test" in msg


def test_install_refuses_a_broken_profile_or_goals_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("nav:\n  max_stepz: 3\n")
    assert main(["service", "install", "--dry-run", "--profile", str(bad)]) == 2
    assert "unknown key 'nav.max_stepz'" in capsys.readouterr().err
    assert main(["service", "install", "--dry-run", "--goals", str(tmp_path / "none.yaml")]) == 7


@pytest.mark.skipif(not HAVE_ANALYZE, reason=NO_ANALYZE)
def test_systemd_analyze_verifies_the_unit_and_rejects_a_broken_one(tmp_path):
    text = render_unit(UnitOptions(working_directory=str(tmp_path)), load_profile("go1"))
    ok, out = verify_unit(install_unit(text, tmp_path, "anygoal-edge"))
    assert ok, out
    broken = text.replace(f"ExecStart={sys.executable}", "ExecStart=relative/python")
    ok, out = verify_unit(install_unit(broken, tmp_path, "anygoal-broken"))
    assert not ok and "bad unit file setting" in out


def test_the_default_checkpoint_folder_is_the_state_directory(tmp_path, capsys, monkeypatch):
    """A non-root --user can write its checkpoints: systemd creates /var/lib/anygoal-edge for it
    (StateDirectory=) and edge run finds it in $STATE_DIRECTORY."""
    from edge.runtime.app import checkpoint_dir

    for given in (None, "/var/lib/anygoal-edge"):
        k = keys(render_unit(UnitOptions(user="nobody", checkpoint_dir=given), load_profile("go1")))
        assert k["StateDirectory"] == ["anygoal-edge"] and k["User"] == ["nobody"]
        assert "--checkpoint-dir" not in k["ExecStart"][0]
    monkeypatch.setenv("STATE_DIRECTORY", "/var/lib/anygoal-edge")
    assert str(checkpoint_dir(load_profile("go1"), None)) == "/var/lib/anygoal-edge"
    assert main(["service", "install", "--dry-run", "--user", "nobody"]) == 0
    assert "StateDirectory=anygoal-edge" in capsys.readouterr().out


def test_install_refuses_a_user_that_does_not_exist_and_writes_nothing(tmp_path, capsys):
    units = tmp_path / "units"
    rc = main(["service", "install", "--unit-dir", str(units), "--user", "no_such_user_22"])
    assert rc == 2 and not units.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["edge service install: --user 'no_such_user_22' does not exist on this machine"]


@pytest.mark.skipif(not HAVE_ANALYZE, reason=NO_ANALYZE)
def test_a_unit_that_fails_verification_is_removed(tmp_path, capsys):
    units = tmp_path / "units"
    rc = main(["service", "install", "--unit-dir", str(units), "--python", "relative/python"])
    assert rc == 1 and not (units / "anygoal-edge.service").exists()
    assert "failed (removed it)" in capsys.readouterr().err
    assert main(["service", "install", "--unit-dir", str(units), "--user", "nobody"]) == 0
    ok, out = verify_unit(units / "anygoal-edge.service")
    assert ok, out
