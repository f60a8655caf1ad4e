"""Several cells: a suite's parameters for the cell in a namespace, its frames (ROS-free).

`orthocal bringup --namespace cell1` (and `--write-params` for the launch file) moves the
parameters file's sections into /cell1 and gives every node that names frames the cell's
(cell1/base, cell1/camera); the frame check takes such prefixed names.
"""
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from orthocal_ros.calibrator.settings import frame_name
from orthocal_ros.errors import InvalidInputError
from orthocal_ros.nodes.cell_params import FRAMED, cell_frames, cell_params
from test_packaging import arg_defaults, started_nodes

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "orthocal.yaml"
NODE_MODULES = ("encoder_sim", "camera_sim", "board_detector", "planner", "calibrator",
                "visualizer")


@pytest.mark.ros                     # imports the node modules (rclpy); starts none
def test_every_node_that_names_frames_is_in_the_cell_table():
    for name in NODE_MODULES:
        params = importlib.import_module(f"orthocal_ros.nodes.{name}").PARAMS
        framing = tuple(k for k in ("base_frame", "camera_frame") if k in params)
        assert framing == FRAMED.get(name, ()), name
        for k in framing:
            assert params[k].default == {"base_frame": "base", "camera_frame": "camera"}[k]


@pytest.mark.parametrize("namespace, prefix", [("/cell1", "cell1"),
                                               ("/plant/cell_7", "plant/cell_7")])
def test_the_config_moves_into_the_cell_with_its_frames(namespace, prefix):
    doc = cell_params(CONFIG, namespace)
    given = yaml.safe_load(CONFIG.read_text())
    assert sorted(doc) == sorted(k.replace("/orthocal/", namespace + "/") for k in given)
    for key, section in given.items():
        node = key.rsplit("/", 1)[-1]
        moved = doc[f"{namespace}/{node}"]["ros__parameters"]
        frames = {k: f"{prefix}/{v}" for k, v in (("base_frame", "base"),
                                                  ("camera_frame", "camera"))}
        assert moved == {**section["ros__parameters"],
                         **{k: frames[k] for k in FRAMED.get(node, ())}}, node
    assert cell_frames(namespace) == frames


def test_the_users_own_sections_and_frames_are_kept(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump({
        "/orthocal/calibrator": {"ros__parameters": {"camera_frame": "cam1_optical_frame",
                                                     "seed": 3}},
        "/**": {"ros__parameters": {"use_sim_time": False}},
        "/other/planner": {"ros__parameters": {"seed": 9}}}))
    doc = cell_params(f, "/cell2", nodes=("calibrator", "board_detector"))
    assert doc == {"/cell2/calibrator": {"ros__parameters": {
                       "camera_frame": "cam1_optical_frame", "seed": 3,
                       "base_frame": "cell2/base"}},
                   "/**": {"ros__parameters": {"use_sim_time": False}},
                   "/other/planner": {"ros__parameters": {"seed": 9}}}
    f.write_text("- a list\n")
    with pytest.raises(InvalidInputError, match="not a node: ros__parameters mapping"):
        cell_params(f, "/cell2")


@pytest.mark.parametrize("value, ok", [("base", True), ("cell1/base", True),
                                       ("plant/cell_7/camera", True), ("/base", False),
                                       ("cell1//base", False), ("cell1/", False), ("", False),
                                       ("cell1/ base", False)])
def test_frame_names_take_a_cells_prefix(value, ok):
    why = frame_name("base_frame", value)
    assert (why is None) == ok, why
    if not ok:
        assert why.startswith("base_frame must be a tf frame name") and repr(value) in why


@pytest.mark.parametrize("vision", ["false", "true"])
def test_the_launch_file_in_a_cells_namespace_gets_every_section(tmp_path, vision):
    """`ros2 launch ... namespace:=cell2 params_file:=OUT` with OUT from `orthocal bringup
    --namespace cell2 --write-params OUT`: every launched node finds its section, with the
    cell's frames (the launch file is read with xml.etree, as test_packaging does)."""
    import xml.etree.ElementTree as ET
    out = tmp_path / "cell2.yaml"
    nodes = "encoder_sim,camera_sim,planner,calibrator,visualizer" + (
        ",board_detector" if vision == "true" else "")
    args = ["bringup", "--namespace", "cell2", "--nodes", nodes, "--write-params", str(out)]
    r = subprocess.run([sys.executable, "-m", "orthocal_ros.cli", *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))      # writes, starts nothing
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    launch = ET.parse(ROOT / "launch" / "orthocal.launch.xml").getroot()
    args = dict(arg_defaults(launch), namespace="cell2", vision=vision)
    started = started_nodes(launch, args)
    assert len(started) == len(nodes.split(","))
    for node in started:
        assert node.get("namespace") == "$(var namespace)"
        values = doc[f"/cell2/{node.get('name')}"]["ros__parameters"]
        for k in FRAMED.get(node.get("name"), ()):
            assert values[k] == {"base_frame": "cell2/base", "camera_frame": "cell2/camera"}[k]
