# rig_emulator: the rig's CAN side in software (not a ROS node; reads this section of a params file).
# Defaults as in dsmfnnc_ros/can/params.py; see docs/can.md.  Over a pty link: -p interface:=serial -p channel:=/tmp/seesaw_link/rig
rig_emulator:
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
    # -- plant
    plant: 'seesaw_lagrange'
    x0: [0.25, 0.0, -0.17453292519943295, 0.0]  # m, m/s, rad, rad/s
    hold_until_enabled: true
    physics_rate_hz: 2000.0  # Hz
    # -- rig
    encoder_rate_hz: 1000.0  # Hz
    status_rate_hz: 100.0  # Hz
    watchdog_s: 0.05  # s
    drive_force_limit_n: 10.0  # N
    force_constant_n_per_a: 5.0  # N/A
    # -- run
    duration_s: 0.0  # s
    log_csv: ''
    log_every: 5
