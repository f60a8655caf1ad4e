"""`--ros-args --params-file FILE` that rcl cannot take (missing, a folder, not YAML, not a
parameters layout, a mixed-type array) or whose values have the wrong type ends every node
with status 2 and one line naming the node, the file and the problem (issue 22: it was an
rclpy traceback from rclpy.init)."""
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros

NODES = ("calibrator", "planner", "encoder_sim", "camera_sim", "board_detector", "visualizer")
WRONG_TYPE = {"calibrator": "samples_per_pose", "planner": "num_poses",
              "encoder_sim": "rate_hz", "camera_sim": "mode", "board_detector": "board_cols",
              "visualizer": "base_frame"}
FILES = {                                 # name: (file text or None for a folder, said)
    "missing": (None, "does not exist"),
    "folder": ("", "is a folder, not a file"),
    "not YAML": ("a: [\n", "not YAML"),
    "binary": ("\x00\x01\x02", "not YAML"),
    "a plain string": ("just words\n", "not a ROS parameters file"),
    "a list": ("- 1\n- 2\n", "not a ROS parameters file"),
    "a mixed array": ("/**:\n  ros__parameters:\n    x: [1, 'a']\n", "mixes types"),
}


def _start(node, params):
    return subprocess.run([sys.executable, "-m", f"orthocal_ros.nodes.{node}", "--ros-args",
                           "--params-file", str(params)], capture_output=True, text=True,
                          timeout=120)


def _make(tmp_path, kind):
    text, _ = FILES[kind]
    path = tmp_path / "params.yaml"
    if kind == "folder":
        path.mkdir()
    elif text is not None:
        path.write_text(text)
    return path


@pytest.mark.fault
@pytest.mark.parametrize("kind", FILES)
@pytest.mark.parametrize("node", NODES)
def test_a_bad_params_file_is_one_line_and_status_2(node, kind, tmp_path, fault):
    path = _make(tmp_path, kind)
    r = _start(node, path)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    fault(f"`{node} --ros-args --params-file` {kind}", "a params file rcl cannot take",
          f"exit {r.returncode}, {len(lines)} line(s) on stderr", wrong_as_good=r.returncode == 0)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1 and lines[0].startswith(f"orthocal {node}: --params-file {path}"), \
        r.stderr
    assert FILES[kind][1] in lines[0] and "Traceback" not in r.stderr


@pytest.mark.fault
@pytest.mark.parametrize("node", NODES)
def test_a_params_file_value_of_the_wrong_type_is_one_line(node, tmp_path, fault):
    name = WRONG_TYPE[node]
    path = tmp_path / "params.yaml"
    path.write_text(f"/**:\n  ros__parameters:\n    {name}: [1, 2]\n")
    r = _start(node, path)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    fault(f"`{node} --params-file` with {name} a list", "a value of the wrong type",
          f"exit {r.returncode}, {len(lines)} line(s)", wrong_as_good=r.returncode == 0)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert lines == [lines[0]] and lines[0].startswith(f"orthocal {node}: bad parameter {name}"), \
        r.stderr


def test_the_shipped_params_file_is_taken():
    from orthocal_ros import files            # ROS-free check (inner: the module's only use)
    from orthocal_ros.paths import default_params_file
    assert files.params_yaml(default_params_file()) is None
