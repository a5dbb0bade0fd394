"""
Hardware in the loop: can_bridge (node ``seesaw_can_bridge``) + controller (node ``dsmfnnc_controller``).

On the rig's CAN bus (docs/can.md; read its safety checklist first):

    ros2 launch dsmfnnc_ros hil.launch.py                                   # socketcan can0 (can_bridge.yaml)
    ros2 launch dsmfnnc_ros hil.launch.py interface:=slcan channel:=/dev/ttyACM0
    ros2 launch dsmfnnc_ros hil.launch.py interface:=serial channel:=/tmp/seesaw_link/bridge   # rig_emulator
    ros2 launch dsmfnnc_ros hil.launch.py --show-args

The bridge reads share/dsmfnnc_ros/config/can_bridge.yaml and the controller controller.yaml unless an
argument names another file.  ``interface``, ``channel`` and ``bitrate`` are overrides: empty (the default)
keeps the value of the bridge's params file.  For the real rig prefer ``auto_rearm: false`` in your copy of
can_bridge.yaml (docs/can.md, "Re-arming after a drive fault").  The controller configures and activates
itself (``autostart: true``); the bridge sends force 0 / enable 0 until its commands are fresh, and the
drive disables itself 50 ms after command frames stop.

The nodes do not choose the DDS network: set ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE in the
environment of ``ros2 launch``.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'dsmfnnc_ros'
#: bridge parameters that have a launch argument: name -> type (an empty argument = no override)
BUS_OVERRIDES = {'interface': str, 'channel': str, 'bitrate': int}


def _nodes(context):
    log_level = LaunchConfiguration('log_level')
    overrides = {name: ParameterValue(LaunchConfiguration(name), value_type=kind)
                 for name, kind in BUS_OVERRIDES.items() if LaunchConfiguration(name).perform(context).strip()}
    return [
        Node(
            package=PACKAGE, executable='can_bridge', name='seesaw_can_bridge', output='screen', emulate_tty=True,
            parameters=[LaunchConfiguration('bridge_params_file')] + ([overrides] if overrides else []),
            arguments=['--ros-args', '--log-level', log_level]),
        Node(
            package=PACKAGE, executable='controller', name='dsmfnnc_controller', output='screen', emulate_tty=True,
            parameters=[LaunchConfiguration('controller_params_file')],
            arguments=['--ros-args', '--log-level', log_level]),
    ]


def generate_launch_description() -> LaunchDescription:
    config = [FindPackageShare(PACKAGE), 'config']
    return LaunchDescription([
        DeclareLaunchArgument(
            'bridge_params_file', default_value=PathJoinSubstitution(config + ['can_bridge.yaml']),
            description='params file of can_bridge (section seesaw_can_bridge)'),
        DeclareLaunchArgument(
            'controller_params_file', default_value=PathJoinSubstitution(config + ['controller.yaml']),
            description='params file of the controller (section dsmfnnc_controller)'),
        DeclareLaunchArgument(
            'interface', default_value='',
            description='python-can interface of the bridge (socketcan, slcan, serial, pcan, ...); '
                        'empty: as in bridge_params_file'),
        DeclareLaunchArgument(
            'channel', default_value='',
            description='python-can channel (can0, /dev/ttyACM0, a pty path); empty: as in bridge_params_file'),
        DeclareLaunchArgument(
            'bitrate', default_value='',
            description='CAN bit rate in bit/s; empty: as in bridge_params_file'),
        DeclareLaunchArgument(
            'log_level', default_value='info', choices=['debug', 'info', 'warn', 'error', 'fatal'],
            description='log level of both nodes'),
        OpaqueFunction(function=_nodes),
    ])
