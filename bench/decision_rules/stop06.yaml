# The paper's rules, stopping at 0.6 m instead of 1.0 m.
extends: sim_goat_paper
nav:
  stop_distance_m: 0.6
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
