"""Experiment records: rosbag2 bags with MCAP storage (``dsmfnnc-record``) and their reading (``bag.py``)."""
