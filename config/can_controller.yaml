# can_controller (the CAN bridge and the controller in one process): what differs from can_bridge.yaml and
# controller.yaml, given after them:
#   can_controller --ros-args --params-file can_bridge.yaml --params-file controller.yaml \
#       --params-file can_controller.yaml
# The loop path has no DDS hop here, so the controller steps on every 1 kHz encoder frame (a 500 Hz loop passes
# over every other frame: a step in that frame waits 1 ms for the next), and the bridge sends a command frame as
# each command comes (its command frames are at least half a 1/command_rate_hz apart: at 500 Hz against 1 kHz
# commands every jitter of the loop queued them).  Both nodes at normal scheduling: with realtime_priority 50 the
# one process's SCHED_FIFO threads starved the rig stand-in beside a CPU hog in 9 of 11 runs here (3-33 of its ticks
# more than 10 ms late), at normal scheduling in none of 9.  bench/reaction.py --one-process, docs/can.md.
dsmfnnc_controller:
  ros__parameters:
    rate_hz: 1000.0                  # Hz, = the rig's encoder_rate_hz
    realtime_priority: 0             # normal scheduling (see above)
seesaw_can_bridge:
  ros__parameters:
    command_rate_hz: 1000.0          # Hz, keep-alive rate; command frames at most two per 1/command_rate_hz
    realtime_priority: 0             # normal scheduling (see above)
