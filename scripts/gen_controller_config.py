"""
Write config/controller.yaml from the parameter schema (the shipped defaults).

    python scripts/gen_controller_config.py > config/controller.yaml
"""
from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dsmfnnc_ros.params import controller_yaml  # noqa: E402

HEADER = ['dsmfnnc_controller: the shipped defaults (generated from dsmfnnc_ros/params/controller.py by',
          'scripts/gen_controller_config.py; see docs/ros_nodes.md for units and ranges).']


if __name__ == '__main__':
    sys.stdout.write(controller_yaml(header=HEADER))
