# GOAT-Bench protocol on HM3D (Habitat, Stretch embodiment) or on the built-in scene bundles.
map:
  resolution_m: 0.05
  tile_cells: 64
  max_extent_m: 200.0      # HM3D scene frames fit well inside 100 m of the origin
camera:
  width: 360               # portrait RGB-D, 360 wide x 640 tall
  height: 640
  hfov_deg: 42.0
  height_m: 1.31
  pitch_deg: 0.0
  x_offset_m: 0.0
  min_depth_m: 0.1
  max_depth_m: 5.0
  depth_downsample: 4      # 90 x 160 points per frame
occupancy:
  obstacle_min_height_m: 0.10
  obstacle_max_height_m: 1.50   # Stretch is 1.41 m tall
vlm:
  confirm_stops: true      # ask the judge before a STOP, refuse look-alikes (RESULTS, #13); not in the paper
  # The detector's evidence weighs the judge's Yes (edge/decision/stop_evidence.py), fitted by
  # `python -m calibration.gate` on a calibration split never used for results (generate --seed 500
  # --scenes 8 --episodes-per-scene 2, sam3_like perception, the modest SIMULATED VLM); the threshold is
  # its Bayes decision for cost:0.125. These weights belong to that perception: refit for another.
  confirm_threshold: 0.89
  confirm_prior: [-1.8869, -18.8532, 21.4472, 0.5809, 4.4815]
scoring:
  gate_threshold: 0.50
  gate_veto: judged        # a closed gate vetoes the frontier in view, not the whole choice (RESULTS, #13)
  p_vlm_scale: minmax      # the judge's ranking on the UCB term's [0, 1] scale (RESULTS, #13)
verify:
  enabled: true            # a STOP needs two views of the candidate and its hit share (RESULTS, #27); not in the paper
  peer_views: true         # ... a candidate only a peer saw too: its own two views (RESULTS, #27, N = 2)
  by_cells: true           # ... a candidate beyond 0.6 m of its place's mean is still its place's (RESULTS, "Decision experiments of stop 25")
nav:
  forward_m: 0.25
  turn_deg: 30.0
  max_steps: 500
  success_distance_m: 1.0
  stop_distance_m: 0.6     # 1.0 (the robot's) stops at the success radius: mapping error -> near misses
  robot_radius_m: 0.17
perception:
  backend: sim              # the simulated perception (sim_harness, --perception-model)
