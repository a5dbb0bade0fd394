# seesaw_sim: the simulated seesaw (see docs/ros_nodes.md for every parameter).
seesaw_sim:
  ros__parameters:
    plant: 'seesaw_lagrange'
    publish_rate_hz: 1000.0          # Hz, joint states and physics tick
    physics_substeps: 2              # RK4 steps per tick (h = 0.5 ms)
    max_catchup_s: 0.1               # s
    command_topic: '/effort_controller/commands'
    command_timeout_s: 0.1           # s, older commands -> 0 N
    cart_joint: 'cart_joint'
    wedge_joint: 'wedge_joint'
    x0: [0.25, 0.0, -0.17453292519943295, 0.0]   # x m, x_dot m/s, theta rad (-10 deg), theta_dot rad/s
    disturbance: 'none'              # e.g. 'sin:0.5,3' (N)
    sensor_model: 'exact'            # 'rig': integer encoder counts + the CAN bridge's velocity filter
    sensor_position_quantum: [0.0, 0.0, 0.0, 0.0]
    sensor_noise_std: [0.0, 0.0, 0.0, 0.0]
    sensor_seed: 0
    start_on_command: true          # hold x0 until the first non-zero command (then t = 0)
    trajectory_file: ''
    realtime_priority: 0            # normal scheduling: SCHED_FIFO 40 gave no steadier loop here (README, Soak)
    cpu_affinity: ''                # the CPUs of the whole process ('0', '2-3'); '' = as started
    # plant parameter overrides, e.g. (nominal values of dsmfnnc_ros/models/seesaw_lagrange.py if absent)
    # plant_params:  {I: 0.1, B: 3.0}
