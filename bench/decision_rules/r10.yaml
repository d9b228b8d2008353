# sim_goat (judged veto, stop 0.6 m), asking the judge every 10 steps instead of 25.
extends: sim_goat
allocator:
  reeval_interval_steps: 10
