"""
Fresh joint states among a flood of old-stamped ones (test helper): ``js_flood.py SECONDS AGE_S OLD_PER_FRESH``.

Every 2 ms one fresh state (x 0.02 m, theta 0.01 rad, stamped now) and OLD_PER_FRESH more stamped AGE_S in the
past: a source gone wrong, or a link delivering what the kernel queued while it was down.  Behind schedule it
skips ahead rather than bursting.  Prints JSON lines: ``{"start": t}`` once the controller matched (monotonic
clock, shared by the processes of one machine), then ``{"end": t, "old": N, "fresh": N, "max_fresh_gap_s": g}``.
"""
from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState

PERIOD_S = 0.002


def _stamped(msg: JointState, t_ns: int) -> JointState:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    return msg


def main() -> int:
    seconds, age_s, old_per_fresh = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    rclpy.init(args=sys.argv)
    node = rclpy.create_node('js_flood')
    pub = node.create_publisher(JointState, '/joint_states', qos_profile_sensor_data)
    msg = JointState(name=['cart_joint', 'wedge_joint'], position=[0.02, 0.01], velocity=[0.0, 0.0])
    end = time.monotonic() + 30.0           # a lost DDS announcement delays the match by 3 s
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.01)
    if pub.get_subscription_count() == 0:
        print(json.dumps({'error': 'no subscriber on /joint_states within 30 s'}), flush=True)
        return 1
    time.sleep(0.2)                         # the count is the writer's: let the reader's side match as well
    old = fresh = 0
    max_gap = 0.0
    t0 = nxt = last = time.monotonic()
    print(json.dumps({'start': t0}), flush=True)
    while time.monotonic() - t0 < seconds:
        pub.publish(_stamped(msg, time.time_ns()))
        now = time.monotonic()
        max_gap, last = max(max_gap, now - last), now
        fresh += 1
        for _ in range(old_per_fresh):
            pub.publish(_stamped(msg, time.time_ns() - int(age_s * 1e9)))
            old += 1
        nxt = max(nxt + PERIOD_S, time.monotonic())
        time.sleep(max(0.0, nxt - time.monotonic()))
    print(json.dumps({'end': time.monotonic(), 'old': old, 'fresh': fresh, 'max_fresh_gap_s': max_gap}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
