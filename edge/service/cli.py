"""``edge service install [--dry-run]``: write the systemd unit with the profile and paths filled in."""

from __future__ import annotations

import argparse
import os
import pwd
import sys
from pathlib import Path

from edge.config.loader import load
from edge.config.paths import expand_home
from edge.service.unit import (
    DEFAULT_CHECKPOINT_DIR,
    SYSTEM_UNIT_DIR,
    UNIT_NAME,
    UnitOptions,
    install_unit,
    render_unit,
    verify_unit,
)


def add_service_arguments(sub) -> None:
    inst = sub.add_parser("install", help="write the systemd unit (--dry-run prints it)")
    inst.add_argument("--profile", default="go1", help="profile name or YAML file for edge run")
    inst.add_argument("--goals", default=None, help="goals file the service runs (optional)")
    inst.add_argument(
        "--checkpoint-dir",
        default=None,
        help=f"default: {DEFAULT_CHECKPOINT_DIR}, systemd's StateDirectory= (created for --user)",
    )
    inst.add_argument("--user", default=None, help="run as this user (default: root)")
    inst.add_argument("--working-directory", default=None, help="default: the current directory")
    inst.add_argument("--python", default=sys.executable, help="interpreter with anygoal-edge installed")
    inst.add_argument("--watchdog-sec", type=int, default=20)
    inst.add_argument("--ros-domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    inst.add_argument("--unit-dir", default=SYSTEM_UNIT_DIR)
    inst.add_argument("--name", default=UNIT_NAME)
    inst.add_argument("--dry-run", action="store_true", help="print the unit instead of writing it")
    inst.set_defaults(func=main_install)


def _abs(path: str | None, what: str) -> str | None:
    return None if path is None else str(expand_home(path, what).resolve())


def main_install(args: argparse.Namespace) -> int:
    profile = args.profile
    try:
        if profile.endswith((".yaml", ".yml")) or os.sep in profile:
            profile = _abs(profile, "--profile")
        goals = _abs(args.goals, "--goals")
        checkpoint = _abs(args.checkpoint_dir, "--checkpoint-dir")  # None: the StateDirectory
        workdir = _abs(args.working_directory or os.getcwd(), "--working-directory")
    except ValueError as exc:
        print(f"edge service install: {exc}", file=sys.stderr)
        return 2
    cfg = load(profile)  # a broken config fails here (exit 2), not at the robot's next boot
    if args.user is not None:
        try:
            pwd.getpwnam(args.user)
        except KeyError:
            print(
                f"edge service install: --user {args.user!r} does not exist on this machine", file=sys.stderr
            )
            return 2
    if goals and not Path(goals).is_file():
        print(f"edge service install: goals file {args.goals!r} does not exist", file=sys.stderr)
        return 7
    opts = UnitOptions(
        profile=profile,
        goals=goals,
        checkpoint_dir=checkpoint,
        user=args.user,
        working_directory=workdir,
        python=args.python,
        watchdog_sec=args.watchdog_sec,
        ros_domain_id=args.ros_domain_id,
    )
    try:
        text = render_unit(opts, cfg)
    except ValueError as exc:
        print(f"edge service install: {exc}", file=sys.stderr)
        return 2
    if args.dry_run:
        sys.stdout.write(text)
        return 0
    try:
        path = install_unit(text, args.unit_dir, args.name)
    except OSError as exc:
        print(
            f"edge service install: cannot write {args.unit_dir}: {exc.strerror or exc} (run with sudo?)",
            file=sys.stderr,
        )
        return 1
    checked = verify_unit(path)
    if checked is not None and not checked[0]:
        path.unlink(missing_ok=True)  # never leave a unit systemd would refuse
        print(
            f"edge service install: systemd-analyze verify {path} failed (removed it):\n{checked[1]}",
            file=sys.stderr,
        )
        return 1
    note = "verified by systemd-analyze" if checked is not None else "systemd-analyze not found: not verified"
    print(f"wrote {path} ({note})")
    print(f"enable it: sudo systemctl daemon-reload && sudo systemctl enable --now {args.name}")
    print(f"follow it: journalctl -u {args.name} -f")
    return 0
