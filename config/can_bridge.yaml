# seesaw_can_bridge: shipped defaults for the physical rig on socketcan can0 (see docs/can.md for units,
# ranges and the other interfaces; every parameter is defined in dsmfnnc_ros/can/params.py).
# Rehearsal over a pty link: -p interface:=serial -p channel:=/tmp/seesaw_link/bridge
seesaw_can_bridge:
  ros__parameters:
    # -- bus
    interface: 'socketcan'
    channel: 'can0'
    bitrate: 1000000  # bit/s
    bus_kwargs: '{}'
    reopen_min_s: 0.05  # s
    reopen_max_s: 1.0  # s
    tx_error_reopen_s: 0.2  # s
    rx_silence_reopen_s: 1.0  # s
    # -- frames
    dbc_file: ''
    encoder_frame: 'EncoderState'
    encoder_cart_signal: 'cart_counts'
    encoder_wedge_signal: 'wedge_counts'
    status_frame: 'DriveStatus'
    status_state_signal: 'state'
    status_fault_signal: 'fault_code'
    status_current_signal: 'current_mA'
    status_counter_signal: 'counter'
    command_frame: 'DriveCommand'
    command_force_signal: 'force_mN'
    command_enable_signal: 'enable'
    command_counter_signal: 'counter'
    force_n_per_unit: 0.001  # N
    current_a_per_unit: 0.001  # A
    cart_counts_per_m: 20000.0  # counts/m
    wedge_counts_per_rad: 2607.5945876176133  # counts/rad
    # -- ros
    cart_joint: 'cart_joint'
    wedge_joint: 'wedge_joint'
    joint_states_topic: '/joint_states'
    command_topic: '/effort_controller/commands'
    publish_divider: 1
    # -- safety
    command_rate_hz: 500.0  # Hz
    command_timeout_s: 0.05  # s
    force_limit_n: 10.0  # N
    auto_rearm: true  # false: after a drive fault, enable stays 0 until ~/rearm (docs/can.md, safety checklist)
    tx_stall_warn_s: 0.02  # s
    shutdown_frames: 3
    encoder_timeout_s: 0.05  # s
    max_sample_age_s: 0.03  # s: older encoder samples are not published (a backlog after a reconnect)
    # -- velocity
    velocity_bandwidth_hz: 40.0  # Hz
    velocity_reset_gap_s: 0.1  # s
    # -- ros
    diagnostics_period_s: 1.0  # s
    realtime_priority: 0  # normal scheduling; > 0: SCHED_FIFO of the receive and command threads (README)
    cpu_affinity: ''      # the CPUs of the whole process ('1', '2-3'); '' = as started (README, "The real-time path")
