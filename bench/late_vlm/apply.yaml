# sim_goat with the go1 decision budget; answers later than 0.35 s are applied at the first step after
# they arrive when the frontiers they judged still exist.
extends: sim_goat
vlm:
  decision_budget_s: 0.35
  late_answers: apply
