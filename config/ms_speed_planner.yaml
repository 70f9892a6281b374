# Parameters of ms_speed_planner: the node (ros2 run / ros2 launch --params-file) and the
# offline tools (plan, sweep, replay) read this same file. Ranges and descriptions: see
# ms_speed_planner/config.py or 'ros2 param describe'. Floats are written as floats (2.0).
/**:
  ros__parameters:
    cost: adaptive
    c_t: 1.0
    c_u: 0.01
    c_j: 50.0
    c_a: 0.03
    c_ms: 30.0
    adaptive_msi: node
    h_integral: distance
    adaptive_normalisation: none
    v_max_mps: 36.11
    v_min_mps: 1.0
    a_max_mps2: 2.941995
    j_max_mps3: 3.0
    susceptibility: 0.85
    msi_target_pct: 0.0
    ms_time_constant_s: 900.0  # read-only
    ms_gain: 1.414  # read-only
    iso_filter: exact  # read-only
    horizon_steps: 40  # read-only
    step_time_s: 0.5  # read-only
    solver: sqp  # read-only
    max_iter: 200
    solve_timeout_s: 0.08
    road_smoothing_m: 2.0  # read-only
    road_max_gap_m: 10000.0  # read-only
    rate_hz: 10.0  # read-only
    odom_timeout_s: 0.5
    max_lateral_offset_m: 5.0
    safe_decel_mps2: 1.5
    max_clock_skew_s: 0.2
    max_odom_gap_s: 1.0
    speed_noise_mps: 0.5
    speed_margin_mps: 5.0
    position_noise_m: 1.0
    max_heading_error_deg: 90.0
    recovery_samples: 5
    replan_speed_deviation_mps: 2.0
    state_file: ""  # read-only
    autostart: true  # read-only
    path_durability: both  # read-only
    odom_reliability: best_effort  # read-only
    odom_queue_depth: 1  # read-only
    diagnostics_period_s: 1.0  # read-only
