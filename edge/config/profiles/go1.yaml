# Unitree Go1 + Jetson AGX Orin + RealSense D455 (paper, "Real-World Heterogeneous Deployment").
map:
  resolution_m: 0.05
  tile_cells: 64           # 3.2 x 3.2 m tiles, allocated where the robot looks
  max_extent_m: 200.0      # hard limit: 200 x 200 m around the start; memory follows what is explored (~7 kB/m2)
  update_hz: 2.0
camera:
  width: 424               # D455 depth stream 424x240 @ 15 fps
  height: 240
  hfov_deg: 87.0           # D455 depth HFOV; the node replaces it with the SDK's fx, fy, cx, cy
  height_m: 0.45           # measure on your robot: optical centre above the floor
  pitch_deg: 0.0
  x_offset_m: 0.25         # head mount ahead of base_link
  min_depth_m: 0.3
  max_depth_m: 5.0
  depth_downsample: 2      # 424x240 -> 212x120, the paper's effective projection
occupancy:
  l_occ: 0.7
  l_free: -0.2
  clip_min: -3.0
  clip_max: 3.5
  publish_threshold: 1.5
  obstacle_min_height_m: 0.10
  obstacle_max_height_m: 0.70   # Go1 body plus margin
fmm:
  local_window_m: 12.0     # full-resolution planning in 240 x 240 cells, like the old fixed map
scoring:
  gate_threshold: 0.60     # higher than sim: fewer false stops on the onboard detector
  gate_veto: judged        # a closed gate vetoes the frontier in view, not the whole choice
  p_vlm_scale: minmax      # the judge's ranking on the UCB term's [0, 1] scale
nav:
  max_steps: 300
  max_wall_s: 600.0
  stop_distance_m: 1.0
  success_distance_m: 1.0
  robot_radius_m: 0.32     # 290 mm half-width + 30 mm margin
perception:
  backend: onnx
  manifest: models/manifest.yaml   # written by `python -m models.export` from your checkpoints
  input_size: 640          # the Orin with TensorRT FP16 fits 640 in the 2 Hz tick; a CPU-only robot: 320
  yolo_confidence: 0.4
  yolo_iou: 0.5
  min_mask_area_px: 100
vlm:
  timeout_s: 20.0          # the paper's per-call HTTP timeout; a call never outlives the decision budget
  decision_budget_s: 0.35  # fits the 2 Hz loop: a later answer is dropped and the step uses UCB alone
  confirm_stops: true      # one Yes/No (~0.14 s on the paper's server) before a STOP (RESULTS, #13)
