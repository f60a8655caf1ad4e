"""Thin rclpy shells around the ROS-free core, one module per executable.

NODES is the one list of them: setup.py installs each as a console script (`ros2 run orthocal_ros
NODE`) and `orthocal run NODE` accepts exactly these. setup.py reads it without importing the
package, so it stays a literal tuple and this file imports nothing.
"""
NODES = ("camera_sim", "encoder_sim", "planner", "calibrator", "bag_replay", "bringup",
         "board_detector", "visualizer")
