# The paper's rules plus a path-distance factor: s *= 1 - 0.3 d~.
extends: sim_goat_paper
scoring:
  distance_weight: 0.3
