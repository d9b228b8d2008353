# sim_goat waiting for the full answer (every stage, the caption's ~1 s included).
extends: sim_goat
vlm:
  decision_budget_s: 30.0
  late_answers: drop
