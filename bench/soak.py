"""
Soak: sim_plant + controller (+ dsmfnnc-record) at the shipped rate for N minutes.  Not a test.

    python bench/soak.py --minutes 30 [--no-record]

Beside the nodes runs ``bench/bare_fifo_loop.py``, a bare Python loop (no ROS) at the controller's rate and
SCHED_FIFO priority: the machine's floor. Prints per process the RSS at the start (after a 60 s warm-up, or 10 % of
a shorter run) and at the end and its growth; the controller's missed periods (its diagnostics, ``missed_periods``
per window) against the periods of the run; the p99 period error (worst and median window); the recorder's bag size
per minute; whether the loop stayed settled (the sim's true state inside the settling bands in every window after
the first 10 s; ``~/diagnostics`` of ``seesaw_sim``). Localhost-only discovery on a private ROS_DOMAIN_ID.
"""
from __future__ import annotations

import os
import random

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = os.environ.get('DSMFNNC_DOMAIN_ID') or str(random.SystemRandom().randint(101, 200))
from dsmfnnc_ros.dds import apply_transport_defaults  # noqa: E402

apply_transport_defaults()

import argparse  # noqa: E402, I100
import json  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from dsmfnnc_ros.proc import stop_processes  # noqa: E402
import psutil  # noqa: E402
import rclpy  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RATE_HZ = 500.0
CART_BAND_M, WEDGE_BAND_RAD = 0.01, math.radians(0.5)


def steal_s() -> float:
    """Time the hypervisor took from this machine's CPUs since boot (``steal`` of /proc/stat), s summed over CPUs."""
    try:
        with open('/proc/stat') as fh:
            fields = fh.readline().split()
        return int(fields[8]) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return math.nan


def shipped_priority() -> int:
    """Return the controller's ``realtime_priority`` in config/controller.yaml (the bare loop takes the same)."""
    import yaml
    cfg = yaml.safe_load((REPO / 'config' / 'controller.yaml').read_text())
    return int(next(iter(cfg.values()))['ros__parameters'].get('realtime_priority', 0))


def windows_end(ctl) -> float:
    """Return the time of the controller's last diagnostics window (monotonic, s)."""
    return ctl[-1][0] if ctl else math.inf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--minutes', type=float, default=30.0)
    ap.add_argument('--no-record', action='store_true', help='without dsmfnnc-record')
    ap.add_argument('--out', help='bag directory (default: a temporary one, removed at the end)')
    ap.add_argument('--sim-rate', type=float, default=None, help='sim_plant publish_rate_hz (default: its config)')
    ap.add_argument('--controller-nice', type=int, default=0,
                    help='niceness of the controller process (negative: ahead of the others; needs the right to)')
    ap.add_argument('--sim-param', action='append', default=[], metavar='NAME:=VALUE',
                    help='a sim_plant parameter over config/sim_plant.yaml (e.g. realtime_priority:=40)')
    ap.add_argument('-p', '--controller-param', action='append', default=[], metavar='NAME:=VALUE',
                    help='a controller parameter over config/controller.yaml (e.g. realtime_priority:=50)')
    a = ap.parse_args()
    seconds = a.minutes * 60.0
    rclpy.init()
    node = rclpy.create_node('soak_probe')
    ctl, sim = [], []

    def on_diag(msg):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name.startswith('dsmfnnc_controller'):
                ctl.append((time.monotonic(), values))
            elif st.name.startswith('seesaw_sim'):
                sim.append((time.monotonic(), values))
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + [os.environ.get('PYTHONPATH', '')]))
    tmp = tempfile.TemporaryDirectory()
    bag = Path(a.out) if a.out else Path(tmp.name) / 'soak'
    sim_rate = ['-p', f'publish_rate_hz:={a.sim_rate}'] if a.sim_rate else []
    sim_rate += [arg for p in a.sim_param for arg in ('-p', p)]
    cmds = {'sim_plant': ['sim_plant_node.node', '--ros-args', '--params-file',
                          str(REPO / 'config' / 'sim_plant.yaml'), *sim_rate],
            'controller': ['dsmfnnc_ros.controller_node', '--ros-args', '--params-file',
                           str(REPO / 'config' / 'controller.yaml'),
                           *[arg for p in a.controller_param for arg in ('-p', p)]]}
    if not a.no_record:
        cmds = {'recorder': ['dsmfnnc_ros.record.recorder_node', '--out', str(bag)], **cmds}
    procs = {}
    for name, cmd in cmds.items():
        nice = a.controller_nice if name == 'controller' else 0
        procs[name] = subprocess.Popen([sys.executable, '-m', *cmd], env=env, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.STDOUT,
                                       preexec_fn=(lambda n=nice: os.nice(n)) if nice else None)
        if name == 'recorder':
            time.sleep(2.0)                       # subscribed before the run starts
    bare_priority = next((int(p.split(':=')[1]) for p in a.controller_param if p.startswith('realtime_priority:=')),
                         shipped_priority())
    bare = subprocess.Popen([sys.executable, str(REPO / 'bench' / 'bare_fifo_loop.py'), '--rate-hz', str(RATE_HZ),
                             '--priority', str(bare_priority), '--seconds', str(seconds + 5.0)],
                            stdout=subprocess.PIPE, text=True)
    bare_lines: list[dict] = []
    threading.Thread(target=lambda: bare_lines.extend(json.loads(ln) for ln in bare.stdout), daemon=True).start()
    ps = {k: psutil.Process(p.pid) for k, p in procs.items()}
    ps['bare loop'] = psutil.Process(bare.pid)
    warmup = min(60.0, 0.1 * seconds)
    t0 = time.monotonic()
    rss0 = None
    bag_at_warmup = 0
    try:
        while time.monotonic() - t0 < seconds:
            rclpy.spin_once(node, timeout_sec=0.1)
            if rss0 is None and time.monotonic() - t0 >= warmup:
                rss0 = {k: p.memory_info().rss for k, p in ps.items()}
                cpu0 = {k: sum(p.cpu_times()[:2]) for k, p in ps.items()}
                t_cpu0 = time.monotonic()
                steal0 = steal_s()
                bag_at_warmup = sum(f.stat().st_size for f in bag.glob('*.mcap')) if bag.exists() else 0
        rss1 = {k: p.memory_info().rss for k, p in ps.items()}
        cpu = {k: (sum(p.cpu_times()[:2]) - cpu0[k]) / (time.monotonic() - t_cpu0) for k, p in ps.items()}
        bag_bytes = sum(f.stat().st_size for f in bag.glob('*.mcap')) if bag.exists() else 0
        steal = steal_s() - steal0
    finally:
        codes = stop_processes(list(procs.values())[::-1])
        bare.kill()
        bare.wait()
    node.destroy_node()
    rclpy.shutdown()
    span_min = (seconds - warmup) / 60.0
    print(f'soak: {a.minutes:g} min, sim_plant + controller{"" if a.no_record else " + dsmfnnc-record"}'
          f'{f" (controller nice {a.controller_nice})" if a.controller_nice else ""}'
          f'{f" (controller {a.controller_param})" if a.controller_param else ""}'
          f'{f" (sim_plant {a.sim_param})" if a.sim_param else ""}; exits {codes}')
    for k in ps:
        print(f'  RSS {k}: {rss0[k] / 2**20:.1f} MiB after {warmup:.0f} s -> {rss1[k] / 2**20:.1f} MiB at the end '
              f'({(rss1[k] - rss0[k]) / 2**20:+.2f} MiB); CPU {100 * cpu[k]:.0f} % of a core')
    print(f'  hypervisor steal during the run (after the warm-up): {steal:.2f} s over {os.cpu_count()} CPUs '
          f'({100 * steal / ((seconds - warmup) * (os.cpu_count() or 1)):.3f} % of their time)')
    windows = [v for t, v in ctl if t - t0 > warmup / 2]
    if not windows:
        print('no diagnostics from the controller')
        return 1
    missed = sum(float(v.get('missed_periods', 0)) for v in windows)
    per_window = sorted((int(float(v.get('missed_periods', 0))) for v in windows), reverse=True)
    covered = sum(float(v['rate_hz_achieved']) for v in windows)      # cycles per ~1 s window
    p99 = [float(v['period_error_p99_ms']) for v in windows]
    stale = windows[-1].get('stale_events')
    print(f'  controller: {len(windows)} windows, missed periods {missed:.0f} of {covered + missed:.0f} '
          f'({100 * missed / max(covered + missed, 1):.3f} %), p99 period error median '
          f'{statistics.median(p99):.3f} ms, '
          f'worst window {max(p99):.3f} ms, lowest rate {min(float(v["rate_hz_achieved"]) for v in windows):.0f} Hz, '
          f'stale events {stale}; most missed in one window {per_window[:5]}, windows with none '
          f'{sum(1 for n in per_window if n == 0)}')
    long_ctl = sum(float(v.get('long_periods', 'nan')) for v in windows)
    deadline = sum(float(v.get('deadline_steps', 'nan')) for v in windows)
    print(f'  controller: long periods (a gap of k periods, rounded, counts k - 1) {long_ctl:.0f} '
          f'({100 * long_ctl / max(covered + missed, 1):.3f} %), steps no state triggered (deadline) {deadline:.0f}')
    floor = [w for w in bare_lines if 't' in w and w['t'] - t0 > warmup / 2 and w['t'] <= windows_end(ctl)]
    if floor:
        bare_missed = sum(w['missed_periods'] for w in floor)
        bare_ticks = sum(w['ticks'] for w in floor)
        ratio = missed / max(covered + missed, 1) / max(bare_missed / max(bare_ticks + bare_missed, 1), 1e-12)
        print(f'  bare loop ({bare_lines[0].get("scheduling")}, no ROS, same rate): {len(floor)} windows, missed '
              f'periods {bare_missed} of {bare_ticks + bare_missed} '
              f'({100 * bare_missed / max(bare_ticks + bare_missed, 1):.3f} %), p99 period error median '
              f'{statistics.median(w["period_error_p99_ms"] for w in floor):.3f} ms, worst window '
              f'{max(w["period_error_p99_ms"] for w in floor):.3f} ms, longest period '
              f'{max(w["period_max_ms"] for w in floor):.1f} ms, long periods '
              f'{sum(w["long_periods"] for w in floor)}')
        print(f'  controller missed periods / those of the bare loop: {ratio:.2f}x (target <= 1.5x)'
              if bare_missed else '  the bare loop missed no period: the ratio is not defined')
    rss_growth = {k: (rss1[k] - rss0[k]) / 2**20 for k in ps}
    print(f'  RSS growth < 5 MiB in every process: {all(g < 5.0 for g in rss_growth.values())} '
          f'(largest {max(rss_growth.values()):+.2f} MiB)')
    sim_max = [(t, float(v.get('period_max_ms', 'nan'))) for t, v in sim if t - t0 > warmup / 2]
    if sim_max:
        worst = sorted((m for _, m in sim_max if math.isfinite(m)), reverse=True)[:5]
        print(f'  sim_plant: longest tick gaps (ms, worst windows) {[round(m, 1) for m in worst]}, overruns '
              f'{sim[-1][1].get("overruns")}')
    for (t, v) in [(t, v) for t, v in ctl if t - t0 > warmup / 2 and v.get('stale_events_in_window', '0') != '0']:
        near = [round(m, 1) for ts, m in sim_max if abs(ts - t) < 1.5]
        floor_near = [round(w['period_max_ms'], 1) for w in floor if abs(w['t'] - t) < 1.5]
        print(f'  stale event at {t - t0:.1f} s: controller period max {v.get("period_max_ms")} ms, state age '
              f'{v.get("state_age_ms")} ms, sim tick gaps nearby {near} ms, bare loop longest periods nearby '
              f'{floor_near} ms')
    unsettled = 0
    for t, v in sim:
        if t - t0 < 10.0 or 'state' not in v:
            continue
        x = [float(s) for s in v['state'].split()]
        if abs(x[0]) > CART_BAND_M or abs(x[2]) > WEDGE_BAND_RAD:
            unsettled += 1
    print(f'  loop settled in {len([1 for t, _ in sim if t - t0 >= 10.0]) - unsettled} of '
          f'{len([1 for t, _ in sim if t - t0 >= 10.0])} sim windows after 10 s')
    if not a.no_record:
        per_min = (bag_bytes - bag_at_warmup) / 2**20 / span_min
        print(f'  bag: {bag_bytes / 2**20:.1f} MiB, {per_min:.2f} MiB per minute')
    tmp.cleanup()
    return 0


if __name__ == '__main__':
    sys.exit(main())
