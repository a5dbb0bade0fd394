"""
The ``can_controller`` executable: the CAN bridge and the controller in one process, no DDS on the loop path.

    ros2 run dsmfnnc_ros can_controller --ros-args --params-file config/can_bridge.yaml \
        --params-file config/controller.yaml [-p seesaw_can_bridge:channel:=...]

The nodes are the ones ``can_bridge`` and ``controller`` run (``seesaw_can_bridge``, ``dsmfnnc_controller``: the
same parameters, parameter files, services, diagnostics and topics), joined inside the process by
``inprocess.InProcessQueue`` s: an encoder frame's joint state goes from the bridge's receive thread straight to
the controller's loop thread, whose force command goes out as a DriveCommand frame on that thread
(``CanBridgeNode.send_command_now``; within half a period of the last command frame, by the bridge's command thread).
``/joint_states`` and the command topic are still published for recorders and views; the bridge does not
subscribe the command topic (only its own controller drives the rig).  Steady clock only: ``use_sim_time`` is
refused at configure.  On SIGINT/SIGTERM the controller's 0 N goes out first, then the bridge's force 0 / enable 0
frames, then the bus closes.
"""
from __future__ import annotations

from .bridge_node import CanBridgeNode
from ..controller_node import ControllerNode
from ..inprocess import InProcessQueue
from ..node_common import run, StartupError
from ..params.schema import parse_cpu_list


def make_nodes() -> list:
    """
    Return [controller, bridge] joined in the process (a failed controller destroys the bridge).

    The states by an in-process queue the controller's loop thread waits on; its commands by the bridge's
    ``send_command_now`` on that thread, the queue of the bridge's command thread behind it.

    The bridge's receive and command threads start once both nodes are built (``node_common.run`` calls its
    ``start_io``): a node under construction holds the GIL for tens of milliseconds (built after a running bridge,
    the controller made 27-31 ms TX stalls at start in a fresh-clone CI; built before it, the bridge's own
    construction left the first state 49 ms alone: stale).
    """
    states, commands = InProcessQueue(), InProcessQueue()
    bridge = CanBridgeNode(state_sink=states.put, command_feed=commands, start_io=False)
    try:
        controller = ControllerNode(state_feed=states, command_sink=bridge.send_command_now)
    except BaseException:
        bridge.on_exit(None)
        bridge.destroy_node()
        raise
    # cpu_affinity pins the whole process: where both nodes give one, they must give the same CPUs
    wanted = {node.get_name(): node._values['cpu_affinity'] for node in (controller, bridge)}
    if len({parse_cpu_list(v) for v in wanted.values() if v.strip()}) > 1:
        for node in (controller, bridge):
            node.on_exit(None)
            node.destroy_node()
        raise StartupError('cpu_affinity pins the one process of both nodes, and they differ: '
                           + ', '.join(f'{k}:cpu_affinity {v!r}' for k, v in wanted.items()) + ' (set one)')
    return [controller, bridge]


def main(args=None) -> int:
    code = run(make_nodes, args)
    raise SystemExit(code)


if __name__ == '__main__':  # pragma: no cover
    main()
