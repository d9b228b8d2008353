# The paper's rules, stopping at 0.6 m instead of 1.0 m.
extends: sim_goat_paper
nav:
  stop_distance_m: 0.6
