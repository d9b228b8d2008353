# sim_goat with the go1 decision budget: answers later than 0.35 s are dropped (today's behaviour).
extends: sim_goat
vlm:
  decision_budget_s: 0.35
  late_answers: drop
