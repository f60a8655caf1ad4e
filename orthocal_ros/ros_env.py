"""Loopback-only DDS settings for every process that uses rclpy (tests, demo, CLI).

Mirrors config/ros-env.sh: discovery limited to this machine, the packaged Fast DDS profile
bound to 127.0.0.1, and a domain id of the process's own unless the caller already chose one.
Call `apply()` before importing rclpy.
"""
import os
import random
from importlib import resources

PROFILE_NAME = "fastdds-loopback.xml"


def profile_path():
    """Path of the Fast DDS loopback profile shipped inside the package."""
    return str(resources.files("orthocal_ros").joinpath("data", PROFILE_NAME))


def apply(domain_id=None, env=None):
    """Set the loopback recipe in `env` (default os.environ); returns the domain id used."""
    env = os.environ if env is None else env
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    elif not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", profile_path())
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    return int(env["ROS_DOMAIN_ID"])
