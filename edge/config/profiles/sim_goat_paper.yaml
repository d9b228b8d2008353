# sim_goat with the paper's decision rules, to reproduce its configuration: a closed is-worth gate
# zeroes the whole frontier choice, the judge's raw softmax enters the blend, and the agent stops at the
# robot's 1.0 m; stops are not confirmed by the judge.
extends: sim_goat
vlm:
  confirm_stops: false
scoring:
  gate_veto: all
  p_vlm_scale: raw
nav:
  stop_distance_m: 1.0
