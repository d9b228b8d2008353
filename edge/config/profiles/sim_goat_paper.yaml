# sim_goat with the paper's rules, to reproduce the configuration behind its numbers: a closed is-worth
# gate zeroes the whole frontier choice, the judge's raw softmax enters the blend, the agent stops at the
# robot's 1.0 m, and every addition beyond the paper is off. tests/test_paper_profile.py pins each value
# against the paper's appendix tables.
extends: sim_goat
vlm:
  confirm_stops: false       # no judge Yes/No before a STOP
scoring:
  gate_veto: all
  p_vlm_scale: raw
  distance_weight: 0.0       # the blend has no distance term ...
  per_metre_m: 0.0           # ... nor a cost per metre
nav:
  stop_distance_m: 1.0
stop_gate:
  require_projection: false  # the paper's DistGate lets a STOP without projection through (its proposed patch is not in its numbers)
  rejected_action: forward   # a rejected STOP moves forward (action[ai] = 1)
  reject_low_match: false    # no look-alike veto: DistGate checks distance alone
memory:
  enabled: false             # no object memory
decision:
  revisit: false             # nothing unknown left: no tour of unseen free space
  fallback_after: 1.0        # no weak sighting becomes a candidate late in the budget
  look_around_steps: 0       # no turn in place at a goal's start
verify:
  enabled: false             # no multi-view stop verification
