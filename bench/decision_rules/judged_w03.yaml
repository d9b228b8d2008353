# judged.yaml with more weight on the judge (w 0.3: s = 0.7 p_VLM + 0.3 UCB~).
extends: sim_goat_paper
scoring:
  gate_veto: judged
  w: 0.3
