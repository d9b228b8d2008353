# sim_goat before p_vlm_scale: minmax became its default (judged veto, stop 0.6 m, the judge's raw softmax):
# the rows of RESULTS run with plain `--vlm sim` before that change.
extends: sim_goat
scoring:
  p_vlm_scale: raw
