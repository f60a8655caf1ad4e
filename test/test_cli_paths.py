"""Every CLI path error is one line and a non-zero exit (issue 22). Each command's every path
argument against a missing path, a read-only folder, a folder where a file is expected and a
file where a folder is expected: one line on stderr, `orthocal COMMAND: ` naming the path, no
traceback; an input in a read-only folder is read. Each command runs as a subprocess so that a
traceback would show. And a bag with no CRC is read with a warning that says so."""
import os
import shutil
import subprocess
import sys
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml
from mcap.writer import CompressionType, Writer

from msg_bridge.bag import BagReader
from msg_bridge.bag.writer import CHUNK_SIZE, register_topics
from orthocal_ros.noise.configurations import configuration_1
from orthocal_ros.noise.qualify import QualifiedNoiseModel, save_noise_model
from orthocal_ros.records import history

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "bags" / "sample"
ROS = pytest.mark.ros


def cli(*args, timeout=120):
    """(exit status, stderr) of `python -m orthocal_ros.cli ARGS` in the source tree."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "orthocal_ros.cli", *map(str, args)], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stderr


def _fill(folder):
    """The inputs every command reads: a bag, a cut bag, a result, a noise model, a history
    database, a parameters file."""
    shutil.copytree(SAMPLE, folder / "bag", ignore=shutil.ignore_patterns("result.yaml"))
    shutil.copytree(folder / "bag", folder / "cut")
    data = folder / "cut" / "cut_0.mcap"         # the name recover rewrites: it keeps a copy
    (folder / "cut" / "sample_0.mcap").rename(data)
    meta = folder / "cut" / "metadata.yaml"
    meta.write_text(meta.read_text().replace("sample_0.mcap", "cut_0.mcap"))
    with open(data, "r+b") as f:
        f.truncate(data.stat().st_size // 2)
    shutil.copy(SAMPLE / "result.yaml", folder / "result.yaml")
    save_noise_model(folder / "nm.yaml",
                     QualifiedNoiseModel.from_camera_noise_model(configuration_1().camera_noise))
    history.record(folder / "orthocal.db", "cell_a", yaml.safe_load(
        (SAMPLE / "result.yaml").read_text()), folder / "result.yaml")
    shutil.copy(ROOT / "config" / "orthocal.yaml", folder / "params.yaml")


def _writable(folder):
    try:
        (folder / f".probe-{uuid.uuid4().hex}").touch()
    except OSError:
        return False
    return True


@pytest.fixture(scope="module")
def where(tmp_path_factory):
    """{tmp}: a writable folder with `afile` and `afolder` and the inputs; {ro}: a read-only
    folder with the same inputs (a tmpfs remounted read-only as root, where chmod stops no
    write; chmod 0o555 otherwise), or None when neither can be made."""
    tmp = tmp_path_factory.mktemp("paths")
    (tmp / "afile").write_text("not a bag, not a folder\n")
    (tmp / "afolder").mkdir()
    _fill(tmp)
    (tmp / "a?b#c").mkdir()
    shutil.copy(tmp / "orthocal.db", tmp / "a?b#c" / "orthocal.db")
    ro = tmp_path_factory.mktemp("ro")
    mounted = False
    if os.geteuid() == 0:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m",
                                  f"ro_{uuid.uuid4().hex[:8]}", str(ro)]).returncode == 0
        if mounted:
            _fill(ro)
            if subprocess.run(["mount", "-o", "remount,ro", str(ro)]).returncode:
                ro = None
    else:
        _fill(ro)
        for d in (ro, ro / "bag", ro / "cut"):
            d.chmod(0o555)
    if ro is not None and _writable(ro):
        ro = None
    try:
        yield {"tmp": str(tmp), "ro": None if ro is None else str(ro)}
    finally:
        if mounted and subprocess.run(["umount", str(ro)]).returncode:
            subprocess.run(["umount", "-l", str(ro)])
        elif ro is not None and not mounted:
            for d in (ro, ro / "bag", ro / "cut"):
                d.chmod(0o755)


# (command line, exit status, the path the line names; None: the command succeeds)
B, M = "bags/sample", "{tmp}/missing"
CASES = {
    "identify --bag missing": (["identify", "--bag", M], 1, M),
    "identify --bag a file": (["identify", "--bag", "{tmp}/afile"], 1, "{tmp}/afile"),
    "identify --bag a folder, no bag": (["identify", "--bag", "{tmp}/afolder"], 1,
                                        "{tmp}/afolder"),
    "identify --bag read-only": (["identify", "--bag", "{ro}/bag"], 0, None),
    "identify --out read-only": (["identify", "--bag", B, "--out", "{ro}/r.yaml"], 1, "{ro}"),
    "identify --out missing folder": (["identify", "--bag", B, "--out", M + "/r.yaml"], 1, M),
    "identify --out a folder": (["identify", "--bag", B, "--out", "{tmp}/afolder"], 1,
                                "{tmp}/afolder"),
    "identify --out under a file": (["identify", "--bag", B, "--out", "{tmp}/afile/r.yaml"], 1,
                                    "{tmp}/afile"),
    "identify --out a foreign file": (["identify", "--bag", B, "--out", "{tmp}/afile"], 1,
                                      "{tmp}/afile"),
    "identify --compare missing": (["identify", "--bag", B, "--compare", M], 1, M),
    "identify --compare a folder": (["identify", "--bag", B, "--compare", "{tmp}/afolder"], 1,
                                    "{tmp}/afolder"),
    "identify --compare not a result": (["identify", "--bag", B, "--compare", "{tmp}/afile"],
                                        1, "{tmp}/afile"),
    "identify --compare read-only": (["identify", "--bag", B, "--compare", "{ro}/result.yaml"],
                                     0, None),
    "validate --bag missing": (["validate", "--bag", M], 1, M),
    "validate --out read-only": (["validate", "--bag", B, "--out", "{ro}/v.yaml"], 1, "{ro}"),
    "validate --out a folder": (["validate", "--bag", B, "--out", "{tmp}/afolder"], 1,
                                "{tmp}/afolder"),
    "validate --out under a file": (["validate", "--bag", B, "--out", "{tmp}/afile/v.yaml"], 1,
                                    "{tmp}/afile"),
    "validate --compare a folder": (["validate", "--bag", B, "--compare", "{tmp}/afolder"], 1,
                                    "{tmp}/afolder"),
    "systematic --bag missing": (["systematic", "--bag", M, "--noise-model", "{tmp}/nm.yaml",
                                  "--out", "{tmp}/nm2.yaml"], 1, M),
    "systematic --noise-model missing": (["systematic", "--bag", B, "--noise-model", M], 1, M),
    "systematic --noise-model a folder": (["systematic", "--bag", B, "--noise-model",
                                           "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "systematic --noise-model read-only, --out": (
        ["systematic", "--bag", B, "--noise-model", "{ro}/nm.yaml", "--out", "{tmp}/nm3.yaml"],
        0, None),
    "systematic --noise-model read-only, in place": (
        ["systematic", "--bag", B, "--noise-model", "{ro}/nm.yaml"], 1, "{ro}"),
    "systematic --out read-only": (["systematic", "--bag", B, "--noise-model", "{tmp}/nm.yaml",
                                    "--out", "{ro}/nm.yaml"], 1, "{ro}"),
    "systematic --out missing folder": (["systematic", "--bag", B, "--noise-model",
                                         "{tmp}/nm.yaml", "--out", M + "/nm.yaml"], 1, M),
    "systematic --out under a file": (["systematic", "--bag", B, "--noise-model",
                                       "{tmp}/nm.yaml", "--out", "{tmp}/afile/nm.yaml"], 1,
                                      "{tmp}/afile"),
    "recover BAG missing": (["recover", M], 1, M),
    "recover BAG a file": (["recover", "{tmp}/afile"], 1, "{tmp}/afile"),
    "recover BAG read-only, in place": (["recover", "{ro}/cut"], 1, "{ro}/cut"),
    "recover BAG read-only, --out": (["recover", "{ro}/cut", "--out", "{tmp}/recovered"], 0,
                                     None),
    "recover --out read-only": (["recover", B, "--out", "{ro}/new"], 1, "{ro}/new"),
    "recover --out in a missing folder": (["recover", B, "--out", "{tmp}/made/new"], 0, None),
    "recover --out a folder": (["recover", B, "--out", "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "recover --out under a file": (["recover", B, "--out", "{tmp}/afile/new"], 1,
                                   "{tmp}/afile"),
    "history --db missing": (["history", "--db", M], 1, M),
    "history --db a folder": (["history", "--db", "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "history --db read-only": (["history", "--db", "{ro}/orthocal.db"], 0, None),
    "history --db named with ? and #": (["history", "--db", "{tmp}/a?b#c/orthocal.db"], 0,
                                        None),
    "history --out read-only": (["history", "--db", "{tmp}/orthocal.db", "--plot", "residual",
                                 "--out", "{ro}/h.png"], 1, "{ro}"),
    "history --out missing folder": (["history", "--db", "{tmp}/orthocal.db", "--plot", "rms",
                                      "--out", M + "/h.png"], 1, M),
    "history --out a folder": (["history", "--db", "{tmp}/orthocal.db", "--plot", "rms",
                                "--out", "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "study --out read-only": (["study", "--quick", "--out", "{ro}"], 1, "{ro}"),
    "study --out in a read-only folder": (["study", "--quick", "--out", "{ro}/s"], 1, "{ro}/s"),
    "study --out a file": (["study", "--quick", "--out", "{tmp}/afile"], 1, "{tmp}/afile"),
    "study --out under a file": (["study", "--quick", "--out", "{tmp}/afile/s"], 1,
                                 "{tmp}/afile"),
}
# the commands that start ROS (each fails before anything starts, except the replays)
ROS_CASES = {
    "demo --bag-dir read-only": (["demo", "--bag-dir", "{ro}/bags"], 1, "{ro}/bags"),
    "demo --output-dir a file": (["demo", "--output-dir", "{tmp}/afile"], 1, "{tmp}/afile"),
    "demo --output-dir under a file": (["demo", "--output-dir", "{tmp}/afile/r"], 1,
                                       "{tmp}/afile"),
    "demo --mechanism missing": (["demo", "--mechanism", M], 1, M),
    "demo --mechanism a folder": (["demo", "--mechanism", "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "bringup --params missing": (["bringup", "--params", M], 1, M),
    "bringup --params a folder": (["bringup", "--params", "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "bringup --params not parameters": (["bringup", "--params", "{tmp}/afile"], 1,
                                        "{tmp}/afile"),
    "bringup --mechanism missing": (["bringup", "--mechanism", M], 1, M),
    "bringup --ros-args --params-file missing": (["bringup", "--ros-args", "--params-file", M],
                                                 1, M),
    "run planner --ros-args --params-file missing": (
        ["run", "planner", "--ros-args", "--params-file", M], 1, M),
    "run planner --ros-args --params-file a folder": (
        ["run", "planner", "--ros-args", "--params-file", "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "run calibrator data_root missing": (
        ["run", "calibrator", "--ros-args", "-p", f"data_root:={M}"], 2, M),
    "run calibrator data_root a file": (
        ["run", "calibrator", "--ros-args", "-p", "data_root:={tmp}/afile"], 2, "{tmp}/afile"),
    "replay BAG missing": (["replay", M], 1, M),
    "replay BAG a file": (["replay", "{tmp}/afile"], 1, "{tmp}/afile"),
    "replay BAG a folder, no bag": (["replay", "{tmp}/afolder"], 1, "{tmp}/afolder"),
    "replay BAG read-only": (["replay", "--rate", "50", "{ro}/bag"], 0, None),
    "run bag_replay BAG missing": (["run", "bag_replay", M], 1, M),
}
PARAMS = ([pytest.param(k, *v, id=k) for k, v in CASES.items()]
          + [pytest.param(k, *v, id=k, marks=ROS) for k, v in ROS_CASES.items()])


def _runnable(where, args):
    return where["ro"] is not None or not any("{ro}" in a for a in args)


@pytest.fixture(scope="module")
def results(request, where):
    """case -> future (exit status, stderr) of every selected case, two at a time (the
    machine's cores): they touch distinct paths, and each is a separate process anyway."""
    table = {**CASES, **ROS_CASES}
    chosen = [item.callspec.params["case"] for item in request.session.items
              if getattr(item, "originalname", "") == "test_every_path_error_is_one_line"]
    with ThreadPoolExecutor(max_workers=2) as pool:
        yield {k: pool.submit(cli, *[a.format(**where) for a in table[k][0]])
               for k in chosen if _runnable(where, table[k][0])}


@pytest.mark.fault
@pytest.mark.parametrize("case, args, code, named", PARAMS)
def test_every_path_error_is_one_line(where, results, fault, case, args, code, named):
    if not _runnable(where, args):
        pytest.skip("no read-only folder here (root without mount, or chmod does not stop "
                    "this user's writes)")
    args = [a.format(**where) for a in args]
    status, err = results[case].result()
    lines = [x for x in err.splitlines() if x.strip()]
    command = args[1] if args[0] == "run" else args[0]
    prefix = {"bag_replay": "replay"}.get(command, command)
    fault(f"`orthocal {case}`",
          "a path argument: missing, read-only, a folder for a file, a file for a folder",
          f"exit {status}: {lines[-1] if lines else 'no message'}")
    assert "Traceback" not in err, err
    assert status == code, err
    if named is None:
        return
    assert len(lines) == 1, err
    assert lines[0].startswith(f"orthocal {prefix}: "), err
    assert named.format(**where) in lines[0], err


# ------------------------------------------------------------------ a bag with no CRC
def _without_crcs(folder):
    """bags/sample rewritten with no chunk, data or summary CRC (what the older writer wrote):
    the same messages, the same metadata.yaml."""
    shutil.copytree(SAMPLE, folder, ignore=shutil.ignore_patterns("*.mcap"))
    with BagReader(SAMPLE) as r:
        topics = {k: v for k, v in r.topics.items() if v.msgtype}
        messages = list(r.messages(decode=False))
    with open(folder / "sample_0.mcap", "wb") as f:
        w = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.NONE,
                   enable_crcs=False, enable_data_crcs=False)
        w.start(profile="ros2", library="an older writer")
        channels = register_topics(w, topics)
        for m in messages:
            w.add_message(channel_id=channels[m.topic], log_time=m.log_time_ns, data=m.data,
                          publish_time=m.log_time_ns)
        w.finish()
    return folder


def test_the_reader_says_which_crcs_a_bag_lacks(tmp_path):
    bag = _without_crcs(tmp_path / "old")
    with BagReader(bag) as r:
        assert r.unchecked and "sample_0.mcap (no chunk or summary CRC)" in r.unchecked
        assert "cannot be detected" in r.unchecked and not r.truncated and not r.warnings
    with BagReader(SAMPLE) as r:
        assert r.unchecked is None
    shutil.copytree(SAMPLE, tmp_path / "nosum")            # chunk CRCs, the summary's zeroed
    data = tmp_path / "nosum" / "sample_0.mcap"
    raw = bytearray(data.read_bytes())
    raw[-12:-8] = b"\0\0\0\0"                            # footer: ..., summary_crc, magic
    data.write_bytes(bytes(raw))
    with BagReader(tmp_path / "nosum") as r:
        assert r.unchecked and "(no summary CRC)" in r.unchecked and not r.truncated


@pytest.mark.fault
@pytest.mark.parametrize("args, code", [
    pytest.param(["identify", "--bag", "{bag}", "--compare", "bags/sample/result.yaml"], 0,
                 id="identify"),
    pytest.param(["validate", "--bag", "{bag}"], 1, id="validate"),   # not a validation run
    pytest.param(["systematic", "--bag", "{bag}", "--noise-model", "{nm}", "--out", "{nm}"], 0,
                 id="systematic"),
    pytest.param(["replay", "--rate", "50", "{bag}"], 0, id="replay", marks=ROS),
])
def test_a_bag_without_crcs_is_read_with_a_warning(tmp_path, fault, args, code):
    bag = _without_crcs(tmp_path / "old")
    nm = save_noise_model(tmp_path / "nm.yaml", QualifiedNoiseModel.from_camera_noise_model(
        configuration_1().camera_noise))
    status, err = cli(*[a.format(bag=bag, nm=nm) for a in args])
    said = [x for x in err.splitlines() if "cannot be detected" in x]
    fault(f"`orthocal {args[0]}` of a bag with no CRC", "chunks, data section and summary "
          "without CRC (an older writer)", f"exit {status}; {len(said)} warning line")
    assert "Traceback" not in err and status == code, err
    assert len(said) == 1 and str(bag) in said[0] and "no chunk or summary CRC" in said[0], err
    status, err = cli(*[a.format(bag=SAMPLE, nm=nm) for a in args])     # the CRCs hold: quiet
    assert status == code and "cannot be detected" not in err, err
