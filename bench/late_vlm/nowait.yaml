# Never wait: every answer is late and applied at the first step after it arrives.
extends: sim_goat
vlm:
  decision_budget_s: 0.0
  late_answers: apply
