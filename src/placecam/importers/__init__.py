"""Importers that turn published datasets into placecam's kapture traverses.

``fordav``: the Ford Autonomous Vehicle dataset (the paper's data), from its published layout
(ROS1 bags, per-camera PNG folders, calibration YAML files).
"""
