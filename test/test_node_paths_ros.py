"""Issue 22: a node path parameter naming a read-only folder the node must write into (the
calibrator's bag_dir, output_dir, noise_model_file, and data_root for the history database)
is refused at start (exit 2, one line naming the parameter and the folder) and at set time
(the node alive); read-only inputs (model_file, the planner's noise_model_file and
next_pose_from, a planner's data_root) are taken from a read-only folder. The read-only
folder is a tmpfs remounted read-only (root), as test_cli_paths.py makes it: there
permission bits stop no write."""
import os
import subprocess
import sys
import uuid

import pytest

from broken_files import noise_doc, result_doc, write_case

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """(a writable data root, its read-only folder `ro` holding result.yaml and nm.yaml)."""
    if os.geteuid() != 0:
        pytest.skip("a read-only mount needs root (chmod stops no write for root)")
    d = tmp_path_factory.mktemp("noderoot")
    ro = d / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", f"ro_{uuid.uuid4().hex[:8]}",
                       str(ro)]).returncode:
        pytest.skip("no tmpfs could be mounted")
    try:
        write_case(ro / "result.yaml", result_doc()[0], lambda x: x)
        write_case(ro / "nm.yaml", noise_doc(d), lambda x: x)
        assert subprocess.run(["mount", "-o", "remount,ro", str(ro)]).returncode == 0
        yield d, ro
    finally:
        if subprocess.run(["umount", str(ro)]).returncode:
            subprocess.run(["umount", "-l", str(ro)])


def _cmd(node, ns, *params):
    return [sys.executable, "-m", f"orthocal_ros.nodes.{node}", "--ros-args",
            "-r", f"__ns:=/{ns}", *[a for p in params for a in ("-p", p)]]


# (node, parameters ({d}: the data root, {ro}: its read-only folder), refused parameter)
STARTS = {
    "calibrator bag_dir": ("calibrator", ["bag_dir:={ro}/bags"], "bag_dir"),
    "calibrator output_dir": ("calibrator", ["output_dir:={ro}/results"], "output_dir"),
    "calibrator output_dir itself": ("calibrator", ["output_dir:={ro}"], "output_dir"),
    "calibrator noise_model_file": ("calibrator", ["noise_model_file:={ro}/nm_new.yaml"],
                                    "noise_model_file"),
    "calibrator model_file": ("calibrator", ["model_file:={ro}/result.yaml"], None),
    "encoder_sim model_file": ("encoder_sim", ["model_file:={ro}/result.yaml"], None),
    "planner noise_model_file": ("planner", ["noise_model_file:={ro}/nm.yaml"], None),
    "planner next_pose_from": ("planner", ["next_pose_from:={ro}/result.yaml"], None),
    "planner data_root": ("planner", ["data_root:={ro}", "noise_model_file:={ro}/nm.yaml"],
                          None),
}


@pytest.mark.fault
@pytest.mark.parametrize("case", STARTS)
def test_a_node_path_parameter_on_a_read_only_folder_at_start(root, fault, case):
    d, ro = root
    node, params, refused = STARTS[case]
    params = [p.format(d=d, ro=ro) for p in params]
    if node != "encoder_sim" and not any(p.startswith("data_root") for p in params):
        params.append(f"data_root:={d}")
    ns = f"np{uuid.uuid4().hex[:6]}"
    proc = subprocess.Popen(_cmd(node, ns, *params), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        rc = proc.wait(timeout=45)
    except subprocess.TimeoutExpired:
        rc = None                              # running: the parameters were taken
        proc.send_signal(2)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    err = proc.stderr.read()
    lines = [x for x in err.splitlines() if x.strip() and "bad parameter" in x]
    expect = refused
    fault(f"{case} in a read-only folder at start", "a read-only tmpfs",
          "running" if rc is None else f"exit {rc}: {lines[:1]}",
          wrong_as_good=expect is not None and rc is None)
    if expect is None:
        assert rc is None and not lines, err
        return
    assert rc == 2 and len([x for x in err.splitlines() if x.strip()]) == 1, err
    assert lines[0].startswith(f"orthocal {node}: bad parameter {expect}: "), lines
    assert f"cannot write in {ro}" in lines[0] and "Read-only file system" in lines[0], lines


def test_a_read_only_data_root_is_refused_for_the_history_database(root, fault):
    """A calibrator's data_root in a read-only folder, with and without a robot_id (the
    history database): refused at start (bag_dir and output_dir lie inside it, so the first
    of them is the parameter named)."""
    d, ro = root
    for extra in ([], ["robot_id:=''"]):
        r = subprocess.run(_cmd("calibrator", f"np{uuid.uuid4().hex[:6]}", f"data_root:={ro}",
                                *extra), capture_output=True, text=True, timeout=120)
        lines = [x for x in r.stderr.splitlines() if x.strip()]
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert f"cannot write in {ro}" in lines[0], lines


@pytest.mark.fault
def test_a_running_calibrator_refuses_a_read_only_folder_when_set(root, fault):
    from orthocal_ros.demo import Client
    d, ro = root
    ns = f"np{uuid.uuid4().hex[:6]}"
    proc = subprocess.Popen(_cmd("calibrator", ns, f"data_root:={d}"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    client = Client(f"paths_client_{ns}", namespace=ns)
    try:
        client.set_params("calibrator", {}, timeout=180)            # up
        answers = {}
        for name, value in (("bag_dir", f"{ro}/bags"), ("output_dir", f"{ro}/results"),
                            ("noise_model_file", f"{ro}/nm_new.yaml")):
            (r,) = client.set_params("calibrator", {name: value})
            answers[name] = (r.successful, r.reason)
        oks = client.set_params("calibrator", {"bag_dir": f"{d}/bags2"}) + \
            client.set_params("calibrator", {"model_file": f"{ro}/result.yaml"})
        alive = proc.poll() is None
        refused = [n for n, (s, why) in answers.items()
                   if not s and why.startswith(f"{n} ") and f"cannot write in {ro}" in why]
        fault("calibrator bag_dir / output_dir / noise_model_file set to a read-only folder",
              "a read-only tmpfs", f"{len(refused)} of 3 refused naming it; node "
              f"{'alive' if alive else 'dead'}",
              wrong_as_good=any(s for s, _ in answers.values()))
        assert refused == list(answers), answers
        assert all(r.successful for r in oks), [r.reason for r in oks]   # a read-only input
        assert alive
    finally:
        client.close()
        proc.send_signal(2)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
