# sim_goat as it was then (judged veto, stop 0.6 m, raw softmax), asking the judge every 10 steps instead of 25.
extends: sim_goat
scoring:
  p_vlm_scale: raw
allocator:
  reeval_interval_steps: 10
