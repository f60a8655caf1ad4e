"""Test session set-up: loopback-only DDS with one random domain id (1..101) for the session."""
import os
import random
import sys

# Must happen before anything imports rclpy, in this process and in every child it starts.
os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
from orthocal_ros import ros_env  # noqa: E402

ros_env.apply()
os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = ros_env.profile_path()
sys.stderr.write(f"[orthocal tests] ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (loopback only)\n")
