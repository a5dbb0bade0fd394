# can_controller on a core of its own: given after the three files of can_controller,
#   can_controller --ros-args --params-file can_bridge.yaml --params-file controller.yaml \
#       --params-file can_controller.yaml --params-file can_controller_isolated.yaml
# The whole process (every thread: the loop, the bridge's receive and command threads, Fast DDS's) on CPU 1
# (cpu_affinity), and the loop path under SCHED_FIFO 50 (realtime_priority; needs root, CAP_SYS_NICE or an rtprio
# limit, else one warning and normal scheduling).  Only where CPU 1 is the loop's: keep every other process off it
# (isolcpus=1 on the kernel command line, systemd's CPUAffinity=0 in /etc/systemd/system.conf, or
# taskset -a -p -c 0 PID), or its SCHED_FIFO threads starve them: on two shared cores, unpinned, they starved a rig
# stand-in beside a CPU hog in 9 of 11 runs.  Measured here (bench/reaction.py --isolate, README "The real-time
# path"): the reaction's tail about halved against the shipped scheduling; test_realtime.py runs it beside a hog.
dsmfnnc_controller:
  ros__parameters:
    cpu_affinity: '1'                # the CPU of the whole process
    realtime_priority: 50            # the loop's thread and the middleware's receive threads
seesaw_can_bridge:
  ros__parameters:
    realtime_priority: 50            # the receive and command threads, as the loop
