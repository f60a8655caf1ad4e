"""ament_python build of orthocal_ros: `colcon build` on a Jazzy install, `pip install -e .` here.

The console scripts are orthocal and every node of orthocal_ros.nodes.NODES.
"""
import ast
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "orthocal_ros"


def node_names():
    """orthocal_ros.nodes.NODES, read from its source: the build imports none of the package."""
    tree = ast.parse((Path(__file__).parent / PACKAGE / "nodes" / "__init__.py").read_text())
    (value,) = [n.value for n in tree.body if isinstance(n, ast.Assign)
                and [t.id for t in n.targets if isinstance(t, ast.Name)] == ["NODES"]]
    return ast.literal_eval(value)


NODES = node_names()

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_bridge", "msg_bridge.*"]),
    package_data={PACKAGE: ["data/*.xml", "data/*.yaml", "data/mechanisms/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", ["config/fastdds-loopback.xml", "config/orthocal.yaml",
                                     "config/ros-env.sh", "config/orthocal.rviz",
                                     "config/orthocal.foxglove.json"]),
        (f"share/{PACKAGE}/launch", ["launch/orthocal.launch.xml"]),
    ],
    install_requires=["setuptools", "numpy>=1.26.4", "scipy>=1.11.4", "matplotlib>=3.6.3",
                      "PyYAML>=6.0.1", "opencv-python-headless>=4.6", "rosbags>=0.11.9,<0.12",
                      "mcap>=1.6.0,<1.7", "mcap-ros2-support>=0.6.0,<0.7",
                      "ruamel.yaml>=0.17.21,<0.20", "zstandard>=0.22"],
    # what `colcon test` looks for to run pytest (pytest.ini: testpaths = test)
    extras_require={"test": ["pytest"]},
    tests_require=["pytest"],
    zip_safe=True,
    maintainer="orthocal developers",
    maintainer_email="orthocal@example.com",
    description="Online kinematic calibration of parallel mechanisms with optimal pose selection",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"orthocal = {PACKAGE}.cli:main"]
        + [f"{n} = {PACKAGE}.nodes.{n}:main" for n in NODES],
    },
)
