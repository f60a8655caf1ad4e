"""What a Jazzy install gets: the launch file, the files it names, and package.xml's dependencies.

There is no `launch` package here, so the launch file is read with xml.etree and its few
substitutions ($(var ...), $(find-pkg-share ...)) are resolved against setup.py's data_files:
every executable it starts must be an entry point setup.py declares (and import), every file
it names must be in the tree and installed, and every parameter it sets must be one the
params file has for that node.
"""
import ast
import importlib
import os
import re
import runpy
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from unittest import mock

import pytest
import yaml

from orthocal_ros import cli
from orthocal_ros.nodes import NODES

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "orthocal.launch.xml"
LAUNCHED = {"encoder_sim", "camera_sim", "planner", "calibrator",    # what the launch file starts
            "visualizer"}
LAUNCHED_VISION = LAUNCHED | {"board_detector"}                       # ... with vision:=true

# top-level module imported by the code -> the rosdep key package.xml must declare for it
ROSDEP_KEY = {
    "rclpy": "rclpy", "rcl_interfaces": "rcl_interfaces",
    "builtin_interfaces": "builtin_interfaces", "geometry_msgs": "geometry_msgs",
    "sensor_msgs": "sensor_msgs", "std_srvs": "std_srvs", "diagnostic_msgs": "diagnostic_msgs",
    "trajectory_msgs": "trajectory_msgs", "tf2_msgs": "tf2_msgs", "control_msgs": "control_msgs",
    "visualization_msgs": "visualization_msgs", "std_msgs": "std_msgs",
    "rosgraph_msgs": "rosgraph_msgs",       # /clock (orthocal replay --clock)
    "ament_index_python": "ament_index_python",
    "numpy": "python3-numpy", "scipy": "python3-scipy", "matplotlib": "python3-matplotlib",
    "yaml": "python3-yaml", "ruamel": "python3-ruamel.yaml", "cv2": "python3-opencv",
    "rosbags": "python3-rosbags-pip",
    "mcap": "mcap-ros2-support",            # mcap has no key of its own: mcap-ros2-support's pip
    "mcap_ros2": "mcap-ros2-support",       # install brings it
    "zstandard": "mcap-ros2-support",       # no key either: mcap requires it, so it comes along
    "pytest": "python3-pytest",
    "cvxpy": "python3-cvxpy-pip", "distributed": "python3-distributed-pip",
}
LOCAL = {"orthocal_ros", "msg_bridge", "conftest", "replay_check"}


@pytest.fixture(scope="module")
def setup_kwargs():
    """The keyword arguments setup.py passes to setuptools.setup()."""
    cwd = Path.cwd()
    os.chdir(ROOT)                              # find_packages() looks in the working directory
    try:
        with mock.patch("setuptools.setup") as setup:
            runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    finally:
        os.chdir(cwd)
    (args, kwargs), = setup.call_args_list
    return kwargs


@pytest.fixture(scope="module")
def package_xml():
    return ET.parse(ROOT / "package.xml").getroot()


@pytest.fixture(scope="module")
def installed(setup_kwargs):
    """Install path (share/...) -> source path, from data_files."""
    out = {}
    for dest, files in setup_kwargs["data_files"]:
        for f in files:
            out[f"{dest}/{Path(f).name}"] = ROOT / f
    return out


@pytest.fixture(scope="module")
def launch():
    root = ET.parse(LAUNCH).getroot()
    assert root.tag == "launch"
    return root


def substitute(text, args, pkg_name):
    """The launch substitutions this file uses; anything else fails the test."""
    def one(m):
        kind, _, value = m.group(1).partition(" ")
        if kind == "var":
            assert value in args, f"$(var {value}) names no <arg>"
            return substitute(args[value], args, pkg_name)
        if kind == "find-pkg-share":
            assert value == pkg_name, f"$(find-pkg-share {value}) is not this package"
            return f"share/{pkg_name}"
        raise AssertionError(f"substitution $({m.group(1)}) not understood by this test")
    return re.sub(r"\$\(([^()]*)\)", one, text)


def started_nodes(launch, args):
    """The <node> elements that run for these argument values (if/unless conditions)."""
    out = []
    for node in launch.iter("node"):
        cond = {k: substitute(node.get(k), args, "orthocal_ros") for k in ("if", "unless")
                if node.get(k) is not None}
        for v in cond.values():
            assert v in ("true", "false"), f"condition {v!r} is not a boolean"
        if cond.get("if", "true") == "true" and cond.get("unless", "false") == "false":
            out.append(node)
    return out


def arg_defaults(launch):
    args = {}
    for a in launch.findall("arg"):
        assert a.get("description"), f"arg {a.get('name')} has no description"
        args[a.get("name")] = a.get("default")
    return args


def test_launch_file_is_installed(installed):
    assert installed.get("share/orthocal_ros/launch/orthocal.launch.xml") == LAUNCH
    for f in (ROOT / "launch").iterdir():
        assert f in installed.values(), f"{f.name} is not in setup.py's data_files"


def test_launch_execs_are_declared_entry_points_that_import(launch, setup_kwargs, package_xml):
    pkg_name = package_xml.findtext("name")
    assert pkg_name == setup_kwargs["name"] == "orthocal_ros"
    scripts = dict(re.fullmatch(r"\s*(\S+)\s*=\s*(\S+)\s*", s).groups()
                   for s in setup_kwargs["entry_points"]["console_scripts"])
    nodes = list(launch.iter("node"))
    assert {n.get("exec") for n in nodes} == LAUNCHED_VISION
    for node in nodes:
        assert node.get("pkg") == pkg_name
        exe = node.get("exec")
        assert exe in scripts, f"exec {exe!r} is no console script of setup.py"
        module, func = scripts[exe].split(":")
        assert callable(getattr(importlib.import_module(module), func))


def installed_nodes(setup_kwargs):
    """The console scripts setup.py installs for nodes: name -> module."""
    scripts = dict(re.fullmatch(r"\s*(\S+)\s*=\s*(\S+):main\s*", s).groups()
                   for s in setup_kwargs["entry_points"]["console_scripts"])
    return {name: module for name, module in scripts.items() if name != "orthocal"}


def test_orthocal_run_accepts_every_node_setup_py_installs(setup_kwargs, capsys):
    """One list of nodes (orthocal_ros.nodes.NODES): each installed node is `orthocal run NODE`
    (its --help answers at once and starts nothing); a name outside the list is refused."""
    nodes = installed_nodes(setup_kwargs)
    assert sorted(nodes) == sorted(NODES) and "board_detector" in nodes
    for name, module in nodes.items():
        assert module == f"orthocal_ros.nodes.{name}"
        assert cli.main(["run", name, "--help"]) == 0, name
        out = capsys.readouterr().out
        assert out.startswith("usage: orthocal ") and out.count("\n") > 3, (name, out)
    assert cli.main(["run", "no_such_node"]) == 2
    assert "board_detector" in capsys.readouterr().err


@pytest.mark.parametrize("vision", ["false", "true"])
def test_launch_starts_each_node_once_with_the_params_file(launch, installed, vision):
    args = arg_defaults(launch)
    assert set(args) == {"params_file", "vision", "mechanism", "markers", "namespace"}
    assert "visualizer" not in {n.get("exec") for n in started_nodes(
        launch, dict(args, vision=vision, markers="false"))}
    args["vision"] = vision
    nodes = started_nodes(launch, args)
    expected = LAUNCHED_VISION if vision == "true" else LAUNCHED
    assert sorted(n.get("exec") for n in nodes) == sorted(expected)
    for node in nodes:
        assert substitute(node.get("namespace"), args, "orthocal_ros") == "orthocal"
        assert node.get("name") == node.get("exec")
        files = [substitute(p.get("from"), args, "orthocal_ros")
                 for p in node.findall("param") if p.get("from") is not None]
        assert len(files) == 1, files
        src = installed.get(files[0])
        assert src is not None and src.is_file(), f"{files[0]} is not installed from the tree"
        assert src == ROOT / "config" / "orthocal.yaml"
    camera = next(n for n in nodes if n.get("exec") == "camera_sim")
    modes = [p.get("value") for p in camera.findall("param") if p.get("name") == "mode"]
    assert modes == (["vision"] if vision == "true" else [])
    for node in nodes:                 # the mechanism argument reaches every node that has it
        values = [p.get("value") for p in node.findall("param") if p.get("name") == "mechanism"]
        assert values == ([] if node.get("exec") == "board_detector" else ["$(var mechanism)"])
    calibrator = next(n for n in nodes if n.get("exec") == "calibrator")
    remaps = {r.get("from"): r.get("to") for r in calibrator.findall("remap")}
    assert remaps == ({"image_raw": "image_recorded"} if vision == "true" else {})


def test_launch_parameters_exist_in_the_params_file(launch):
    from orthocal_ros.nodes.camera_sim import MODES
    params = yaml.safe_load((ROOT / "config" / "orthocal.yaml").read_text())
    for node in launch.iter("node"):
        ns = substitute(node.get("namespace"), arg_defaults(launch), "orthocal_ros")
        section = f"/{ns}/{node.get('name')}"
        assert section in params, f"config/orthocal.yaml has no {section} for the launched node"
        declared = params[section]["ros__parameters"]
        for p in node.findall("param"):
            if p.get("name") is not None:
                assert p.get("name") in declared, f"{section} has no parameter {p.get('name')}"
                assert p.get("from") is None
        if node.get("exec") == "camera_sim":
            for p in node.findall("param[@name='mode']"):
                assert p.get("value") in MODES


def imported_modules():
    """Top-level modules imported anywhere in the shipped code, the tests and the scripts."""
    out = {}
    for folder in ("orthocal_ros", "msg_bridge", "test", "scripts"):
        for f in (ROOT / folder).rglob("*.py"):
            for n in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(n, ast.Import):
                    names = [a.name for a in n.names]
                elif isinstance(n, ast.ImportFrom) and n.level == 0:
                    names = [n.module]
                else:
                    continue
                for name in names:
                    out.setdefault(name.split(".")[0], f.relative_to(ROOT))
    return {m: f for m, f in out.items()
            if m not in sys.stdlib_module_names and m not in LOCAL
            and not any((ROOT / d / f"{m}.py").is_file() for d in ("scripts", "test"))}


def test_package_xml_declares_every_imported_dependency(package_xml):
    declared = {e.text for e in package_xml
                if e.tag in ("depend", "exec_depend", "build_depend", "test_depend")}
    for module, where in imported_modules().items():
        assert module in ROSDEP_KEY, (f"{where} imports {module}: add its rosdep key to "
                                      "package.xml and to ROSDEP_KEY here")
        assert ROSDEP_KEY[module] in declared, f"package.xml lacks {ROSDEP_KEY[module]} ({module})"
    for launch_pkg in ("launch", "launch_xml", "launch_ros", "ros2launch"):
        assert launch_pkg in declared
    assert package_xml.find("export/build_type").text == "ament_python"


def test_colcon_test_finds_pytest_and_the_suite(setup_kwargs):
    """colcon-core runs pytest when `pytest` is a test dependency of setup.py."""
    assert "pytest" in setup_kwargs["extras_require"]["test"]
    assert "pytest" in setup_kwargs["tests_require"]
    ini = (ROOT / "pytest.ini").read_text()
    assert re.search(r"^testpaths\s*=\s*test\s*$", ini, re.M)
