#!/usr/bin/env bash
# Rebuild tests/data/sim_replay/ (the bundled MCAP that CI replays, tests/test_mcap_replay.py):
# the first bundled episode in the simulator through `edge run --source sim`, oracle perception,
# no VLM, recorded with --record. Rebuild it when a change to the runtime is meant to change actions.
set -euo pipefail
cd "$(dirname "$0")/../.."
rm -rf tests/data/sim_replay
out="$(mktemp -d)"
.venv/bin/edge run --source sim --profile tests/data/sim_replay.yaml --limit 1 \
  --record tests/data/sim_replay --out "$out"
rm -rf "$out"
du -sh tests/data/sim_replay
