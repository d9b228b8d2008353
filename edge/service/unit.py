"""The systemd unit for ``edge run``: rendered from the template shipped in this package, with the
profile and paths filled in, installed by ``edge service install`` and checked with
``systemd-analyze verify`` where that exists."""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from edge.config.schema import EdgeConfig

UNIT_NAME = "anygoal-edge"
SYSTEM_UNIT_DIR = "/etc/systemd/system"
DEFAULT_CHECKPOINT_DIR = "/var/lib/anygoal-edge"  # StateDirectory=anygoal-edge


def template() -> str:
    return resources.files("edge.service").joinpath("anygoal-edge.service").read_text(encoding="utf-8")


@dataclass(frozen=True)
class UnitOptions:
    profile: str = "go1"  # a profile name or a YAML file (absolute)
    goals: str | None = None
    checkpoint_dir: str | None = None  # None: systemd's StateDirectory= ($STATE_DIRECTORY)
    user: str | None = None
    working_directory: str = "/"
    python: str = sys.executable
    watchdog_sec: int = 20
    ros_domain_id: int = 0
    extra_args: tuple[str, ...] = ()


def _arg(value: str) -> str:
    """One ExecStart word: shell-style quoting (systemd understands it), '%' escaped."""
    return shlex.quote(value).replace("%", "%%")


def render_unit(opts: UnitOptions, cfg: EdgeConfig) -> str:
    if opts.watchdog_sec <= cfg.runtime.progress_timeout_s:
        raise ValueError(
            f"WatchdogSec ({opts.watchdog_sec} s) must exceed runtime.progress_timeout_s "
            f"({cfg.runtime.progress_timeout_s:g} s), or a healthy pause would restart the service"
        )
    argv = [
        opts.python,
        "-m",
        "edge",
        "run",
        "--profile",
        opts.profile,
    ]
    if opts.checkpoint_dir and opts.checkpoint_dir != DEFAULT_CHECKPOINT_DIR:
        argv += ["--checkpoint-dir", opts.checkpoint_dir]  # elsewhere than the StateDirectory
    if opts.goals:
        argv += ["--goals", opts.goals]
    argv += list(opts.extra_args)
    r = cfg.runtime
    fields = {
        "profile": opts.profile,
        "exec_start": " ".join(_arg(a) for a in argv),
        "working_directory": opts.working_directory.replace("%", "%%"),
        "user_line": f"User={opts.user}\n" if opts.user else "",
        "ros_domain_id": str(opts.ros_domain_id),
        "watchdog_sec": str(opts.watchdog_sec),
        # models are loaded and validated before the first frame is awaited
        "timeout_start_sec": str(int(r.startup_timeout_s + 110)),
        "timeout_stop_sec": str(int(3 * r.shutdown_timeout_s + 5)),
    }
    text = template()
    for key, value in fields.items():
        text = text.replace("{" + key + "}", value)
    return text


def install_unit(text: str, unit_dir: str | Path = SYSTEM_UNIT_DIR, name: str = UNIT_NAME) -> Path:
    path = Path(unit_dir) / f"{name}.service"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".service.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


def verify_unit(path: str | Path) -> tuple[bool, str] | None:
    """``systemd-analyze verify``: (ok, its output), or None where systemd-analyze is missing."""
    exe = shutil.which("systemd-analyze")
    if exe is None:
        return None
    proc = subprocess.run([exe, "verify", str(path)], capture_output=True, text=True, timeout=60, check=False)
    out = (proc.stdout + proc.stderr).strip()
    return proc.returncode == 0, out
