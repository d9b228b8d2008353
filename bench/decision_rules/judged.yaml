# The paper's rules but a closed is-worth gate vetoes only the frontier in view (the judged one).
extends: sim_goat_paper
scoring:
  gate_veto: judged
