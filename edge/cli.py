"""The ``edge`` command: ``edge config show|check``, ``edge models check``, ``edge vlm check``,
``edge demo``, ``edge run``, ``edge service install``, ``edge replay``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from edge.config.loader import ConfigError, load, load_file, profile_names, to_yaml

EXIT_CONFIG = 2
EXIT_MODELS = 3


def _cmd_config_show(args: argparse.Namespace) -> int:
    sys.stdout.write(to_yaml(load(args.profile)))
    return 0


def _cmd_config_check(args: argparse.Namespace) -> int:
    load_file(args.file)
    print(f"{args.file}: ok")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from edge.demo.flat_demo import run

    out = Path(args.out)
    metrics = run(load(args.profile), out)
    print(json.dumps(metrics))
    print(f"wrote {out / 'metrics.json'} and {out / 'demo.png'}")
    return 0


def _cmd_models_check(args: argparse.Namespace) -> int:
    from edge.perception import check_models

    manifest = args.manifest or load(args.profile).perception.manifest
    problems = check_models(manifest)
    for line in problems:
        print(line, file=sys.stderr)
    if problems:
        return EXIT_MODELS
    print(f"{manifest}: ok (5 models: files, sha256, signatures)")
    return 0


def _cmd_vlm_check(args: argparse.Namespace) -> int:
    from edge.vlm.check import main_check

    return main_check(load(args.profile), args.url, args.model, args.image, args.goal)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="edge", description="AnyGoal Edge navigation runtime")
    sub = parser.add_subparsers(dest="command", required=True)

    cfg = sub.add_parser("config", help="inspect and validate configuration").add_subparsers(
        dest="config_command", required=True
    )
    show = cfg.add_parser("show", help="print the effective config of a profile or YAML file")
    show.add_argument("profile", help=f"profile name ({', '.join(profile_names())}) or a YAML path")
    show.set_defaults(func=_cmd_config_show)
    check = cfg.add_parser("check", help="validate a YAML config file")
    check.add_argument("file")
    check.set_defaults(func=_cmd_config_check)

    models = sub.add_parser("models", help="the onboard ONNX models").add_subparsers(
        dest="models_command", required=True
    )
    mcheck = models.add_parser(
        "check", help="validate the model files against the manifest; one line per problem, non-zero exit"
    )
    mcheck.add_argument(
        "--manifest", default=None, help="manifest file (default: the profile's perception.manifest)"
    )
    mcheck.add_argument("--profile", default="go1")
    mcheck.set_defaults(func=_cmd_models_check)

    vlm = sub.add_parser("vlm", help="the remote VLM judge").add_subparsers(dest="vlm_command", required=True)
    vcheck = vlm.add_parser(
        "check", help="run the prompt chain once against a server; non-zero exit on failure"
    )
    vcheck.add_argument("--url", required=True, help="server root, e.g. http://192.168.1.20:8008")
    vcheck.add_argument("--model", default=None)
    vcheck.add_argument("--image", default=None, help="a camera image to send (default: a grey frame)")
    vcheck.add_argument("--goal", default="chair")
    vcheck.add_argument("--profile", default="go1")
    vcheck.set_defaults(func=_cmd_vlm_check)

    demo = sub.add_parser("demo", help="run the runtime on a built-in synthetic flat (oracle perception)")
    demo.add_argument("--profile", default="go1")
    demo.add_argument("--out", default="out/demo")
    demo.set_defaults(func=_cmd_demo)

    from edge.runtime.app import add_run_arguments, main_run
    from edge.service.cli import add_service_arguments

    run = sub.add_parser(
        "run", help="the robot process: camera (or simulator) -> perception -> map -> actions"
    )
    add_run_arguments(run)
    run.set_defaults(func=main_run)
    svc = sub.add_parser("service", help="run edge as a systemd service").add_subparsers(
        dest="service_command", required=True
    )
    add_service_arguments(svc)

    from edge.runtime.replay import add_replay_arguments

    add_replay_arguments(
        sub.add_parser("replay", help="run the runtime on an MCAP recording; exit 0 only if actions match")
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
