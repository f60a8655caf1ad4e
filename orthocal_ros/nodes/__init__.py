"""Thin rclpy shells around the ROS-free core: camera_sim, encoder_sim, planner, calibrator,
bag_replay, bringup. `simcore` (the simulated robot and camera) imports no rclpy."""
