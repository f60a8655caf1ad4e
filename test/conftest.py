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


import json  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture
def fault(record_property):
    """A fault-injection test's row of the fault table (scripts/fault_table.py): the case, the
    fault injected, and what the suite did with it. `lost`: messages or samples that were
    intact and yet not kept (must be 0); `wrong_as_good`: a wrong result reported without a
    warning or error (must be False). Call it before asserting, so a failing test still says."""
    def report(case, injected, outcome, lost=0, wrong_as_good=False):
        record_property("fault", json.dumps({"case": case, "injected": injected,
                                             "outcome": outcome, "lost": int(lost),
                                             "wrong_as_good": bool(wrong_as_good)}))
    return report
