"""``python -m sim_harness.robot_process --index I [--first-episode K] [run options]``: one robot
process of ``sim_harness run --distributed`` (``distributed.run_distributed`` starts one per agent;
``--first-episode`` is a restarted robot's). Its options are ``run``'s, parsed by ``cli``'s parser,
so this module sits at the top beside ``cli``; ``distributed.robot_main`` runs the robot."""

from __future__ import annotations

import sys

from sim_harness.cli import build_parser
from sim_harness.distributed import robot_main


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) < 2 or argv[0] != "--index":
        print("usage: python -m sim_harness.robot_process --index I [run options]", file=sys.stderr)
        return 2
    index, rest = int(argv[1]), argv[2:]
    first, attempt = 0, 0
    if rest[:1] == ["--first-episode"]:
        first, attempt, rest = int(rest[1]), 1, rest[2:]
    args = build_parser().parse_args(["run", *rest])
    args.index, args.first_episode, args.attempt = index, first, attempt
    return robot_main(args)


if __name__ == "__main__":
    sys.exit(main())
