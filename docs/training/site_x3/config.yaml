sensor:
  pattern: hesai_xt32
  custom_elevations_deg:
  - -15.0
  - 0.0
  - 15.0
  custom_azimuth_steps: 1024
  sim_azimuth_steps: 360
  ouster_columns: 1024
  custom_rate_hz: 10.0
noise:
  direction_sigma_deg: 0.15
  range_sigma_m: 0.02
  dropout_prob: 0.05
preprocess:
  min_range_m: 0.5
  max_range_m: 20.0
  num_points: 2048
mesh:
  scale: 1.0
  up_axis: auto
  ifc_exclude:
  - IfcSpace
  - IfcOpeningElement
  - IfcFurnishingElement
  - IfcFurniture
  - IfcSystemFurnitureElement
  - IfcSite
  - IfcAnnotation
  - IfcVirtualElement
  ifc_door_classes:
  - IfcDoor
  ifc_doors: open
  ifc_window_classes:
  - IfcWindow
  ifc_windows: in_map
  ifc_orient: true
floors:
  grid_spacing_m: 0.1
  min_clearance_m: 2.0
  max_clearance_m: 10.0
  walk_min_clearance_m: 1.8
  check_normals: true
  max_slope_deg: 60.0
  storey_bin_m: 0.2
  storey_min_fraction: 0.05
  min_enclosing_hits: 0
volume:
  voxel_m: 1.0
poses:
  height_mean_m: 0.7
  height_sigma_m: 0.15
  height_min_m: 0.3
  height_max_m: 1.8
  roll_pitch_sigma_deg: 3.0
  ceiling_margin_m: 0.1
model:
  head: decoder
  confidence: true
  num_points: 2048
  sa_npoints:
  - 512
  - 128
  - 32
  sa_radii:
  - 0.5
  - 1.0
  - 2.0
  sa_nsamples:
  - 16
  - 16
  - 16
  sa_mlps:
  - - 32
    - 64
    - 128
  - - 128
    - 128
    - 256
  - - 256
    - 256
    - 256
  global_mlp:
  - 256
  - 256
  d_model: 256
  num_heads: 4
  num_layers: 2
  dim_feedforward: 256
  dropout: 0.1
  num_hypotheses: 5
  hypothesis_heads: shared
  sigma_min_m: 0.05
  diffusion_steps: 50
  global_xyz_scale_m: 10.0
  diffusion_hidden: 256
  diffusion_layers: 4
  diffusion_samples: 5
  diffusion_sigma_m: 0.5
  inference_precision: auto
  inference_threads: 1
heading:
  mode: walls
  peak_ratio: 0.5
  max_candidates: 0
  num_uniform: 8
  min_wall_points: 50
  normal_points: 768
  train_jitter_deg: 3.0
  negative_fraction: 0.25
  keep_beta_ratio: 0.25
  verify: true
  verify_tau_m: 0.3
  verify_points: 256
  verify_temperature: 0.05
  verify_min_score: 0.5
  verify_shift_steps: 3
  verify_max_shift_m: 1.0
  refine: false
  yaw_sigma_deg: 10.0
train:
  lr: 0.001
  batch_size: 16
  steps_per_epoch: 500
  epochs: 20
  seed: 0
  num_workers: 1
  val_size: 256
  precision: auto
  grad_clip: 1.0
  torch_threads: 0
  checkpoint_every: 1
  confidence_warmup_steps: 500
  cache_size: 30000
  noise_scale_max: 2.5
  dropout_max: 0.2
  clutter_variants: 8
  clutter_fraction: 0.6
  layout_edits: true
  schedule: cosine
  lr_min_factor: 0.05
  warmup_steps: 200
  weight_decay: 0.01
  gate_loss: detached
  wta_weight: 0.0
  volume_reference_m3: 1250.0
  volume_scale_max: 3.0
motion:
  trans_per_m: 0.1
  trans_per_s: 0.05
  rot_per_rad: 0.1
  rot_per_s: 0.02
  z_factor: 0.3
  rp_factor: 0.2
filter:
  num_particles: 1000
  kappa_s2r: 0.5
  use_confidence: true
  inject_k: 5
  inject_heading: true
  dbscan_eps_m: 1.0
  dbscan_min_samples: 100
  converged_min_fraction: 0.5
  converged_max_xy_std_m: 1.0
  init_sigma_xy_m: 0.5
  init_sigma_z_m: 0.1
  init_sigma_yaw_deg: 15.0
  init_sigma_roll_pitch_deg: 2.0
  map_likelihood: true
  map_kappa_s2r: 0.5
  map_inject_k: 100
  map_inject_storeys: 0.5
  map_storey_weight: 0.0
  map_inject_sigma_xy_m: 2.5
  map_inject_sigma_yaw_deg: 3.0
  map_beams: 64
  map_sigma_m: 0.1
  map_sigma_per_m: 0.05
  map_hit_weight: 0.7
  map_max_range_m: 20.0
  map_weight: 0.05
  map_min_inliers: 0.7
  map_focus_beams: 0
  map_focus_candidates: 2048
  map_focus_modes: 8
  map_focus_sep_m: 2.5
  map_focus_min_sigmas: 2.0
  map_storey_test_beams: 512
  map_storey_test_poses: 32
  map_storey_test_radius_m: 1.0
  map_storey_test_threshold: 6.0
refine:
  enabled: true
  num_points: 1024
  max_iterations: 20
  converged_m: 0.001
  converged_deg: 0.05
  max_correspondence_m: 0.5
  min_correspondence_m: 0.05
  threshold_decay: 0.6
  kernel_fraction: 0.33
  degenerate_ratio: 0.001
  rotation_scale_m: 5.0
  unconstrained_sigma_m: 10.0
  unconstrained_sigma_deg: 90.0
  inlier_m: 0.1
  min_inlier_fraction: 0.5
  max_rmse_m: 0.06
  max_step_m: 1.0
  max_step_deg: 10.0
  recenter: true
eval:
  recall_radii_m:
  - 4.0
  - 2.0
  - 1.0
  - 0.5
  - 0.25
  - 0.1
  gt_max_gap_s: 1.0
  reinit_every: 10
  scancontext_db_size: 1000
  baseline_sigma_m: 0.5
  baseline_top_k: 5
  scancontext_rings: 20
  scancontext_sectors: 60
  scancontext_max_radius_m: 20.0
  scancontext_lidar_height_m: 2.0
  scancontext_candidates: 10
  scancontext_heading: true
  random_pool_size: 1000
  seed: 1
  rate_hz: 1.0
  num_trajectories: 5
  steps_per_trajectory: 120
  as_built_level: light
  odometry: noisy_gt
  odom_noise_scale: 0.5
  query_range_sigma_factor: 2.0
  query_direction_sigma_factor: 1.5
  query_dropout_prob: 0.15
  query_height_offset_m: 0.05
  query_azimuth_steps: 512
  recovery_trials: 10
  recovery_budget_steps: 20
  recovery_radius_m: 1.0
  recovery_jitter_m: 0.2
  plot_error_max_m: 4.0
  plot_snapshots: 4
node:
  model_file: ''
  mesh_file: ''
  global_frame_id: map
  odom_frame_id: ''
  base_frame_id: ''
  tf_broadcast: true
  transform_tolerance_s: 1.0
  lidar_extrinsic:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 1.0
  update_min_d: 0.2
  update_min_a: 0.2
  max_update_rate_hz: 1.0
  points_qos_depth: 5
  points_qos_reliable: false
  odom_qos_depth: 50
  initialpose_qos_depth: 1
  nomotion_update_rate_hz: 1.0
  odom_tolerance_s: 0.2
  odom_buffer_s: 10.0
  deskew: true
  deskew_bins: 64
  map_mesh_max_triangles: 100000
  max_predict_dt_s: 10.0
  time_jump_threshold_s: 1.0
  diagnostics_period_s: 1.0
  seed: 0
  autostart: true
initial_pose:
  set: false
  x: 0.0
  y: 0.0
  z: 0.0
  yaw: 0.0
locate:
  grid_m: 0.25
  model_radius_m: 2.0
  height_step_m: 0.1
  model_height_m: 0.3
  uniform_yaws: 36
  heading_points: 0
  coarse_beams: 64
  fine_beams: 512
  keep: 1024
  chunk: 16384
  distinct_m: 1.0
  distinct_deg: 20.0
  top: 10
  ambiguous_margin: 20.0
  seed_filter: auto
  seed_retry_updates: 10
schema_version: 1
