"""Files that parameters name, broken field by field, through real nodes: a node started with
one exits with status 2 and one line; a running node refuses `ros2 param set` with the reason
and stays alive (its process never exits, no traceback), takes the good file afterwards, and
refuses a start once that file is broken on disk behind its back."""
import subprocess
import sys
import time
from functools import lru_cache

import pytest

from broken_files import NOISE_CASES, RESULT_CASES, noise_doc, result_doc, write_case

pytestmark = pytest.mark.ros

# one case of each kind of fault at start (the ROS-free sweep has every field)
START_RESULT = ("state_error", "mechanism", "order_repeated", "values_reordered",
                "length_negative", "not_yaml")
START_NOISE = ("version_9", "sigma_negative", "systematic_negative")
STARTS = ([("calibrator", "model_file", c) for c in START_RESULT]
          + [("encoder_sim", "model_file", c) for c in START_RESULT]
          + [("planner", "next_pose_from", c) for c in START_RESULT]
          + [("planner", "noise_model_file", c) for c in START_NOISE])
RESULT_BY_ID = {c[0]: c for c in RESULT_CASES}
NOISE_BY_ID = {c[0]: c for c in NOISE_CASES}


def _file(tmp_path, param, case_id):
    """(path, what the refusal says) of a broken file for `param`."""
    if param == "noise_model_file":
        name, edit, says = NOISE_BY_ID[case_id]
        return write_case(tmp_path / f"{name}.yaml", noise_doc(tmp_path), edit), says
    name, edit, says = RESULT_BY_ID[case_id]
    return write_case(tmp_path / f"{name}.yaml", good_doc(), edit), says


@lru_cache(maxsize=None)
def _good():
    return result_doc()[0]


def good_doc():
    """The good result (one identification per session; write_case copies it)."""
    return _good()


def _start(node, *params):
    return [sys.executable, "-m", f"orthocal_ros.nodes.{node}", "--ros-args",
            *[a for p in params for a in ("-p", p)]]


@pytest.mark.fault
@pytest.mark.parametrize("node,param,case", STARTS, ids=[f"{n}-{p}-{c}" for n, p, c in STARTS])
def test_a_node_started_with_a_broken_file_exits_2_with_one_line(node, param, case, tmp_path,
                                                                 fault):
    path, says = _file(tmp_path, param, case)
    root = () if node == "encoder_sim" else (f"data_root:={tmp_path}",)
    r = subprocess.run(_start(node, *root, f"{param}:={path}"), capture_output=True, text=True,
                       timeout=180)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    fault(f"{node} started with a broken {param} ({case})", "a file that does not fit",
          f"exit {r.returncode}, {len(lines)} line(s)", wrong_as_good=r.returncode == 0)
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"orthocal {node}: bad parameter {param}: ") and says in lines[0]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """calibrator, encoder_sim and planner, each its own process (no bringup: a crash is an
    exit, not a restart), and a client."""
    from orthocal_ros.demo import Client
    d = tmp_path_factory.mktemp("files")
    procs = {n: subprocess.Popen(_start(n, *(() if n == "encoder_sim" else
                                             (f"data_root:={d}",))),
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for n in ("calibrator", "encoder_sim", "planner")}
    client = Client("file_checks_client")
    try:
        for n in procs:                       # up (a loaded machine starts them slowly)
            client.set_params(n, {}, timeout=180)
        yield d, procs, client
    finally:
        client.close()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(2)
        for p in procs.values():
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


PARAMS = [("calibrator", "model_file"), ("encoder_sim", "model_file"),
          ("planner", "next_pose_from"), ("planner", "noise_model_file")]


@pytest.mark.fault
@pytest.mark.parametrize("node,param", PARAMS, ids=[f"{n}-{p}" for n, p in PARAMS])
def test_a_running_node_refuses_every_broken_file_and_stays_alive(live, node, param, fault):
    d, procs, client = live
    good = write_case(d / f"good_{param}.yaml", (noise_doc(d) if param == "noise_model_file"
                                                 else good_doc()), lambda x: x)
    cases = NOISE_CASES if param == "noise_model_file" else RESULT_CASES
    answers = []
    for name, edit, says in cases:
        path = write_case(d / f"{param}_{name}.yaml", (noise_doc(d) if param ==
                                                        "noise_model_file" else good_doc()),
                          edit)
        (r,) = client.set_params(node, {param: str(path)})
        answers.append((name, r.successful, r.reason, says))
    alive = procs[node].poll() is None
    refused = [a for a in answers if not a[1] and a[3] in a[2] and "\n" not in a[2]]
    fault(f"{node} `{param}` set to {len(cases)} broken files, one field each",
          "schema, state, mechanism, names, order, values, lengths, home" if param !=
          "noise_model_file" else "schema, version, frame, kind, sigmas, range, systematic, "
          "rotation",
          f"{len(refused)} of {len(cases)} refused with the reason; node "
          f"{'alive' if alive else 'dead'}", wrong_as_good=any(a[1] for a in answers))
    assert alive, procs[node].stderr.read() if not alive else ""
    assert [a[0] for a in refused] == [c[0] for c in cases], [a for a in answers
                                                              if a not in refused]
    (r,) = client.set_params(node, {param: str(good)})
    assert r.successful, r.reason
    assert procs[node].poll() is None


@pytest.mark.fault
def test_a_model_file_broken_on_disk_after_it_was_set_refuses_the_start(live, fault):
    d, procs, client = live
    path = write_case(d / "in_use.yaml", good_doc(), lambda x: x)
    (r,) = client.set_params("calibrator", {"model_file": str(path)})
    assert r.successful, r.reason
    write_case(path, good_doc(), RESULT_BY_ID["state_error"][1])
    ans = client.call("validate", timeout=60)
    time.sleep(0.5)
    alive = procs["calibrator"].poll() is None
    fault("model_file broken on disk after it was set", "run.state rewritten to error",
          f"validate {'refused' if not ans.success else 'started'}: one line; node "
          f"{'alive' if alive else 'dead'}", wrong_as_good=ans.success)
    assert not ans.success and "run.state is 'error'" in ans.message, ans.message
    assert alive and "\n" not in ans.message
    (r,) = client.set_params("calibrator", {"model_file": ""})
    assert r.successful and client.call("cancel").message.startswith("refused: nothing")
