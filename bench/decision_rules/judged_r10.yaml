# judged.yaml, asking the judge every 10 steps instead of 25.
extends: sim_goat_paper
scoring:
  gate_veto: judged
allocator:
  reeval_interval_steps: 10
# As these rows ran (issue 13): sim_goat_paper has since turned off sim_goat's additions beyond the paper
# (issue 25); they are back on here so this file runs as it ran then.
stop_gate:
  require_projection: true
  rejected_action: turn_left
  reject_low_match: true
memory:
  enabled: true
decision:
  revisit: true
