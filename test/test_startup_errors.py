"""Bad values given at start (`--ros-args -p`) end every node with status 2 and one line naming
the node, the parameter and the reason `ros2 param set` would get (its parameters.Spec)."""
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros

CASES = [
    ("calibrator", "samples_per_pose:=-3", "must be an integer >= 1, not -3"),
    ("calibrator", "configuration:=abc", "must be 1 or 2, not 'abc'"),
    ("calibrator", "run_name:=-x", "must be letters, digits"),
    ("calibrator", "bag_dir:=/etc/orthocal", "must be inside the data root (data_root)"),
    ("planner", "num_poses:=-3", "must be an integer >= 7, not -3"),
    ("planner", "configuration:=abc", "must be 1 or 2, not 'abc'"),
    ("encoder_sim", "rate_hz:=-1.0", "must be a positive number, not -1.0"),
    ("encoder_sim", "max_speed:=0.0", "must be a positive number, not 0.0"),
    ("camera_sim", "configuration:=abc", "must be 1 or 2, not 'abc'"),
    ("camera_sim", "mode:=x", "must be model or vision, not 'x'"),
    ("board_detector", "board_cols:=abc", "must be an integer >= 3, not 'abc'"),
    ("board_detector", "record_every:=-1", "must be an integer >= 0, not -1"),
]


def _start(args):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.fault
@pytest.mark.parametrize("node,override,reason", CASES)
def test_a_bad_start_value_is_one_line_and_status_2(node, override, reason, fault):
    r = _start([f"orthocal_ros.nodes.{node}", "--ros-args", "-p", override])
    name = override.split(":=")[0]
    fault(f"bad start value: {node} `-p {override}`", "hostile or mistyped parameter",
          f"exit {r.returncode}, {len(r.stderr.splitlines())} line(s) on stderr",
          wrong_as_good=r.returncode == 0)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert lines == [f"orthocal {node}: bad parameter {name}: {lines[0].split(': ', 2)[2]}"], \
        r.stderr
    assert reason in lines[0], lines
    assert r.stdout == ""


def test_a_wrong_type_the_spec_accepts_keeps_rclpy_reason():
    r = _start(["orthocal_ros.nodes.calibrator", "--ros-args", "-p", "settle_time:=1"])
    assert r.returncode == 2
    assert r.stderr.strip() == ("orthocal calibrator: bad parameter settle_time: Trying to set "
                                "parameter 'settle_time' to '1' of type 'INTEGER', expecting "
                                "type 'DOUBLE'"), r.stderr


def test_bringup_single_process_gives_the_same_line():
    r = _start(["orthocal_ros.nodes.bringup", "--single-process", "--nodes", "planner",
                "--ros-args", "-p", "num_poses:=-3"])
    assert r.returncode == 2
    assert "orthocal planner: bad parameter num_poses: must be an integer >= 7, not -3" in \
        r.stderr.splitlines(), r.stderr
    assert "Traceback" not in r.stderr
