"""
dsmfnnc-live (issue 21) against a real client of the Foxglove WebSocket protocol (``foxglove.sdk.v1``).

The client (``dsmfnnc_ros/live/client.py``, on ``websockets``) talks to the server while sim_plant and the
controller run on their shipped configurations.

What the client sees is checked against what the controller published (a probe on the same topics): the server's
info and capabilities, the channels and their schemas, the binary message frames (the CDR of the raw topics decoded
with rclpy, the named views as JSON), their order and log times, the decimated rate and the latency.  Parameters:
read, set through the controller's validation (a refused value keeps the old one and says why), changes pushed.  A
client that disconnects mid-stream, one that never reads, a malformed message and a flood of requests leave the
server and the loop as they were.
"""
from __future__ import annotations

import json
from pathlib import Path
import re
import shutil
import socket
import statistics
import struct
import subprocess
import time

from conftest import CONFIG, diag_values, wait_until
import pytest

pytest.importorskip('foxglove')
pytest.importorskip('websockets')

from dsmfnnc_ros.live.client import FoxgloveClient, SUBPROTOCOL  # noqa: E402, I100


def _port(live) -> int:
    m = wait_until(lambda: re.search(r'at ws://[\d.]+:(\d+)', live.output()), 20, what='the live server listening')
    return int(m.group(1))


@pytest.fixture
def loop(launch):
    """sim_plant (real time) and the controller on the shipped files, balancing."""
    sim = launch('sim_plant', params_file=CONFIG / 'sim_plant.yaml')
    ctl = launch('controller', params_file=CONFIG / 'controller.yaml')
    return sim, ctl


def _decode(payload: bytes, msg_type):
    from rclpy.serialization import deserialize_message
    return deserialize_message(payload, msg_type)


@pytest.mark.timeout(120)
def test_live_serves_the_loop_to_a_foxglove_client_as_the_controller_published_it(launch, probe, loop):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from dsmfnnc_ros.control.base import SIGNAL_NAMES
    from dsmfnnc_ros.live import views
    signals = probe.record('/dsmfnnc_controller/signals', Float64MultiArray)
    states = probe.record('/joint_states', JointState, sensor=True)
    wait_until(lambda: len(signals) and len(states), 20, what="the probe on the controller's topics")
    probe_from_ns = int(max(signals.wall[0], states.wall[0]) * 1e9) + 50_000_000   # what the probe has as well
    live = launch('dsmfnnc-live', cli_args=['--port', '0'])
    client = FoxgloveClient(f'ws://127.0.0.1:{_port(live)}')
    try:
        assert client.info['op'] == 'serverInfo' and client.info['name'] == 'dsmfnnc_live'
        assert {'parameters', 'parametersSubscribe'} <= set(client.info['capabilities']), client.info
        # the raw topics with their ROS 2 definitions (as a bag has them); the views with their JSON schemas
        js = wait_until(lambda: client.channel('/joint_states'), 15, what='/joint_states advertised')
        assert js['encoding'] == 'cdr' and js['schemaEncoding'] == 'ros2msg'
        assert js['schemaName'] == 'sensor_msgs/msg/JointState' and 'MSG: std_msgs/Header' in js['schema']
        state_ch = wait_until(lambda: client.channel(views.STATE_VIEW), 5, what='the state view advertised')
        schema = json.loads(state_ch['schema'])
        assert state_ch['encoding'] == 'json' and state_ch['schemaEncoding'] == 'jsonschema'
        assert schema['properties']['theta_deg']['description'] == 'wedge angle theta, deg'
        ids = client.subscribe(views.STATE_VIEW, views.SIGNALS_VIEW, '/effort_controller/commands',
                               '/dsmfnnc_controller/signals')
        # channels are advertised before their publishers are matched: the window opens on the first frame of each
        # (a lost DDS announcement delays a match by 3 s)
        wait_until(lambda: all(client.frames_of(i) for i in ids.values()), 30, what='a frame of every subscription')
        time.sleep(6.0)
        t_end = time.time_ns()
        # the named signals: every label with its unit, the values the controller published, in order
        named = [(t, log_ns, json.loads(p)) for t, log_ns, p in client.frames_of(ids[views.SIGNALS_VIEW])]
        raw = [(log_ns, tuple(_decode(p, Float64MultiArray).data))
               for _t, log_ns, p in client.frames_of(ids['/dsmfnnc_controller/signals'])]
        assert len(named) > 100, len(named)
        assert set(named[-1][2]) == {views.SIGNAL_FIELDS[n] for n in SIGNAL_NAMES}, named[-1][2]
        time.sleep(0.5)                # the probe has every message the client has been served (CI once: not yet)
        published = {tuple(m.data) for _t, m in signals.snapshot()}
        for _t, log_ns, v in named:
            if log_ns > probe_from_ns:
                assert tuple(v[views.SIGNAL_FIELDS[n]] for n in SIGNAL_NAMES) in published, v
        logs = [log_ns for _t, log_ns, _v in named]
        assert logs == sorted(logs) and len(set(logs)) == len(logs)
        # the raw signals: the CDR decodes to what was published, with the same values as the view of that message
        unpublished = [(log_ns, d) for log_ns, d in raw if log_ns > probe_from_ns and d not in published]
        assert not unpublished and len(raw) >= len(named) - 2, (unpublished[:2], len(raw), len(named))
        # decimated: the default 50 Hz at most (the controller publishes its commands at 500 Hz); 50.0-50.2 measured,
        # 39.5 once in CI with both cores full (this process's probe takes 1.5 kHz of messages): a late timer tick is
        # skipped, the server yields and the loop does not
        window = [t for t, _l, _p in client.frames_of(ids['/effort_controller/commands']) if t_end - 4e9 < t <= t_end]
        rate = len(window) / 4.0
        assert 30.0 <= rate <= 52.0, rate
        # the state view: the joint state of that stamp, by joint name, in SI and degrees
        by_stamp = {m.header.stamp.sec + m.header.stamp.nanosec * 1e-9: m for _t, m in states.snapshot()}
        views_seen = [json.loads(p) for _t, _l, p in client.frames_of(ids[views.STATE_VIEW])]
        matched = [(v, by_stamp[v['stamp_s']]) for v in views_seen if v['stamp_s'] in by_stamp]
        assert len(matched) >= 0.8 * len(views_seen) > 100, (len(matched), len(views_seen))
        for v, m in matched:
            assert v['x_m'] == m.position[0] and v['theta_rad'] == m.position[1]
            assert v['theta_deg'] == pytest.approx(m.position[1] * 57.29577951308232)
        # latency, from the controller's publish (the log time: its DDS send time) to this client's receipt
        lat_ms = [(t - log_ns) * 1e-6 for t, log_ns, _p in client.frames_of(ids['/effort_controller/commands'])]
        p50, p99 = statistics.median(lat_ms), sorted(lat_ms)[int(0.99 * len(lat_ms))]
        print(f'live: {rate:.1f} Hz commands; latency p50 {p50:.1f} ms, p99 {p99:.1f} ms over {len(lat_ms)}')
        assert 0.0 <= p50 <= 20.0, p50
        # the decimation is a parameter, live; out of its range it is refused
        assert not probe.set_params('dsmfnnc_live', {'rate_hz': 0.1})[0].successful
        assert probe.set_params('dsmfnnc_live', {'rate_hz': 20.0})[0].successful
        time.sleep(1.0)
        t_from = time.time_ns()
        time.sleep(3.0)
        # counted by their log time (the controller's send time): a fresh-clone CI received a backlog in one burst
        # (frames 25 us apart at this client), which by receipt time put 69 frames in the 3 s
        slow = [t for _t, t, _p in client.frames_of(ids['/effort_controller/commands']) if t_from < t <= t_from + 3e9]
        assert 12.0 <= len(slow) / 3.0 <= 21.0, len(slow) / 3.0
    finally:
        client.close()
    assert live.stop() == 0, live.output()


@pytest.mark.timeout(120)
def test_live_parameters_go_through_the_controllers_validation_and_changes_are_pushed(launch, probe, loop):
    live = launch('dsmfnnc-live', cli_args=['--port', '0'])
    client = FoxgloveClient(f'ws://127.0.0.1:{_port(live)}')
    name = '/dsmfnnc_controller.force_limit_n'
    try:
        wait_until(lambda: 'parameters served' in live.output(), 20, what="the controller's parameters read")
        client.send({'op': 'getParameters', 'parameterNames': [], 'id': 'all'})
        every = {p['name']: p for p in client.reply(lambda r: r.get('id') == 'all')['parameters']}
        assert every[name]['value'] == 10.0 and every[name]['type'] == 'float64', every[name]
        assert '/dsmfnnc_controller.model_params.I' in every and '/dsmfnnc_controller.law' in every
        client.send({'op': 'subscribeParameterUpdates', 'parameterNames': [name, '/dsmfnnc_controller.c1']})
        # accepted: the app's 8 (an integer on the wire) is the double 8.0 on the controller
        client.send({'op': 'setParameters', 'parameters': [{'name': name, 'value': 8}], 'id': 'ok'})
        ok = client.reply(lambda r: r.get('id') == 'ok', what='the set answered')
        assert ok['parameters'] == [{'name': name, 'type': 'float64', 'value': 8.0}], ok
        assert probe.get_params('dsmfnnc_controller', ['force_limit_n']) == [8.0]
        # refused by the controller (out of its range): the old value back, the reason in a status message
        client.send({'op': 'setParameters', 'parameters': [{'name': name, 'value': -3.0}], 'id': 'bad'})
        bad = client.reply(lambda r: r.get('id') == 'bad', what='the refused set answered')
        assert bad['parameters'][0]['value'] == 8.0, bad
        status = client.reply(lambda r: r['op'] == 'status' and '-3.0 refused' in r['message'], what='the reason')
        assert status['level'] == 1 and 'force_limit_n' in status['message'], status
        print(f"refusal shown in the app: {status['message']}")
        assert probe.get_params('dsmfnnc_controller', ['force_limit_n']) == [8.0]
        # a value of the wrong type never reaches the controller
        client.send({'op': 'setParameters', 'parameters': [{'name': name, 'value': 'ten'}], 'id': 'str'})
        assert client.reply(lambda r: r.get('id') == 'str')['parameters'][0]['value'] == 8.0
        client.reply(lambda r: r['op'] == 'status' and 'expects a number' in r['message'], what='the type refusal')
        # a change made elsewhere (ros2 param set) is pushed to the subscribed client
        assert probe.set_params('dsmfnnc_controller', {'c1': 2.5})[0].successful
        pushed = client.reply(lambda r: r['op'] == 'parameterValues' and 'id' not in r and any(
            p['name'] == '/dsmfnnc_controller.c1' and p['value'] == 2.5 for p in r['parameters']),
            what='the change pushed')
        assert pushed
        # the plant gone: the controller's diagnostics turn ERROR, and the app is told in a status message
        # (after the loop closed: in a fresh-clone CI the sim had had no command yet when it was stopped 3 s after
        # its start, so the controller was still waiting for its first state - WARN, never ERROR)
        sim, _ctl = loop
        wait_until(lambda: 'released' in sim.output(), 30, what='the loop closed (the sim released by a command)')
        assert sim.stop() == 0
        st = client.reply(lambda r: r['op'] == 'status' and r['message'].startswith('dsmfnnc_controller') and
                          'ERROR' in r['message'], timeout=15, what="the controller's ERROR as a status message")
        print(f"diagnostics shown in the app: {st['message']}")
        assert st['level'] == 2
    finally:
        client.close()
    assert live.stop() == 0, live.output()


def _stalled_client(port: int) -> socket.socket:
    """Open a WebSocket by hand, subscribe to every channel it is told of, and never read again."""
    import base64
    import os
    s = socket.create_connection(('127.0.0.1', port), timeout=5)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f'GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n'
               f'Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n'
               f'Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n').encode())
    buf = b''
    while b'"advertise"' not in buf or not buf.rstrip().endswith(b']}'):
        chunk = s.recv(65536)
        assert chunk, buf
        buf += chunk
    ids = sorted({int(i) for i in re.findall(rb'\{"id":(\d+),"topic"', buf)})
    payload = json.dumps({'op': 'subscribe', 'subscriptions': [{'id': i, 'channelId': i} for i in ids]}).encode()
    mask = os.urandom(4)
    header = bytes([0x81]) + (bytes([0x80 | 126]) + struct.pack('>H', len(payload)) if len(payload) > 125
                              else bytes([0x80 | len(payload)]))
    s.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    return s


def _published_rate(diags, t0: float, t1: float) -> float:
    """
    Return the controller's commands per second between t0 and t1 (this test's clock), by its own count and clock.

    Read from its /diagnostics (``commands_published``, the report's stamp): the test's own recorder of the commands
    shares its process with the WebSocket clients, and under their load it lost best-effort commands (a fresh-clone
    CI, 2026-12-25: 472 of 497 per second "with", against a bound of 0.95x) - its receiver, not the loop.
    """
    points = []
    for t, arr in diags.snapshot():
        if t0 <= t <= t1:
            for st in arr.status:
                if st.name.startswith('dsmfnnc_controller'):
                    stamp = arr.header.stamp.sec + arr.header.stamp.nanosec * 1e-9
                    points.append((stamp, int(diag_values(st)['commands_published'])))
    assert len(points) >= 3, f'{len(points)} controller reports between {t0:.1f} and {t1:.1f}'
    (s0, n0), (s1, n1) = points[0], points[-1]
    return (n1 - n0) / (s1 - s0)


@pytest.mark.timeout(180)
def test_live_bad_clients_leave_the_server_and_the_loop_as_they_were(launch, probe, loop):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray
    from dsmfnnc_ros.live import views
    commands = probe.record('/effort_controller/commands', Float64MultiArray, sensor=True)
    diags = probe.record('/diagnostics', DiagnosticArray)
    wait_until(lambda: len(commands) > 500, 20, what='the loop running')
    t0 = time.monotonic()
    time.sleep(8.0)
    rate_without = _published_rate(diags, t0, time.monotonic())
    live = launch('dsmfnnc-live', cli_args=['--port', '0'])
    port = _port(live)
    good = FoxgloveClient(f'ws://127.0.0.1:{port}')
    other = FoxgloveClient(f'ws://127.0.0.1:{port}')
    stalled = _stalled_client(port)
    try:
        ids = good.subscribe(views.STATE_VIEW)
        other.subscribe(views.SIGNALS_VIEW, '/joint_states')
        # a client that disconnects mid-stream (no close handshake)
        gone = FoxgloveClient(f'ws://127.0.0.1:{port}')
        gone.subscribe(views.STATE_VIEW, '/effort_controller/commands')
        time.sleep(1.0)
        gone.ws.socket.shutdown(socket.SHUT_RDWR)
        gone.ws.socket.close()
        # a malformed message: a protocol error to that client only
        other.send({'op': 'subscribe', 'subscriptions': 'nope'})
        other.ws.send('not json {')
        err = other.reply(lambda r: r['op'] == 'status' and r['level'] == 2, what='the protocol error')
        print(f"malformed message answered: {err['message']}")
        # a flood of parameter sets: at most ~20 per second reach the controller, the rest are refused
        wait_until(lambda: 'parameters served' in live.output(), 20, what="the controller's parameters read")
        for i in range(300):
            other.send({'op': 'setParameters', 'id': f'f{i}', 'parameters': [
                {'name': '/dsmfnnc_controller.force_limit_n', 'value': 10.0}]})
        other.reply(lambda r: r.get('id') == 'f299', timeout=30, what='the flood answered')
        refused = [r for r in other.replies if r['op'] == 'status' and 'too many parameter sets' in r['message']]
        assert len(refused) >= 200, len(refused)
        # ... while the loop runs on, with the stalled client never reading (the states' publisher matched first)
        wait_until(lambda: good.frames_of(ids[views.STATE_VIEW]), 30, what="the state view's first frame")
        t1 = time.monotonic()
        n_before = len(good.frames_of(ids[views.STATE_VIEW]))
        time.sleep(8.0)
        rate_with = _published_rate(diags, t1, time.monotonic())
        n_after = len(good.frames_of(ids[views.STATE_VIEW]))
        received = sum(1 for t, _m in commands.snapshot() if t1 <= t) / (time.monotonic() - t1)
        print(f'(received here meanwhile: {received:.1f} commands/s)')
        print(f'loop: {rate_without:.1f} commands/s without the live server, {rate_with:.1f} with it and three '
              f'clients (one stalled); the good client got {(n_after - n_before) / 8.0:.1f} states/s')
        assert rate_with >= 0.95 * rate_without, (rate_with, rate_without)
        # 50.0 in half the runs, 42-43 in the others: not explained yet (the stalled client alone, or the flood
        # alone, leave it at 50.0); a client starved by the others would get far less
        assert (n_after - n_before) / 8.0 >= 30.0, n_after - n_before
        assert live.alive()
    finally:
        stalled.close()
        good.close()
        other.close()
    assert live.stop() == 0, live.output()


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
def test_live_refuses_bad_input_in_one_line(launch):
    busy = socket.socket()
    busy.bind(('127.0.0.1', 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        cases = [(['--port', str(port)], 2, f'cannot serve on 127.0.0.1:{port}: Failed to bind port: Address '
                                            'already in use'),
                 (['--host', 'no.such.host.invalid', '--port', '0'], 2, 'cannot serve on no.such.host.invalid:0'),
                 (['--rate-hz', '0'], 2, '--rate-hz must be in [0.5, 1000], got 0'),
                 (['--port', '70000'], 2, '--port must be in [0, 65535], got 70000')]
        for cli, code, words in cases:
            p = launch('dsmfnnc-live', cli_args=cli)
            assert p.wait(30) == code, (cli, p.output())
            assert words in p.output() and 'Traceback' not in p.output(), (cli, p.output())
    finally:
        busy.close()
    # a topic nobody publishes and this package does not know: one warning, the rest served
    p = launch('dsmfnnc-live', cli_args=['--port', '0', '--topic', '/no_such_topic', '--topic', '/diagnostics'])
    wait_until(lambda: '/no_such_topic: no publisher yet' in p.output(), 15, what='the unknown topic warned about')
    assert p.output().count('/no_such_topic: no publisher yet') == 1 and '/diagnostics (diagnostic_msgs/msg/' \
        'DiagnosticArray): served' in p.output(), p.output()
    assert p.stop() == 0, p.output()


# -- the ROS-free parts -----------------------------------------------------------------------------------
def test_views_name_the_fields_with_units_and_never_send_a_non_finite_number():
    from dsmfnnc_ros.control.base import SIGNAL_NAMES
    from dsmfnnc_ros.live import views
    v = views.state_view(12.5, ['wedge_joint', 'cart_joint'], [0.1, -0.02], [0.3, float('nan')], 'cart_joint',
                         'wedge_joint')
    assert v == {'stamp_s': 12.5, 'x_m': -0.02, 'x_dot_m_s': None, 'theta_rad': 0.1,
                 'theta_deg': pytest.approx(5.729577951), 'theta_dot_rad_s': 0.3,
                 'theta_dot_deg_s': pytest.approx(17.18873385)}
    assert views.state_view(0.0, ['cart_joint'], [0.1], [0.0], 'cart_joint', 'wedge_joint') is None
    no_velocity = views.state_view(0.0, ['cart_joint', 'wedge_joint'], [0.1, 0.2], [], 'cart_joint', 'wedge_joint')
    assert no_velocity['x_dot_m_s'] is None and no_velocity['theta_rad'] == 0.2
    assert views.force_view([]) is None and views.force_view([float('inf')]) == {'force_n': None}
    s = views.signals_view(SIGNAL_NAMES, range(len(SIGNAL_NAMES)))
    assert s['k_hat_n'] == SIGNAL_NAMES.index('k_hat') and s['u_n'] == SIGNAL_NAMES.index('u') and s['s1'] == 0
    assert set(s) <= set(views.VIEW_SCHEMAS[views.SIGNALS_VIEW]['properties'])
    assert views.signals_view(['other_law_signal'], [1.5]) == {'other_law_signal': 1.5}
    json.dumps(v, allow_nan=False)


def test_parameter_bridge_sets_through_the_node_in_its_declared_types_and_limits_the_rate():
    from foxglove import Parameter
    from dsmfnnc_ros.live.parameters import coerce_like, ParameterBridge
    assert coerce_like(1.0, 4) == 4.0 and isinstance(coerce_like(1.0, 4), float)
    assert coerce_like(3, 4.0) == 4 and coerce_like([1.0, 2.0], [3, 4]) == [3.0, 4.0]
    for current, value in ((1.0, 'x'), (3, 4.5), (True, 1), (1.0, True), ('a', 2)):
        with pytest.raises(ValueError):
            coerce_like(current, value)
    cache = {'/ctl': {'force_limit_n': 10.0, 'law': 'dsmfnnc', 'model_params.I': 0.1}}
    written, said = [], []

    def write(node, values):
        written.append((node, dict(values)))
        ok = {k: '' if k != 'force_limit_n' or v > 0 else 'force_limit_n must be > 0' for k, v in values.items()}
        cache[node].update({k: v for k, v in values.items() if not ok[k]})
        return ok
    bridge = ParameterBridge(lambda: cache, write, lambda text, level: said.append(text), sets_per_s=5)

    class Client:
        id = 1  # noqa: A003 - the SDK's Client.id
    out = bridge.on_set_parameters(Client, [Parameter('/ctl.model_params.I', value=0.2),
                                            Parameter('/ctl.force_limit_n', value=-1.0),
                                            Parameter('/ctl.nope', value=1.0), Parameter('/ctl.law', value=3)])
    assert written == [('/ctl', {'model_params.I': 0.2, 'force_limit_n': -1.0})]
    assert {p.name: p.get_value() for p in out} == {'/ctl.model_params.I': 0.2, '/ctl.force_limit_n': 10.0,
                                                    '/ctl.nope': None, '/ctl.law': 'dsmfnnc'} or \
        {p.name: p.get_value() for p in out} == {'/ctl.model_params.I': 0.2, '/ctl.force_limit_n': 10.0,
                                                 '/ctl.law': 'dsmfnnc'}
    assert any('refused: force_limit_n must be > 0' in t for t in said)
    assert any('/ctl.nope: not set: no such parameter' in t for t in said)
    assert any('/ctl.law: not set: expects a string' in t for t in said)
    for _ in range(10):
        bridge.on_set_parameters(Client, [Parameter('/ctl.force_limit_n', value=9.0)])
    assert len(written) <= 1 + 5 and any('too many parameter sets' in t for t in said), len(written)
    assert [p.name for p in bridge.on_get_parameters(Client, ['/ctl.law'])] == ['/ctl.law']
    with pytest.raises(ValueError):
        ParameterBridge.split('no_node_here')
    assert ParameterBridge.split('/ctl.model_params.I') == ('/ctl', 'model_params.I')


def test_the_shipped_layout_is_the_one_built_and_plots_what_live_and_a_bag_hold():
    from dsmfnnc_ros.control.base import SIGNAL_NAMES
    from dsmfnnc_ros.live import views
    from dsmfnnc_ros.live.layout import main, SIGNAL_LABELS
    from dsmfnnc_ros.live.node import DEFAULT_TOPICS
    from dsmfnnc_ros.record.recorder_node import DEFAULT_TOPICS as RECORDED
    shipped = CONFIG / 'foxglove' / 'dsmfnnc.json'
    assert main(['--check', str(shipped)]) == 0
    layout = json.loads(shipped.read_text())
    tabs = layout['content']['items'][0]['content']['tabs']
    assert [t['title'] for t in tabs] == ['Loop', 'Named (live)']

    def paths(node):
        if isinstance(node, dict):
            if node.get('panelType') == 'Plot':
                yield from ((p['value'], p.get('label', '')) for p in node['config']['paths'])
            for v in node.values():
                yield from paths(v)
        elif isinstance(node, list):
            for v in node:
                yield from paths(v)
    for value, label in paths(tabs[0]):              # the wire's topics: live and in a bag
        topic = value.split('.')[0]
        assert topic in DEFAULT_TOPICS and topic in RECORDED, value
        m = re.match(r'/dsmfnnc_controller/signals\.data\[(\d+)\]$', value)
        if m:
            assert label.startswith(SIGNAL_LABELS[SIGNAL_NAMES[int(m.group(1))]][0]), (value, label)
    for value, _label in paths(tabs[1]):             # the named views: every field in its schema
        topic, field = value.split('.')
        assert field in views.VIEW_SCHEMAS[topic]['properties'], value


FOXGLOVE_JS = Path(__file__).resolve().parent / 'foxglove_js'      # client.mjs; npm ci there (scripts/run_tests.sh)
JS_TOPICS = ('/joint_states', '/effort_controller/commands', '/dsmfnnc_controller/signals', '/diagnostics',
             '/dsmfnnc_live/state', '/dsmfnnc_live/signals')


def _foxglove_js(url: str, seconds: float, *topics: str) -> list[dict]:
    """Run the Foxglove libraries' client (test/foxglove_js/client.mjs) for ``seconds``; its JSON lines."""
    node = shutil.which('node')
    if node is None:
        pytest.skip("no node on PATH (Debian: nodejs): the Foxglove app's libraries run on it")
    if not (FOXGLOVE_JS / 'node_modules' / '@foxglove' / 'ws-protocol').is_dir():
        pytest.skip(f'the Foxglove libraries are not installed: npm ci --prefix {FOXGLOVE_JS} (scripts/run_tests.sh '
                    'does when npm is there)')
    done = subprocess.run([node, str(FOXGLOVE_JS / 'client.mjs'), url, SUBPROTOCOL, str(seconds), *topics],
                          capture_output=True, text=True, timeout=seconds + 30)
    assert done.returncode == 0, done.stderr[-3000:]
    return [json.loads(line) for line in done.stdout.splitlines()]


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py): what the app's own libraries decode
@pytest.mark.timeout(120)
def test_the_foxglove_apps_own_client_and_decoder_read_what_the_controller_published(launch, probe, loop):
    """
    The Foxglove libraries the app is built on, from npm, against dsmfnnc-live: @foxglove/ws-protocol's client.

    Every advertised channel's schema parses with @foxglove/rosmsg (the ROS 2 definitions of the raw topics, with
    their dependencies, as the app takes them; the JSON views); the CDR of the raw topics decodes with
    @foxglove/rosmsg2-serialization to the values the controller and the plant published (a probe on the same
    topics); the parameters read and set through the controller's validation, a refusal with its reason.
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    states = probe.record('/joint_states', JointState, sensor=True)
    commands = probe.record('/effort_controller/commands', Float64MultiArray, sensor=True)
    wait_until(lambda: len(states) and len(commands), 20, what="the probe on the loop's topics")
    live = launch('dsmfnnc-live', cli_args=['--port', '0'])
    url = f'ws://127.0.0.1:{_port(live)}'
    wait_until(lambda: 'parameters served' in live.output(), 20, what="the controller's parameters read")
    lines = _foxglove_js(url, 8.0, *JS_TOPICS)
    errors = [ln['error'] for ln in lines if 'error' in ln]
    assert not errors, errors[:5]
    info = next(ln['serverInfo'] for ln in lines if 'serverInfo' in ln)
    assert info['name'] == 'dsmfnnc_live' and 'parameters' in info['capabilities'], info
    advertised = {ln['advertised']['topic']: ln['advertised'] for ln in lines if 'advertised' in ln}
    assert set(JS_TOPICS) | {'/parameter_events', '/dsmfnnc_live/force'} <= set(advertised), sorted(advertised)
    got = {t: [ln['message'] for ln in lines if 'message' in ln and ln['message']['topic'] == t] for t in JS_TOPICS}
    print({t: len(m) for t, m in got.items()})
    assert all(got[t] for t in JS_TOPICS), {t: len(m) for t, m in got.items()}
    # the joint states as the plant published them: the stamp, the names, the values (float64, exactly)
    time.sleep(0.5)
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for _t, m in states.snapshot()}
    matched = 0
    for m in got['/joint_states']:
        d = m['data']
        stamp = (d['header']['stamp']['sec'], d['header']['stamp']['nanosec'])
        if stamp in by_stamp:
            ref = by_stamp[stamp]
            assert d['name'] == list(ref.name) and d['position'] == list(ref.position), (d, ref)
            assert d['velocity'] == list(ref.velocity)
            matched += 1
    assert matched >= 0.8 * len(got['/joint_states']) > 20, (matched, len(got['/joint_states']))
    published = {tuple(m.data) for _t, m in commands.snapshot()}
    assert sum(tuple(m['data']['data']) in published for m in got['/effort_controller/commands']) >= \
        0.8 * len(got['/effort_controller/commands']) > 20
    # the signals' layout labels, and the named view of them in their units
    labels = [dim['label'] for dim in got['/dsmfnnc_controller/signals'][-1]['data']['layout']['dim']]
    assert labels and len(got['/dsmfnnc_controller/signals'][-1]['data']['data']) >= len(labels), labels
    assert {'x_m', 'theta_deg', 'stamp_s'} <= set(got['/dsmfnnc_live/state'][-1]['data'])
    assert 'k_hat_n' in got['/dsmfnnc_live/signals'][-1]['data']
    # diagnostics: the controller's status with its key-values
    statuses = [st for m in got['/diagnostics'] for st in m['data']['status']]
    ctl = [st for st in statuses if st['name'].startswith('dsmfnnc_controller')]
    assert ctl and any(kv['key'] == 'commands_published' for kv in ctl[-1]['values']), statuses[-1:]
    # parameters: every one read; a valid set applied, a refused one answered with the old value and the reason
    values = {ln['parameters'].get('id'): ln['parameters']['parameters'] for ln in lines if 'parameters' in ln}
    every = {p['name']: p['value'] for p in values['all']}
    assert every['/dsmfnnc_controller.force_limit_n'] == 10.0 and '/dsmfnnc_controller.model_params.I' in every
    assert values['valid'] == [{'name': '/dsmfnnc_controller.force_limit_n', 'type': 'float64', 'value': 9.5}]
    assert values['invalid'][0]['value'] == 9.5, values['invalid']
    reasons = [ln['status']['message'] for ln in lines if 'status' in ln and '-3.0 refused' in ln['status']['message']]
    assert reasons and 'force_limit_n' in reasons[0], [ln['status'] for ln in lines if 'status' in ln][:5]
    print(f'the refusal as the app shows it: {reasons[0]}')
    assert probe.get_params('dsmfnnc_controller', ['force_limit_n']) == [9.5]
    assert live.stop() == 0, live.output()
