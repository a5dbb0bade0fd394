"""
Reaction benchmark (not a test): an encoder step at the rig -> the first reacting DriveCommand frame at the rig.

    python bench/reaction.py [--steps 200] [--counts 40] [--rate-hz 500] [--one-process [--isolate] | --echo]
                             [--listener] [-p CONTROLLER_PARAM:=VALUE ...] [-b BRIDGE_PARAM:=VALUE ...]

This process plays the rig on the rehearsal link (``ptylink``, python-can's ``serial`` interface, the bulk reader):
EncoderState frames at 1 kHz from a SCHED_FIFO thread (where allowed), DriveStatus "enabled" at 100 Hz, and the
DriveCommand frames received on a ``can.Notifier`` thread (SCHED_FIFO too: the rig's side is hardware), each with its
arrival time.  ``--isolate``: ``config/can_controller_isolated.yaml`` after the three files (can_controller on CPU 1
under SCHED_FIFO 50), this process and the link's relay on the other CPUs. ``can_bridge`` and the
``controller`` (``--one-process``: the one ``can_controller`` process) run as shipped (``--rate-hz`` sets the
controller's ``rate_hz``); the controller's adaptation rates are 0 so that a seesaw that does not move (the counts
are this script's) cannot wind the law up, and the force answers the state alone. Every 150 ms the wedge counts step
by ``--counts`` (alternately up and back), at a random phase of the 1 kHz frame clock; the reaction time of a step
is from the write of its first frame to the arrival of the first DriveCommand frame whose force differs from the
last one before the step by more than 0.05 N. The two pty hops of the relay stand for the CAN bus (a 1 Mbit/s bus
adds ~0.1 ms per frame). Prints p50 / p90 / p99 / max (issue 18's targets: p50 <= 1.0 ms, p99 <= 2.0 ms) and the
split into the steps taken at once and those that waited for the controller's next tick. Localhost discovery, a
private ROS_DOMAIN_ID.
"""
from __future__ import annotations

import argparse
import collections
import os
from pathlib import Path
import random
import statistics
import tempfile
import threading
import time

import benchlib  # noqa: I100 - the network rule and the DDS defaults, before anything imports rclpy
import can

from dsmfnnc_ros.can.frames import DRIVE_ENABLED, DriveCommand, FrameMap
from dsmfnnc_ros.can.link import CanLink
from dsmfnnc_ros.can.ptylink import PtyLinkProcess
from dsmfnnc_ros.node_common import set_realtime_priority
from dsmfnnc_ros.params.schema import parse_cpu_list
from dsmfnnc_ros.proc import stop_processes
import yaml

REPO = benchlib.REPO
REACT_N = 0.05


class BenchRig:
    """The rig's side of the link: encoder and status frames out, command frames in (with arrival times)."""

    def __init__(self, channel: str, step_counts: int):
        self.frames = FrameMap()
        self.commands: list[tuple[float, float]] = []      # (arrival monotonic, force N)
        self.link = CanLink('serial', channel, None, {'timeout': 0.05}, self._on_frame, rx_silence_reopen_s=0)
        self.step_counts = step_counts
        self.wedge_counts = 0
        self.step_written: list[float] = []
        self._step_request = None
        self._rx_priority_set = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._send, daemon=True)

    def start(self):
        self.link.start()
        if not self.link.wait_up(5.0):
            raise SystemExit('the rig side of the link did not open')
        self._thread.start()
        return self

    def _on_frame(self, msg: can.Message, arrival: float) -> None:
        if not self._rx_priority_set:       # the rig's receive side is hardware too: timed as soon as it can be
            self._rx_priority_set = True
            set_realtime_priority(60)
        d = self.frames.decode(msg)
        if isinstance(d, DriveCommand) and d.enable:
            self.commands.append((time.monotonic(), d.force_n))

    def request_step(self, counts: int) -> None:
        self._step_request = counts

    def _send(self) -> None:
        set_realtime_priority(60)
        period = 0.001
        t = time.monotonic()
        k = 0
        while not self._stop.is_set():
            t += period
            delay = t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            stepped = self._step_request is not None
            if stepped:
                self.wedge_counts, self._step_request = self._step_request, None
            ts = time.monotonic()
            self.link.send(self.frames.encode_encoder(0.0, self.wedge_counts / self.frames.wedge_counts_per_rad,
                                                      timestamp=ts))
            if stepped:
                self.step_written.append(ts)
            if k % 10 == 0:
                self.link.send(self.frames.encode_status(DRIVE_ENABLED, 0, 0.0, k // 10, timestamp=ts))
            k += 1

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.link.close()


LISTENER = r"""
import sys, time, rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from dsmfnnc_ros.node_common import set_realtime_priority
set_realtime_priority(55)
rclpy.init()
n = rclpy.create_node('bench_reaction_listener')
out = open(sys.argv[1], 'w', buffering=1 << 20)
n.create_subscription(JointState, '/joint_states', lambda m: out.write(f's {time.monotonic()} {m.position[1]}\n'),
                      qos_profile_sensor_data)
n.create_subscription(Float64MultiArray, '/effort_controller/commands',
                      lambda m: out.write(f'c {time.monotonic()} {m.data[0]}\n'), qos_profile_sensor_data)
try:
    rclpy.spin(n)
except BaseException:
    pass
out.close()
"""


ECHO = r"""
import sys, threading, time
from dsmfnnc_ros.can.frames import EncoderSample, FrameMap
from dsmfnnc_ros.can.link import CanLink
from dsmfnnc_ros.node_common import set_realtime_priority
frames = FrameMap()
counter = [0]
def on_frame(msg, arrival):
    d = frames.decode(msg)
    if isinstance(d, EncoderSample):
        counter[0] = (counter[0] + 1) % 256
        link.send(frames.encode_command(d.wedge_rad * 10.0, True, counter[0]))
set_realtime_priority(50)
link = CanLink('serial', sys.argv[1], None, {'timeout': 0.05}, on_frame, rx_silence_reopen_s=0)
link.start()
try:
    threading.Event().wait()
except BaseException:
    pass
link.close()
"""


def hops(path: Path, t_steps: list[float]) -> tuple[list[float], list[float]]:
    """
    Return (step -> first joint state with the new wedge value, step -> first changed command), seconds.

    As seen by a listener process (a third subscriber beside the controller and the bridge).
    """
    states, cmds = [], []
    for line in path.read_text().splitlines():
        kind, t, v = line.split()
        (states if kind == 's' else cmds).append((float(t), float(v)))
    out = ([], [])
    for t0 in t_steps:
        for seq, tol, acc in ((states, 1e-6, out[0]), (cmds, REACT_N, out[1])):
            before = [v for t, v in seq if t < t0]
            if before:
                first = next((t for t, v in seq if t >= t0 and abs(v - before[-1]) > tol), None)
                if first is not None:
                    acc.append(first - t0)
    return out


def reaction_times(rig: BenchRig, t_steps: list[float]) -> list[float]:
    out = []
    cmds = list(rig.commands)
    for t0 in t_steps:
        before = [f for t, f in cmds if t < t0]
        if not before:
            continue
        ref = before[-1]
        after = next((t for t, f in cmds if t >= t0 and abs(f - ref) > REACT_N), None)
        if after is not None and after - t0 < 0.1:
            out.append(after - t0)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description='encoder step at the rig -> first reacting DriveCommand frame')
    ap.add_argument('--steps', type=int, default=200)
    ap.add_argument('--counts', type=int, default=40)
    ap.add_argument('--rate-hz', type=float, default=None, help="the controller's rate_hz (default: shipped)")
    ap.add_argument('--listener', action='store_true', help='a third subscriber process timing the two DDS hops '
                    '(it adds a reader to each topic and a process to the two cores)')
    ap.add_argument('--one-process', action='store_true', help='can_controller with the shipped three files '
                    '(config/can_controller.yaml last: 1 kHz): the bridge and the controller in one process')
    ap.add_argument('--echo', action='store_true', help="the link's floor: no ROS, a process on the bridge's end of "
                    'the link answers each encoder frame at once with a DriveCommand frame (force: the wedge angle)')
    ap.add_argument('--isolate', action='store_true', help='with --one-process: config/can_controller_isolated.yaml '
                    'after the three files (the process on its CPU under SCHED_FIFO 50), and this process and the '
                    "link's relay - the rig's hardware - pinned to the other CPUs, as that file asks")
    ap.add_argument('-p', dest='params', action='append', default=[], help='controller NAME:=VALUE')
    ap.add_argument('-b', dest='bridge_params', action='append', default=[], help='can_bridge NAME:=VALUE')
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix='bench_reaction-'))
    print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]} (localhost only); cores: {os.cpu_count()}; logs {tmp}')
    rig_cpus = None
    isolated = REPO / 'config' / 'can_controller_isolated.yaml'
    if a.isolate:
        loop_cpus = parse_cpu_list(yaml.safe_load(isolated.read_text())['dsmfnnc_controller']['ros__parameters']
                                   ['cpu_affinity'])
        rig_cpus = set(range(os.cpu_count() or 1)) - loop_cpus
        if not a.one_process or not rig_cpus or not loop_cpus < set(range(os.cpu_count() or 1)):
            raise SystemExit(f'--isolate: with --one-process, on a machine with CPU {sorted(loop_cpus)} and another')
        benchlib.pin_processes([os.getpid()], rig_cpus)             # the rig's threads start below: they inherit
    link = PtyLinkProcess(tmp / 'link', nice=-10, fifo_priority=70)
    rig = BenchRig(link.path('rig'), a.counts).start()
    prefix = 'dsmfnnc_controller:' if a.one_process else ''         # one process: parameters go by node
    extra = ['-p', f'{prefix}eta_theta_per_s:=0.0', '-p', f'{prefix}eta_k_per_s:=0.0']
    if a.rate_hz:
        extra += ['-p', f'{prefix}rate_hz:={a.rate_hz}']
    for p in a.params:
        extra += ['-p', prefix + p]
    if a.echo:
        bridge = None
        controller = benchlib.spawn(['-c', ECHO, link.path('bridge')], open(tmp / 'echo.log', 'w'))
    elif a.one_process:
        bridge = None
        controller = benchlib.spawn(['-m', 'dsmfnnc_ros.can.can_controller', '--ros-args', '--params-file',
                                     str(REPO / 'config' / 'can_bridge.yaml'), '--params-file',
                                     str(REPO / 'config' / 'controller.yaml'), '--params-file',
                                     str(REPO / 'config' / 'can_controller.yaml'),
                                     *(('--params-file', str(isolated)) if a.isolate else ()),
                                     '-p', 'seesaw_can_bridge:interface:=serial',
                                     '-p', f'seesaw_can_bridge:channel:={link.path("bridge")}', *extra,
                                     *[x for b in a.bridge_params for x in ('-p', 'seesaw_can_bridge:' + b)]],
                                    open(tmp / 'can_controller.log', 'w'))
    else:
        bridge = benchlib.spawn(['-m', 'dsmfnnc_ros.can.bridge_node', '--ros-args', '--params-file',
                                 str(REPO / 'config' / 'can_bridge.yaml'), '-p', 'interface:=serial',
                                 '-p', f'channel:={link.path("bridge")}',
                                 *[x for b in a.bridge_params for x in ('-p', b)]], open(tmp / 'can_bridge.log', 'w'))
        controller = benchlib.spawn(['-m', 'dsmfnnc_ros.controller_node', '--ros-args', '--params-file',
                                     str(REPO / 'config' / 'controller.yaml'), *extra],
                                    open(tmp / 'controller.log', 'w'))
    rng = random.Random(0)
    listener = (benchlib.spawn(['-c', LISTENER, str(tmp / 'listener.txt')], open(tmp / 'listener.log', 'w'))
                if a.listener else None)
    try:
        deadline = time.monotonic() + 30
        while not rig.commands and time.monotonic() < deadline:
            time.sleep(0.05)
        if not rig.commands:
            raise SystemExit(f'no enabled DriveCommand frame within 30 s (logs {tmp})')
        if rig_cpus is not None:                                    # the relay's threads, all started by now
            benchlib.pin_processes([link.proc.pid], rig_cpus)
        time.sleep(1.0)
        up = True
        for _ in range(a.steps):
            time.sleep(0.15 + rng.random() * 0.001)
            rig.request_step(a.counts if up else 0)
            up = not up
        time.sleep(0.2)
    finally:
        stop_processes([p for p in (controller, bridge, listener) if p is not None])
        rig.close()
        link.close()
    rt = sorted(reaction_times(rig, rig.step_written))
    if not rt:
        raise SystemExit(f'no reaction measured (logs {tmp})')
    ms = [r * 1e3 for r in rt]

    def q(p):
        return ms[min(len(ms) - 1, int(p * len(ms)))]
    print(f'{len(ms)} of {len(rig.step_written)} steps answered: reaction p50 {q(0.5):.2f} ms, p90 {q(0.9):.2f} ms, '
          f'p99 {q(0.99):.2f} ms, max {ms[-1]:.2f} ms, mean {statistics.mean(ms):.2f} ms '
          '(targets p50 <= 1.0 ms, p99 <= 2.0 ms)')
    to_state, to_command = hops(tmp / 'listener.txt', rig.step_written) if a.listener else ([], [])
    for label, v in (('joint state here', to_state), ('command here', to_command)):
        if v:
            v = sorted(x * 1e3 for x in v)
            print(f'  step -> {label}: p50 {v[len(v) // 2]:.2f} ms, p90 {v[int(0.9 * len(v))]:.2f} ms '
                  f'(a subscriber in this process)')
    bins = sorted(collections.Counter(int(v * 2) for v in ms).items())
    print('  histogram (ms): ' + '  '.join(f'{lo / 2:.1f}-{(lo + 1) / 2:.1f}: {n}' for lo, n in bins))


if __name__ == '__main__':
    main()
