# The bundled replay recording's config (tests/data/make_sim_replay.sh): the GOAT-Bench protocol
# with a small camera, so that a hundred lossless frames stay well under 2 MB.
extends: sim_goat
camera:
  width: 90
  height: 160
  depth_downsample: 2
nav:
  max_steps: 80
