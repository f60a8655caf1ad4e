"""CDR bytes of messages this package publishes and records itself, serialized by rosbags.

rclpy's serialize_message leaves a JointTrajectory's alignment padding uninitialised and
appends bytes that rosbags' strict deserialize_cdr rejects; recording what rosbags writes keeps
every bag readable by rosbags, mcap and `ros2 bag play` alike. Reads only the message's fields,
so any object with them (an rclpy message) will do.
"""
from __future__ import annotations

import numpy as np

from .bag.typesys import typestore

TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"


def joint_trajectory_cdr(msg) -> bytes:
    """CDR bytes of a trajectory_msgs/JointTrajectory."""
    ts = typestore()
    T = ts.types

    def arr(v):
        return np.asarray(list(v), float)
    pts = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=arr(p.positions), velocities=arr(p.velocities),
        accelerations=arr(p.accelerations), effort=arr(p.effort),
        time_from_start=T["builtin_interfaces/msg/Duration"](
            sec=p.time_from_start.sec, nanosec=p.time_from_start.nanosec)) for p in msg.points]
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec), frame_id=msg.header.frame_id)
    out = T[TRAJECTORY](header=header, joint_names=list(msg.joint_names), points=pts)
    return bytes(ts.serialize_cdr(out, TRAJECTORY))
