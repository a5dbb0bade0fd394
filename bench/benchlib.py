"""
What the ROS benches share: the network rule and the DDS defaults for this process, and starting helpers.

Import it before anything that imports rclpy: it keeps discovery on localhost with a private ``ROS_DOMAIN_ID``
(``DSMFNNC_DOMAIN_ID`` if set) and applies the transport defaults our nodes apply to themselves
(``dsmfnnc_ros.dds``), so that a bench's own nodes and processes get the same.
"""
from __future__ import annotations

import os
from pathlib import Path
import random
import subprocess
import sys
import tempfile

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = os.environ.get('DSMFNNC_DOMAIN_ID') or str(random.randint(1, 100))
from dsmfnnc_ros.dds import apply_transport_defaults  # noqa: E402

apply_transport_defaults()

REPO = Path(__file__).resolve().parents[1]


def node_env() -> dict[str, str]:
    """Return this process's environment for a child: unbuffered, the repository first on PYTHONPATH."""
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    return env


def spawn(args, log, new_session: bool = False) -> subprocess.Popen:
    """
    ``python ARGS`` with ``node_env()``, output to ``log``, in the temporary directory.

    ``new_session``: in a session of its own (no stdin), so that a Ctrl-C at the bench's terminal reaches the bench
    only, which then stops its children in order (``dsmfnnc_ros.proc.stop_processes``).
    """
    return subprocess.Popen([sys.executable, *args], env=node_env(), stdout=log, stderr=subprocess.STDOUT,
                            cwd=tempfile.gettempdir(), start_new_session=new_session,
                            stdin=subprocess.DEVNULL if new_session else None)


def pin_processes(pids, cpus) -> int:
    """
    Pin every thread of the processes ``pids`` to ``cpus`` (a bench's rig stand-in off the controller's core).

    A rig's encoder and drive are hardware beside the controller's machine, not processes on its cores; a bench
    that plays them keeps them off the core the controller's process is pinned to.  Returns the threads pinned.
    """
    from dsmfnnc_ros.node_common import pin_threads
    n = 0
    for pid in pids:
        try:
            n += pin_threads(cpus, pid)
        except OSError:                     # a process that ended meanwhile
            continue
    return n
