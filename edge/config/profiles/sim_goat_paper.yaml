# sim_goat with the paper's decision rules, to reproduce its configuration: a closed is-worth gate
# zeroes the whole frontier choice, and the agent stops at the robot's 1.0 m.
extends: sim_goat
scoring:
  gate_veto: all
nav:
  stop_distance_m: 1.0
