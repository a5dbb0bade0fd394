# dsmfnnc_controller: the shipped defaults (generated from dsmfnnc_ros/params/controller.py by
# scripts/gen_controller_config.py; see docs/ros_nodes.md for units and ranges).
dsmfnnc_controller:
  ros__parameters:
    # -- loop
    law: 'dsmfnnc'
    model_plant: 'seesaw_lagrange'
    rate_hz: 500.0  # Hz
    force_limit_n: 10.0  # N
    # -- safety
    state_timeout_s: 0.05  # s
    state_abs_limits: [10.0, 100.0, 10.0, 1000.0]  # plant units
    state_stamp_check: true
    state_future_tolerance_s: 0.01  # s
    # -- model
    model_params.m: 0.46  # kg
    model_params.M: 1.41  # kg
    model_params.r1: 0.121  # m
    model_params.r2: 0.095  # m
    model_params.I: 0.15  # kg m^2
    model_params.B: 5.0  # N s/m
    model_params.mu: 0.02  # N m s
    model_params.g: 9.81  # m/s^2
    model_params.track_limit: 0.4  # m
    model_params.tilt_limit: 0.20943951023931956  # rad
    # -- estimator
    state_estimator: 'none'
    cart_counts_per_m: 20000.0  # counts/m
    wedge_counts_per_rad: 2607.5945876176133  # counts/rad
    estimator_velocity_bandwidth_hz: 40.0  # Hz
    estimator_accel_psd: [0.001, 0.01]  # (m/s^2)^2 s, (rad/s^2)^2 s
    estimator_force_psd_n2s: 10.0  # N^2 s
    estimator_actuation_delay_s: 0.0  # s
    estimator_disturbance_psd: [0.0, 0.0]  # (m/s^3)^2 s, (rad/s^3)^2 s
    levant_accel_bound: [50.0, 200.0]  # m/s^2, rad/s^2
    model_health_check: true
    model_health_window_s: 1.0  # s
    model_health_fail_counts: 20.0  # counts
    model_health_recover_counts: 5.0  # counts
    model_health_recover_window_s: 0.25  # s
    model_health_recover_s: 2.0  # s
    model_health_region: [0.05, 0.05]  # m, rad
    model_health_region_timeout_s: 3.0  # s
    # -- excitation
    excitation_signal: 'multisine'
    excitation_amplitude_n: 1.0  # N
    excitation_band_hz: [0.2, 3.0]  # Hz
    excitation_duration_s: 30.0  # s
    excitation_seed: 0
    # -- wiring
    cart_joint: 'cart_joint'
    wedge_joint: 'wedge_joint'
    command_topic: '/effort_controller/commands'
    actuator_enabled_topic: '/seesaw_can_bridge/drive_enabled'
    # -- surface
    surface_design: 'manual'
    sliding_poles_per_s: [2.3802, 2.947, 3.4031]  # 1/s
    fallback_sliding_poles_per_s: [3.537, 4.58, 0.5948]  # 1/s
    main_pair: 1
    c1: 3.208  # 1/s
    c2: 6.154  # 1/s
    phi_z: 6.122  # unit of s2
    z_max: 1.723  # unit of the main position
    z_sign: -1
    b1_sign: 1
    phi1: 0.3971  # unit of s1
    s1_dot_filter_tau_s: 0.02124  # s
    reach_rate_per_s: 2.0  # 1/s
    equivalent_control: 'none'
    # -- dsmfnnc
    eta_theta_per_s: 105.9  # 1/s
    eta_k_per_s: 2.257  # 1/s
    theta_leak_per_s: 0.02  # 1/s
    fnn_hold_after_stop_s: 0.3  # s
    k_hat_leak_per_s: 0.01  # 1/s
    k_hat_init_n: 4.1  # N
    k_hat_max_n: 20.0  # N
    theta_max_n: 50.0  # N
    dead_zone: 0.001303
    adapt_when_saturated: false
    weights_file: ''
    # -- fnn
    fnn_terms_s1: 5
    fnn_terms_s1_dot: 5
    fnn_s1_range: 0.6397  # unit of s1
    fnn_s1_dot_range: 11.48  # unit of s1 per s
    fnn_width_scale: 1.0
    # -- dsmc
    dsmc_gain_n: 5.0  # N
    # -- dfsmc
    dfsmc_gain_n: 10.0  # N
    dfsmc_phi: 1.0  # unit of s1
    # -- smc
    smc_gain_n: 5.0  # N
    smc_phi: 0.2  # unit of s
    # -- lqr
    lqr_q: [100.0, 1.0, 100.0, 1.0]
    lqr_r: 0.1  # 1/N^2
    # -- node
    autostart: true
    signals_every_n: 5
    diagnostics_period_s: 1.0  # s
    lockstep_state_wait_s: 0.0  # s
    realtime_priority: 0
    cpu_affinity: ''
