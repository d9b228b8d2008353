# judged.yaml, asking the judge every 10 steps instead of 25.
extends: sim_goat_paper
scoring:
  gate_veto: judged
allocator:
  reeval_interval_steps: 10
