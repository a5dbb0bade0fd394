"""
Issue 21's figures: what ``dsmfnnc-live`` with two clients costs the loop, its own CPU and its latency.

    python bench/live_overhead.py [--seconds 20] [--rate-hz 50] [--rounds 2]

sim_plant (real time) and the controller on the shipped files; windows of ``--seconds`` alternate without and
with ``dsmfnnc-live`` and two clients subscribed to every channel (``dsmfnnc_ros/live/client.py``).  Printed per
window: the commands per second a probe receives, the controller's achieved rate and p99 period error (its
diagnostics), and with the server: its CPU (share of one core, psutil), the clients' messages per second and the
latency from the controller's publish (the log time) to a client's receipt, p50 and p99.  The network rule and
the DDS defaults come from bench/benchlib.py (``DSMFNNC_DOMAIN_ID`` picks the domain id).
"""
from __future__ import annotations

import argparse
from pathlib import Path
import re
import statistics
import tempfile
import threading
import time

import benchlib  # noqa: I100 - the network rule and the DDS defaults, before anything imports rclpy

from dsmfnnc_ros.proc import stop_processes

ROOT = Path(__file__).resolve().parent.parent


class Watch:
    """A probe node: the commands' receipt times and the controller's latest diagnostics values."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from std_msgs.msg import Float64MultiArray
        rclpy.init()
        self.node = rclpy.create_node('bench_live_watch')
        self.commands: list[float] = []
        self.diag: list[tuple[float, dict]] = []
        self.node.create_subscription(Float64MultiArray, '/effort_controller/commands',
                                      lambda _m: self.commands.append(time.monotonic()), qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name.startswith('dsmfnnc_controller'):
                self.diag.append((time.monotonic(), {kv.key: kv.value for kv in st.values}))

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def window(self, t0: float, t1: float) -> dict:
        n = sum(1 for t in list(self.commands) if t0 <= t < t1)
        d = [v for t, v in list(self.diag) if t0 + 1.0 <= t < t1]
        return {'commands_per_s': n / (t1 - t0),
                'rate_hz': statistics.mean(float(v['rate_hz_achieved']) for v in d) if d else float('nan'),
                'p99_ms': max(float(v['period_error_p99_ms']) for v in d) if d else float('nan')}

    def close(self) -> None:
        import rclpy
        self._stop = True
        self.thread.join(2)
        self.node.destroy_node()
        rclpy.shutdown()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--seconds', type=float, default=20.0)
    ap.add_argument('--rate-hz', type=float, default=50.0)
    ap.add_argument('--rounds', type=int, default=2)
    a = ap.parse_args()
    import psutil
    from dsmfnnc_ros.live.client import FoxgloveClient
    work = Path(tempfile.mkdtemp(prefix='bench_live_'))
    cfg = ROOT / 'config'
    with open(work / 'sim.log', 'w') as s_log, open(work / 'ctl.log', 'w') as c_log:
        sim = benchlib.spawn(['-m', 'sim_plant_node.node', '--ros-args', '--params-file', str(cfg / 'sim_plant.yaml')],
                             s_log, new_session=True)
        ctl = benchlib.spawn(['-m', 'dsmfnnc_ros.controller_node', '--ros-args', '--params-file',
                              str(cfg / 'controller.yaml')], c_log, new_session=True)
        watch = Watch()
        rows = []
        try:
            time.sleep(5.0)
            for r in range(a.rounds):
                t0 = time.monotonic()
                time.sleep(a.seconds)
                rows.append(('without', watch.window(t0, time.monotonic()), None))
                log = open(work / f'live{r}.log', 'w')
                live = benchlib.spawn(['-m', 'dsmfnnc_ros.live.node', '--port', '0', '--rate-hz', str(a.rate_hz)], log,
                                      new_session=True)
                try:
                    port = None
                    for _ in range(200):
                        m = re.search(r'at ws://[\d.]+:(\d+)', (work / f'live{r}.log').read_text())
                        if m:
                            port = int(m.group(1))
                            break
                        time.sleep(0.1)
                    clients = [FoxgloveClient(f'ws://127.0.0.1:{port}') for _ in range(2)]
                    time.sleep(2.0)
                    for c in clients:
                        c.subscribe(*sorted({ch['topic'] for ch in c.channels.values()}))
                    time.sleep(2.0)
                    proc = psutil.Process(live.pid)
                    proc.cpu_percent(None)
                    t0 = time.monotonic()
                    n0 = [len(c.frames) for c in clients]
                    time.sleep(a.seconds)
                    t1 = time.monotonic()
                    cpu = proc.cpu_percent(None) / 100.0
                    w = watch.window(t0, t1)
                    sid = {c: next(s for s, ch in c.subscriptions.items()
                                   if ch['topic'] == '/effort_controller/commands') for c in clients}
                    lat = sorted((t - log_ns) * 1e-6 for c in clients for t, log_ns, _p in c.frames_of(sid[c])[-200:])
                    extra = {'cpu': cpu, 'msgs_per_s': statistics.mean(
                        (len(c.frames) - n) / (t1 - t0) for c, n in zip(clients, n0)),
                        'lat_p50_ms': statistics.median(lat), 'lat_p99_ms': lat[int(0.99 * len(lat))]}
                    rows.append(('with live + 2 clients', w, extra))
                    for c in clients:
                        c.close()
                finally:
                    stop_processes([live], timeout_s=15.0)
                    log.close()
        finally:
            watch.close()
            stop_processes([ctl, sim], timeout_s=15.0)
    print(f'{a.seconds:g} s windows, rate_hz {a.rate_hz:g}; logs in {work}')
    print('| window | commands/s | achieved rate (Hz) | p99 period error (ms) | server CPU (core) | msgs/s per '
          'client | latency p50 / p99 (ms) |')
    print('|---|---|---|---|---|---|---|')
    for name, w, e in rows:
        tail = (f"| {e['cpu']:.3f} | {e['msgs_per_s']:.0f} | {e['lat_p50_ms']:.1f} / {e['lat_p99_ms']:.1f} |"
                if e else '| | | |')
        print(f"| {name} | {w['commands_per_s']:.1f} | {w['rate_hz']:.1f} | {w['p99_ms']:.3f} {tail}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
