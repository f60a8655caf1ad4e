#!/usr/bin/env python3
"""Generate and install the vendored ROS interfaces (tf2_msgs, control_msgs) into this venv.

ROS 2 Jazzy comes from the Python package index here, and the index has no tf2_msgs or
control_msgs wheel. This runs rosidl on the vendored definitions (vendor/tf2_msgs: TFMessage,
TF2Error; vendor/control_msgs: the FollowJointTrajectory action with JointTolerance and
JointComponentTolerance) with the generator wheels, through CMake, and installs each result
where the wheels' own interface packages are: lib/ (the C libraries, found like the wheels'
through the LD_LIBRARY_PATH that the ros_wheels_bootstrapper gives every interpreter of the
venv), lib/pythonX.Y/site-packages/<package>, and share/ (the ament index entries beside the
wheels').

    .venv/bin/python scripts/build_interfaces.py [--force] [--keep-build DIR] [PACKAGE ...]

Run by `make` after pip. Idempotent per package: if the installed package was built from the
same inputs and still imports and serializes, nothing is done. Any failure exits non-zero with
what failed and the end of the step's log. Needs cmake >= 3.20, a C and a C++ compiler and the
headers of this Python (Python.h); the CMake packages come from requirements-interfaces.txt
(action_msgs and unique_identifier_msgs, which an action's generated types use, come with
rclpy; trajectory_msgs with common_interfaces).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENDOR = ROOT / "vendor"
WHEEL_FIX = ROOT / "scripts" / "wheel_targets.cmake"
MIN_CMAKE = (3, 20)
STAMP_NAME = "orthocal-build.sha256"
# CMake package the build finds -> the pip requirement that installs it into the venv.
CMAKE_PACKAGES = {
    "ament_cmake_core": "ros-jazzy-ament-cmake-core",
    "ament_cmake_python": "ros-jazzy-ament-cmake-python",
    "ament_cmake_ros": "ros-jazzy-ament-cmake-ros",
    "python_cmake_module": "ros-jazzy-python-cmake-module",
    "rosidl_cmake": "ros-jazzy-rosidl-cmake",
    "rosidl_generator_c": "ros-jazzy-rosidl-generator-c",
    "rosidl_generator_py": "ros-jazzy-rosidl-generator-py",
    "rosidl_generator_type_description": "ros-jazzy-rosidl-generator-type-description",
    "rosidl_typesupport_c": "ros-jazzy-rosidl-typesupport-c",
    "rosidl_typesupport_fastrtps_c": "ros-jazzy-rosidl-typesupport-fastrtps-c",
    "rosidl_typesupport_introspection_c": "ros-jazzy-rosidl-typesupport-introspection-c",
    "builtin_interfaces": "ros-jazzy-common-interfaces",
    "geometry_msgs": "ros-jazzy-common-interfaces",
    # control_msgs' FollowJointTrajectory (an action: its goal id and status types).
    "action_msgs": "ros-jazzy-rclpy",
    "unique_identifier_msgs": "ros-jazzy-rclpy",
    "std_msgs": "ros-jazzy-common-interfaces",
    "trajectory_msgs": "ros-jazzy-common-interfaces",
}
# Per vendored package: a script that imports, serializes and deserializes every message
# through the installed type supports (rclpy.serialization goes through rmw_fastrtps_cpp and
# the package's Fast DDS C library); for the action, its Goal, Result and Feedback and the
# SendGoal/GetResult service messages and FeedbackMessage rclpy's action client and server
# exchange. The packages are built in this order (none depends on another).
CHECKS = {
    "tf2_msgs": """
from rclpy.serialization import deserialize_message, serialize_message
from tf2_msgs.msg import TF2Error, TFMessage
from geometry_msgs.msg import TransformStamped
t = TransformStamped()
t.header.frame_id, t.child_frame_id, t.transform.rotation.w = "a", "b", 1.0
for msg in (TFMessage(transforms=[t]), TF2Error(error=TF2Error.LOOKUP_ERROR, error_string="x")):
    assert deserialize_message(serialize_message(msg), type(msg)) == msg, msg
""",
    "control_msgs": """
from rclpy.serialization import deserialize_message, serialize_message
from control_msgs.action import FollowJointTrajectory as F
from control_msgs.msg import JointComponentTolerance, JointTolerance
from trajectory_msgs.msg import JointTrajectoryPoint
from builtin_interfaces.msg import Duration
goal = F.Goal()
goal.trajectory.joint_names = ["q1", "q2"]
goal.trajectory.points = [JointTrajectoryPoint(positions=[0.1, -0.2],
                                               time_from_start=Duration(sec=1, nanosec=5))]
goal.path_tolerance = [JointTolerance(name="q1", position=0.01, velocity=0.0,
                                      acceleration=-1.0)]
goal.goal_tolerance = [JointTolerance(name="q2", position=1e-4)]
goal.component_goal_tolerance = [JointComponentTolerance(
    joint_name="q1", component=JointComponentTolerance.TRANSLATION, position=0.5)]
goal.goal_time_tolerance = Duration(sec=0, nanosec=500000000)
result = F.Result(error_code=F.Result.GOAL_TOLERANCE_VIOLATED, error_string="q1 off by 1 mm")
feedback = F.Feedback(joint_names=["q1"], desired=JointTrajectoryPoint(positions=[1.0]))
send = F.Impl.SendGoalService.Request(goal=goal)
get = F.Impl.GetResultService.Response(status=4, result=result)
fbm = F.Impl.FeedbackMessage(feedback=feedback)
for msg in (goal, result, feedback, send, get, fbm):
    assert deserialize_message(serialize_message(msg), type(msg)) == msg, msg
assert (F.Result.SUCCESSFUL, F.Result.INVALID_GOAL, F.Result.INVALID_JOINTS,
        F.Result.OLD_HEADER_TIMESTAMP, F.Result.PATH_TOLERANCE_VIOLATED) == (0, -1, -2, -3, -4)
""",
}


class BuildError(RuntimeError):
    pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="rebuild even if up to date")
    ap.add_argument("--keep-build", type=Path, metavar="DIR",
                    help="build in DIR/<package> and keep it (default: a temporary directory)")
    ap.add_argument("packages", nargs="*", metavar="PACKAGE",
                    help=f"build only these (default: all of {', '.join(CHECKS)})")
    args = ap.parse_args(argv)
    unknown = sorted(set(args.packages) - set(CHECKS))
    if unknown:
        ap.error(f"not a vendored package: {', '.join(unknown)} (vendored: {', '.join(CHECKS)})")
    if sys.prefix == sys.base_prefix:
        return _fail("interfaces", "run this with the project's virtual environment's Python "
                     "(.venv/bin/python), not a system interpreter")
    for package in [p for p in CHECKS if not args.packages or p in args.packages]:
        rc = _build_one(package, Path(sys.prefix), args)
        if rc:
            return rc
    return 0


def _build_one(package: str, prefix: Path, args) -> int:
    started = time.monotonic()
    try:
        digest = _inputs_digest(package, prefix)
        stamp = prefix / "share" / package / STAMP_NAME
        if not args.force and stamp.is_file() and stamp.read_text().strip() == digest:
            if _check(package, prefix, quiet=True):
                print(f"{package}: up to date in {prefix}")
                return 0
        env = _environment(prefix)
        cmake = _preflight(prefix)
        if args.keep_build:
            build = args.keep_build.resolve() / package
            shutil.rmtree(build, ignore_errors=True)
            build.mkdir(parents=True)
            times = _build(package, cmake, prefix, build, env)
        else:
            with tempfile.TemporaryDirectory(prefix=f"{package}-build-") as tmp:
                try:
                    times = _build(package, cmake, prefix, Path(tmp), env)
                except BuildError:
                    kept = Path(tempfile.mkdtemp(prefix=f"{package}-failed-"))
                    shutil.copytree(tmp, kept, dirs_exist_ok=True)
                    sys.stderr.write(f"{package}: build tree kept in {kept}\n")
                    raise
        if not _check(package, prefix, quiet=False):
            raise BuildError("installed, but the check (import, serialize, deserialize each "
                             "message) failed: see above")
        stamp.write_text(digest + "\n")
    except BuildError as exc:
        return _fail(package, str(exc))
    total = time.monotonic() - started
    steps = ", ".join(f"{k} {v:.1f} s" for k, v in times.items())
    print(f"{package}: generated and installed into {prefix} in {total:.1f} s ({steps})")
    return 0


def _fail(package: str, message: str) -> int:
    sys.stderr.write(f"\nERROR: {package} interface generation failed: {message}\n")
    return 1


def _inputs_digest(package: str, prefix: Path) -> str:
    """Hash of everything the installed package is made from: sources, build files, Python,
    and the installed versions of the packages it is built with and links to (a pip upgrade
    of geometry_msgs, say, rebuilds it)."""
    h = hashlib.sha256()
    files = sorted(p for p in (VENDOR / package).rglob("*") if p.is_file())
    for path in files + [WHEEL_FIX, Path(__file__)]:
        h.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes() + b"\0")
    for pkg in sorted(set(CMAKE_PACKAGES) | {"rclpy", "rmw_fastrtps_cpp"}):
        manifest = prefix / "share" / pkg / "package.xml"
        h.update(pkg.encode() + b"\0" + (manifest.read_bytes() if manifest.is_file() else b"")
                 + b"\0")
    h.update(sys.version.encode())
    return h.hexdigest()


def _environment(prefix: Path) -> dict:
    """The child processes' environment: this venv's ROS and nothing else (a sourced ROS
    installation on the same machine must not leak into the build)."""
    env = dict(os.environ)
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH",
                "ROS_DISTRO", "ROS_VERSION", "ROS_PYTHON_VERSION"):
        env.pop(var, None)
    # ament_index_get_resources() (which type supports exist) reads AMENT_PREFIX_PATH.
    env["AMENT_PREFIX_PATH"] = str(prefix)
    env["PATH"] = os.pathsep.join([str(prefix / "bin"), env.get("PATH", "")])
    return env


def _preflight(prefix: Path) -> str:
    """Every tool and package the build needs, with what to install when one is missing."""
    cmake = shutil.which("cmake")
    if cmake is None:
        raise BuildError(f"cmake (>= {'.'.join(map(str, MIN_CMAKE))}) is not on PATH: "
                         "install it (Debian: apt-get install cmake; or pip install cmake)")
    out = subprocess.run([cmake, "--version"], capture_output=True, text=True).stdout
    found = re.search(r"(\d+)\.(\d+)", out)
    if not found or tuple(map(int, found.groups())) < MIN_CMAKE:
        raise BuildError(f"{cmake} is too old ({out.splitlines()[0] if out else '?'}); "
                         f"need >= {'.'.join(map(str, MIN_CMAKE))}")
    for tool, env_var in (("cc", "CC"), ("c++", "CXX")):
        if not (os.environ.get(env_var) or shutil.which(tool)):
            raise BuildError(f"no {tool} compiler on PATH (Debian: apt-get install gcc g++)")
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        raise BuildError(f"this Python's headers are missing ({include}/Python.h); "
                         f"Debian: apt-get install python{sys.version_info[0]}."
                         f"{sys.version_info[1]}-dev")
    missing = sorted({pip for pkg, pip in CMAKE_PACKAGES.items()
                      if not (prefix / "share" / pkg / "cmake" / f"{pkg}Config.cmake").is_file()})
    if missing:
        raise BuildError("CMake packages missing from the venv; pip install "
                         + " ".join(missing) + " (see requirements-interfaces.txt)")
    for module, pip in (("catkin_pkg", "catkin_pkg"), ("numpy", "numpy"), ("em", "empy"),
                        ("lark", "lark")):
        try:
            __import__(module)
        except ImportError:
            raise BuildError(f"Python module {module} missing: pip install {pip}") from None
    return cmake


def _build(package: str, cmake: str, prefix: Path, build: Path, env: dict) -> dict:
    import numpy
    jobs = str(max(1, os.cpu_count() or 1))
    steps = {
        "configure": [
            cmake, "-S", str(VENDOR / package), "-B", str(build / "tree"),
            f"-DCMAKE_INSTALL_PREFIX={prefix}",
            f"-DCMAKE_PREFIX_PATH={prefix}",
            f"-DPython3_EXECUTABLE={sys.executable}",
            f"-DPYTHON_EXECUTABLE={sys.executable}",
            f"-DCMAKE_PROJECT_INCLUDE={WHEEL_FIX}",
            f"-DORTHOCAL_PYTHON_INCLUDE_DIR={sysconfig.get_paths()['include']}",
            f"-DORTHOCAL_NUMPY_INCLUDE_DIR={numpy.get_include()}",
            "-DBUILD_TESTING=OFF",
        ],
        "build": [cmake, "--build", str(build / "tree"), "--parallel", jobs],
        "install": [cmake, "--install", str(build / "tree")],
    }
    times = {}
    for name, cmd in steps.items():
        if name == "install":
            _remove_installed(package, prefix)
        log = build / f"{name}.log"
        t0 = time.monotonic()
        with open(log, "w") as fh:
            rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                stdin=subprocess.DEVNULL).returncode
        times[name] = time.monotonic() - t0
        if rc != 0:
            tail = "\n".join(log.read_text(errors="replace").splitlines()[-60:])
            sys.stderr.write(f"--- last lines of the {name} log ---\n{tail}\n---\n")
            raise BuildError(f"step '{name}' exited with {rc}: {' '.join(cmd)}")
    site = Path(sysconfig.get_paths()["purelib"])
    if not (site / package / "msg" / "__init__.py").is_file():
        raise BuildError(f"installed, but {package} is not in this Python's site-packages "
                         f"({site}): the CMake install put it elsewhere")
    return times


def _remove_installed(package: str, prefix: Path) -> None:
    """What an earlier build installed, so that no file of an older generation stays behind
    (called once the new build has succeeded)."""
    site = Path(sysconfig.get_paths()["purelib"])
    for path in (site / package, prefix / "share" / package, prefix / "include" / package,
                 *site.glob(f"{package}-*.egg-info"), *(prefix / "lib").glob(f"lib{package}__*"),
                 *(prefix / "share" / "ament_index" / "resource_index").glob(f"*/{package}")):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def _check(package: str, prefix: Path, quiet: bool) -> bool:
    """A fresh interpreter of the venv imports, serializes and deserializes each message."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "LD_LIBRARY_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    res = subprocess.run([str(prefix / "bin" / "python"), "-c", CHECKS[package]],
                         capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL,
                         cwd=str(prefix))
    if res.returncode != 0 and not quiet:
        sys.stderr.write(res.stdout + res.stderr)
    return res.returncode == 0


if __name__ == "__main__":
    sys.exit(main())
