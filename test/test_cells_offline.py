"""Several cells: every offline command finds a run's topics in whatever namespace it ran.

A cell under /cell1 records /cell1/calibration_status, /cell1/joint_states...; the offline
tools read the namespace from the bag's own topic list (records/run_topics.py), never a fixed
/orthocal prefix. A bag holding two cells' runs is refused, naming both namespaces.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cell_bags import SAMPLE, namespaced_copy
from orthocal_ros.errors import BagError, InvalidInputError
from orthocal_ros.noise.configurations import configuration_1
from orthocal_ros.noise.qualify import QualifiedNoiseModel, save_noise_model
from orthocal_ros.records.run_topics import (namespace_arg, namespace_of, relative, remapped,
                                             run_namespace)

ROOT = Path(__file__).resolve().parents[1]
ROS = pytest.mark.ros
LIVE = SAMPLE / "result.yaml"


def cli(*args, timeout=180):
    """(exit status, stdout + stderr) of `python -m orthocal_ros.cli ARGS`."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "orthocal_ros.cli", *map(str, args)], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stdout + r.stderr


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("cells")
    nm = save_noise_model(d / "nm.yaml", QualifiedNoiseModel.from_camera_noise_model(
        configuration_1().camera_noise))
    return {"cell": namespaced_copy(d / "cell1_run", "/cell1"),
            "deep": namespaced_copy(d / "plant_run", "/plant/cell_7"),
            "two": namespaced_copy(d / "two_runs", "/cell1", also="/cell2"),
            "nm": nm, "dir": d}


# command line -> (exit status, a text the output must hold)
COMMANDS = {
    "identify": (["identify", "--bag", "{bag}", "--compare", str(LIVE)], 0,
                 "max |offline - live| = 0"),
    # the sample is a calibration: validate reads its status and names the kind
    "validate": (["validate", "--bag", "{bag}"], 1, "not a validation run's bag"),
    "systematic": (["systematic", "--bag", "{bag}", "--noise-model", "{nm}", "--out",
                    "{out}.yaml"], 0, "residuals"),
    "report": (["report", "{bag}", "--out", "{out}"], 0, ""),
    "recover": (["recover", "{bag}", "--out", "{out}"], 0, "recovered"),
    "replay": (["replay", "--rate", "50", "{bag}"], 0, ""),
    "replay --namespace": (["replay", "--rate", "50", "--namespace", "/cell9", "{bag}"], 0, ""),
}


def _marks(name):
    return [ROS] if name.startswith("replay") else []


@pytest.mark.fault
@pytest.mark.parametrize("space", ["cell", "deep"])
@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n)) for n in COMMANDS])
def test_every_offline_command_reads_a_namespaced_run(bags, fault, name, space):
    args, code, said = COMMANDS[name]
    out = bags["dir"] / f"{space}_{name.replace(' ', '_').replace('-', '')}"
    status, text = cli(*[a.format(bag=bags[space], nm=bags["nm"], out=out) for a in args])
    fault(f"`orthocal {name}` of a run recorded under a namespace ({space})",
          "topics /cell1/... or /plant/cell_7/... (not /orthocal/...)", f"exit {status}")
    assert "Traceback" not in text and status == code, text
    assert said in text and "no calibration_status" not in text, text
    if name == "recover":                 # the rewritten bag re-identifies as the original
        status, text = cli("identify", "--bag", out, "--compare", LIVE)
        assert status == 0 and "max |offline - live| = 0" in text, text


@pytest.mark.fault
@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n)) for n in COMMANDS
                                  if n not in ("recover", "replay")])
def test_a_bag_of_two_cells_runs_is_refused_naming_both(bags, fault, name):
    args, _, _ = COMMANDS[name]
    out = bags["dir"] / f"two_{name.replace(' ', '_').replace('-', '')}"
    status, text = cli(*[a.format(bag=bags["two"], nm=bags["nm"], out=out) for a in args])
    line = [x for x in text.splitlines() if "namespaces" in x]
    fault(f"`orthocal {name}` of a bag holding two cells' runs",
          "calibration_status under /cell1 and /cell2 in one bag",
          f"exit {status}; {line[0] if line else text[-200:]!r}")
    assert status == 1 and "Traceback" not in text, text
    assert len(line) == 1 and "/cell1, /cell2" in line[0] and str(bags["two"]) in line[0], text


def test_namespace_rules():
    assert namespace_of("/cell1/calibration_status") == "/cell1"
    assert namespace_of("/calibration_status") == ""
    assert namespace_of("/cell1/camera_status") is None
    assert namespace_of("/cell1/calibration_status_old") is None
    assert run_namespace(["/a/b/calibration_status", "/tf_static", "/a/b/joint_states"]) == "/a/b"
    assert run_namespace(["/tf_static"]) is None
    with pytest.raises(BagError, match=r"2 namespaces \(/, /x\)"):
        run_namespace(["/calibration_status", "/x/calibration_status"])
    assert relative("/cell1/joint_states", "/cell1") == "joint_states"
    assert relative("/cell10/joint_states", "/cell1") == "/cell10/joint_states"
    assert relative("/tf_static", "/cell1") == "/tf_static"
    assert relative("/joint_states", "") == "joint_states"
    assert remapped("/cell1/sim/true_pose", "/cell1", "/cell2") == "/cell2/sim/true_pose"
    assert remapped("/tf_static", "/cell1", "/cell2") == "/tf_static"
    assert namespace_arg("cell2/") == "/cell2"
    for bad in ("", "/", "a//b", "1cell", "cell-1", "cell 1"):
        with pytest.raises(InvalidInputError, match="not a ROS namespace"):
            namespace_arg(bad)
