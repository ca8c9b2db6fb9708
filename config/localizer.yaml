# Parameters of the mesh_mcl_ros localizer node (ros2 run mesh_mcl_ros localizer
#   --ros-args --params-file config/localizer.yaml).
# Nested keys are the config schema's dotted names (filter.num_particles, ...); every field of
# mesh_mcl_ros.config.Config is a parameter (see `mesh-mcl config dump`), this file sets the
# ones a deployment touches. `Config.load` reads this file too (CLI: --config).
/**:
  ros__parameters:
    node:
      # exported model (mesh-mcl export) and the mesh it was trained on (file or world name);
      # model_file empty: no model -- the first scan is located in the mesh (locate.*) and
      # the map likelihood alone weighs the particles
      model_file: ''
      mesh_file: ''
      global_frame_id: map
      # empty: taken from the odometry message (header.frame_id / child_frame_id)
      odom_frame_id: ''
      base_frame_id: ''
      # map -> odom on /tf after every update (needs tf2_msgs: a sourced ROS 2 install),
      # stamped this long after the cloud (nav2_amcl's transform_tolerance)
      tf_broadcast: true
      transform_tolerance_s: 1.0
      # base -> lidar: x y z (m) qx qy qz qw
      lidar_extrinsic: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
      # nav2_amcl names: update after this much motion (m, rad) ...
      update_min_d: 0.2
      update_min_a: 0.2
      # ... at most this often (paper: about 1 Hz); standing still, at this rate
      max_update_rate_hz: 1.0
      nomotion_update_rate_hz: 1.0
      odom_tolerance_s: 0.2
      odom_buffer_s: 10.0
      # no pose interpolated across a longer gap in the odometry: its clouds are dropped
      odom_max_gap_s: 1.0
      max_predict_dt_s: 10.0
      time_jump_threshold_s: 1.0
      diagnostics_period_s: 1.0
      points_qos_depth: 5
      # true only for reliable publishers (a bag replay); drivers publish best effort
      points_qos_reliable: false
      odom_qos_depth: 50
      initialpose_qos_depth: 1
      seed: 0
    filter:
      num_particles: 1000
      kappa_s2r: 0.5
      use_confidence: true
      inject_k: 5
      dbscan_eps_m: 1.0
      dbscan_min_samples: 100
    motion:
      trans_per_m: 0.1
      trans_per_s: 0.05
      rot_per_rad: 0.1
      rot_per_s: 0.02
      z_factor: 0.3
    preprocess:
      min_range_m: 0.5
      max_range_m: 20.0
      num_points: 2048
    locate:
      # seed every global (re-)initialisation from the single-scan search of its first
      # cloud: auto (map without a model, off with one), off, map (the whole floor of the
      # mesh, seconds to a minute a search)
      seed_filter: auto
      # search again after this many updates in a row without a converged estimate
      seed_retry_updates: 10
