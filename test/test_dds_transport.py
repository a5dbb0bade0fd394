"""
The DDS transport defaults (dsmfnnc_ros.dds): topics never go through a Fast DDS shared-memory port.

Why it matters: a peer SIGKILLed while it held an SHM port's mutex froze every publisher into that
port for 1 s with the GIL held (docs/can.md, "The bridge and DDS"); in the HIL test that was the CAN
bridge missing its own command timeout.  rmw_fastrtps adds the SHM transport itself under
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (ignoring FASTDDS_BUILTIN_TRANSPORTS), so what is checked here
is the observable fact: a node process has no SHM receive port (``/dev/shm/fastrtps_port*``) mapped.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

from conftest import CONFIG, node_env, wait_until
from dsmfnnc_ros import dds
from dsmfnnc_ros.proc import stop_processes
import pytest

DDS_VARS = (dds.BUILTIN_TRANSPORTS_ENV, dds.PROFILES_FILE_ENV, dds.PROFILES_FILE_ENV_NEW)


def test_defaults_fill_only_what_the_user_left_unset():
    env = {}
    eff = dds.apply_transport_defaults(env)
    assert env[dds.BUILTIN_TRANSPORTS_ENV] == 'UDPv4'
    assert env[dds.PROFILES_FILE_ENV] == str(dds.UDP_PROFILE_PATH) and eff == env
    assert 'packaged profile' in dds.describe(env)
    mine = {dds.BUILTIN_TRANSPORTS_ENV: 'DEFAULT', dds.PROFILES_FILE_ENV: '/etc/site_fastdds.xml'}
    dds.apply_transport_defaults(mine)
    assert mine == {dds.BUILTIN_TRANSPORTS_ENV: 'DEFAULT', dds.PROFILES_FILE_ENV: '/etc/site_fastdds.xml'}
    assert 'user profile /etc/site_fastdds.xml' in dds.describe(mine)
    new_name = {dds.PROFILES_FILE_ENV_NEW: '/etc/site_fastdds.xml'}
    dds.apply_transport_defaults(new_name)
    assert dds.PROFILES_FILE_ENV not in new_name            # the Fast DDS 3 spelling is the user's choice too


def test_packaged_profile_offers_only_udpv4_locators_on_a_non_blocking_udpv4_transport():
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(dds.UDP_PROFILE_PATH).getroot()
    parts = root.findall('f:participant', ns)
    assert len(parts) == 1 and parts[0].get('is_default_profile') == 'true'
    locators = parts[0].findall('f:rtps/f:defaultUnicastLocatorList/f:locator', ns)
    kinds = [child.tag.split('}')[1] for loc in locators for child in loc]
    assert kinds == ['udpv4']
    # every interface, not loopback only: a rig may span machines
    assert locators[0].find('f:udpv4/f:address', ns).text == '0.0.0.0'
    # one transport, ours: UDPv4 that never blocks publish() on a full socket (an unresolved peer host,
    # test_two_hosts.py), no built-in transports (SHM among them)
    assert parts[0].find('f:rtps/f:useBuiltinTransports', ns).text == 'false'
    used = [t.text for t in parts[0].findall('f:rtps/f:userTransports/f:transport_id', ns)]
    found = root.findall('f:transport_descriptors/f:transport_descriptor', ns)
    descriptors = {d.find('f:transport_id', ns).text: d for d in found}
    assert len(used) == 1 and used[0] in descriptors
    assert descriptors[used[0]].find('f:type', ns).text == 'UDPv4'
    assert descriptors[used[0]].find('f:non_blocking_send', ns).text == 'true'


def _shm_ports(pid: int) -> set[str]:
    with open(f'/proc/{pid}/maps') as f:
        return {line.split()[-1] for line in f if '/dev/shm/fastrtps_port' in line}


BARE_NODE = ('import rclpy, time\nfrom std_msgs.msg import Float64\nrclpy.init()\n'
             'n = rclpy.create_node("bare_shm_probe")\nn.create_subscription(Float64, "x", lambda m: None, 1)\n'
             'print("up", flush=True)\nt0 = time.monotonic()\nwhile rclpy.ok() and time.monotonic() - t0 < 30:\n'
             '    time.sleep(0.05)\n')     # a SIGINT ends it at once (rclpy's handler shuts the context down)


@pytest.mark.offline   # judges nothing by the wall clock (conftest.py)
@pytest.mark.skipif(not os.path.exists('/proc/self/maps'), reason='needs /proc/<pid>/maps')
def test_a_node_started_by_run_has_no_shared_memory_port_while_a_bare_rclpy_process_has_one(tmp_path):
    """
    Check the SHM ports of the node alone first, the bare process afterwards.

    A process maps its own SHM receive port and the ports of the peers it sends to over SHM, so the
    node is checked alone first (with no peer in the domain), the bare process afterwards.
    """
    env = node_env()
    for k in DDS_VARS:                    # the node must apply the defaults itself, not inherit them
        env.pop(k, None)
    log_path = tmp_path / 'controller.log'
    with open(log_path, 'w') as log:
        ctrl = subprocess.Popen([sys.executable, '-m', 'dsmfnnc_ros.controller_node', '--ros-args', '--params-file',
                                 str(CONFIG / 'controller.yaml')], env=env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, cwd=tmp_path)
    try:
        wait_until(lambda: 'active' in log_path.read_text(), 20.0, what='controller active')
        time.sleep(0.5)
        assert _shm_ports(ctrl.pid) == set(), log_path.read_text()
    finally:
        stop_processes([ctrl])
    # the check sees SHM where rmw_fastrtps uses it: a plain rclpy participant has its receive port
    bare = subprocess.Popen([sys.executable, '-c', BARE_NODE], env=env, stdout=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, cwd=tmp_path)
    try:
        assert bare.stdout.readline().strip() == 'up'
        assert _shm_ports(bare.pid), 'a bare rclpy process should map its SHM port here (LOCALHOST discovery)'
    finally:
        stop_processes([bare])
