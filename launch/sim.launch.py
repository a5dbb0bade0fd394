"""
Simulated closed loop: sim_plant (node ``seesaw_sim``) + controller (lifecycle node ``dsmfnnc_controller``).

    ros2 launch dsmfnnc_ros sim.launch.py
    ros2 launch dsmfnnc_ros sim.launch.py controller_params_file:=/path/to/my_controller.yaml
    ros2 launch dsmfnnc_ros sim.launch.py --show-args

Each node reads its installed params file (share/dsmfnnc_ros/config/sim_plant.yaml, controller.yaml) unless
an argument names another one.  The controller configures and activates itself (``autostart: true`` in
controller.yaml), so it is started as a plain Node; with ``autostart: false`` in your file it waits for
``ros2 lifecycle set /dsmfnnc_controller configure`` and ``activate``.  sim_plant holds x0 until the first
non-zero force command, so the loop starts from exactly x0 once the controller is active.

The nodes do not choose the DDS network: set ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE in the
environment of ``ros2 launch`` (e.g. LOCALHOST when several people share a machine).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'dsmfnnc_ros'


def generate_launch_description() -> LaunchDescription:
    config = [FindPackageShare(PACKAGE), 'config']
    sim_params_file = LaunchConfiguration('sim_params_file')
    controller_params_file = LaunchConfiguration('controller_params_file')
    use_sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)
    log_level = LaunchConfiguration('log_level')

    return LaunchDescription([
        DeclareLaunchArgument(
            'sim_params_file', default_value=PathJoinSubstitution(config + ['sim_plant.yaml']),
            description='params file of sim_plant (section seesaw_sim)'),
        DeclareLaunchArgument(
            'controller_params_file', default_value=PathJoinSubstitution(config + ['controller.yaml']),
            description='params file of the controller (section dsmfnnc_controller)'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', choices=['true', 'false'],
            description='both nodes on ROS time from /clock; sim_plant itself publishes no /clock, so only '
                        'with an external clock source (the controller loop does not tick without one)'),
        DeclareLaunchArgument(
            'log_level', default_value='info', choices=['debug', 'info', 'warn', 'error', 'fatal'],
            description='log level of both nodes'),
        Node(
            package=PACKAGE, executable='sim_plant', name='seesaw_sim', output='screen', emulate_tty=True,
            parameters=[sim_params_file, {'use_sim_time': use_sim_time}],
            arguments=['--ros-args', '--log-level', log_level]),
        Node(
            package=PACKAGE, executable='controller', name='dsmfnnc_controller', output='screen',
            emulate_tty=True,
            parameters=[controller_params_file, {'use_sim_time': use_sim_time}],
            arguments=['--ros-args', '--log-level', log_level]),
    ])
