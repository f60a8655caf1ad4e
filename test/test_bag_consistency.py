"""Bags are self-consistent or refused: metadata.yaml and the data file must agree (file name,
topics and types, counts, time range, run name and id), and every command that reads a bag
folder refuses one that does not, naming the field and both values, unless
--trust-data-file (then it reads the data file, with a warning).

The two run bags are the suite's sample run re-recorded by the real BagRecorder (so each has
its own run id): run_a as recorded, run_b 2 s later under another run name. The replay
command (it starts a node) is swept in test_bag_consistency_ros.py.
"""
import shutil
from pathlib import Path

import numpy as np
import pytest
from ruamel.yaml import YAML

from msg_bridge.bag import BagReader, BagRecorder, check_consistency
from msg_bridge.bag.metadata import RUN_ID_KEY, RUN_KEY, STATE_KEY
from orthocal_ros import cli
from orthocal_ros.errors import BagError
from orthocal_ros.noise.configurations import configuration_1
from orthocal_ros.noise.qualify import QualifiedNoiseModel, save_noise_model
from orthocal_ros.records.offline import identify_bag
from orthocal_ros.records.results import load_result, parameters_array

SAMPLE = Path(__file__).resolve().parent.parent / "bags" / "sample"
SHIFT_NS = 2_000_000_000
JOINTS = "/orthocal/joint_states"


def rerecord(dest, run, shift_ns=0, kill=False):
    """The sample run's messages recorded again by BagRecorder as run `run` (times shifted);
    kill: left as a killed recorder leaves it (journal, metadata.yaml 'recording')."""
    with BagReader(SAMPLE) as r:
        topics = {k: v.msgtype for k, v in r.topics.items()}
        messages = list(r.messages(decode=False))
    rec = BagRecorder(dest, topics, custom_data={RUN_KEY: run}, metadata_interval=None)
    for m in messages:
        rec.write(m.topic, m.data, m.log_time_ns + shift_ns)
    if kill:
        rec.abort()
    else:
        rec.close()
    return dest


def make_runs(root):
    """(run_a, run_b, run_b's parameters identified from its own bag)."""
    a, b = rerecord(root / "run_a", "run_a"), rerecord(root / "run_b", "run_b", SHIFT_NS)
    return a, b, parameters_array(identify_bag(b))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return make_runs(tmp_path_factory.mktemp("runs"))


def metadata_of(bag):
    return YAML(typ="safe").load((bag / "metadata.yaml").read_text())


def write_metadata_of(bag, doc):
    y = YAML(typ="safe")
    y.default_flow_style = False
    with open(bag / "metadata.yaml", "w") as f:
        y.dump(doc, f)


def swapped(runs, tmp_path):
    """run_a's folder holding run_b's data file under run_a's file name."""
    bag = tmp_path / "run_a"
    shutil.copytree(runs[0], bag)
    shutil.copy(runs[1] / "run_b_0.mcap", bag / "run_a_0.mcap")
    return bag


def edit(field):
    """An edit of metadata.yaml's `field` and what the refusal then names (both values)."""
    def topic_entry(info, name=JOINTS):
        return next(e for e in info["topics_with_message_count"]
                    if e["topic_metadata"]["name"] == name)

    def apply(info):
        if field == "count":
            topic_entry(info)["message_count"] += 3
            n = topic_entry(info)["message_count"]
            return ["message counts", f"{JOINTS} {n} in metadata.yaml, {n - 3} in the data file"]
        if field == "total":
            info["message_count"] -= 1
            n = info["message_count"]
            return ["message_count", f"metadata.yaml says {n}, the data file holds {n + 1}"]
        if field == "topic":
            topic_entry(info)["topic_metadata"]["name"] = "/orthocal/joints"
            return ["topics", "/orthocal/joints", JOINTS]
        if field == "type":
            topic_entry(info)["topic_metadata"]["type"] = "sensor_msgs/msg/Imu"
            return ["topic types", "sensor_msgs/msg/Imu in metadata.yaml",
                    "sensor_msgs/msg/JointState in the data file"]
        if field == "start":
            info["starting_time"]["nanoseconds_since_epoch"] += 1
            t = info["starting_time"]["nanoseconds_since_epoch"]
            return ["time range", f"start {t} ns", f"starts at {t - 1} ns"]
        if field == "duration":
            info["duration"]["nanoseconds"] -= 5
            d = info["duration"]["nanoseconds"]
            return ["time range", f"duration {d} ns", f"duration {d + 5} ns"]
        if field == "file":
            info["relative_file_paths"] = ["run_c_0.mcap"]
            return ["data file", "lists run_c_0.mcap", "itself as run_a_0.mcap"]
        if field in ("run", "run_id"):
            key = RUN_KEY if field == "run" else RUN_ID_KEY
            old = info["custom_data"][key]
            info["custom_data"][key] = "someone_else"
            return [key, "metadata.yaml says someone_else", f"records {old}"]
        raise AssertionError(field)
    return apply


FIELDS = ["count", "total", "topic", "type", "start", "duration", "file", "run", "run_id"]


def edited(runs, tmp_path, field):
    bag = tmp_path / "run_a"
    shutil.copytree(runs[0], bag)
    doc = metadata_of(bag)
    expected = edit(field)(doc["rosbag2_bagfile_information"])
    if field == "file":
        (bag / "run_a_0.mcap").rename(bag / "run_c_0.mcap")
    write_metadata_of(bag, doc)
    return bag, expected


def command(name, bag, tmp_path, *extra):
    """argv of the reader command `name` on `bag` (every one of them that reads a bag)."""
    if name == "systematic":
        nm = save_noise_model(tmp_path / "nm.yaml", QualifiedNoiseModel.from_camera_noise_model(
            configuration_1().camera_noise))
        return ["systematic", "--bag", str(bag), "--noise-model", str(nm), "--out",
                str(tmp_path / "out_nm.yaml"), *extra]
    if name == "recover":
        return ["recover", str(bag), *extra]
    return [name, "--bag", str(bag), "--out", str(tmp_path / "out.yaml"), *extra]


COMMANDS = ["identify", "validate", "systematic", "recover"]


def files_of(bag):
    return {p.name: p.read_bytes() for p in sorted(bag.iterdir())}


def test_run_bags_agree_with_their_data_files(runs):
    a, b, _ = runs
    for bag in (a, b):
        c = check_consistency(bag)
        assert c.mismatches == () and c.notes == ()
        ids = metadata_of(bag)["rosbag2_bagfile_information"]["custom_data"]
        assert c.data_custom_data[RUN_ID_KEY] == ids[RUN_ID_KEY] and len(ids[RUN_ID_KEY]) == 32
    assert (metadata_of(a)["rosbag2_bagfile_information"]["custom_data"][RUN_ID_KEY]
            != metadata_of(b)["rosbag2_bagfile_information"]["custom_data"][RUN_ID_KEY])


def test_older_bag_without_a_run_id_loads_with_a_note(capsys):
    c = check_consistency(SAMPLE)
    assert c.mismatches == () and len(c.notes) == 1 and RUN_ID_KEY in c.notes[0]
    assert cli.main(["identify", "--bag", str(SAMPLE)]) == 0
    assert f"note: no {RUN_ID_KEY}" in capsys.readouterr().err


@pytest.mark.fault
@pytest.mark.parametrize("name", COMMANDS)
def test_swapped_data_file_is_refused_by_every_reader(runs, tmp_path, capsys, name, fault):
    bag = swapped(runs, tmp_path)
    before = files_of(bag)
    rc = cli.main(command(name, bag, tmp_path))
    err = capsys.readouterr().err.strip().splitlines()
    fault(f"`orthocal {name}` of a bag whose data file is another run's", "run_b's .mcap "
          "copied over run_a's", f"exit {rc}: refused, naming file, time range, run, run id",
          wrong_as_good=rc == 0)
    assert rc == 1 and len(err) == 1
    assert "refused: metadata.yaml and the data file disagree" in err[0]
    for phrase in ("data file: metadata.yaml lists run_a_0.mcap, the file records itself as "
                   "run_b_0.mcap", "time range", f"{RUN_KEY}: metadata.yaml says run_a, "
                   "run_a_0.mcap records run_b", f"{RUN_ID_KEY}: metadata.yaml says",
                   "--trust-data-file"):
        assert phrase in err[0]
    assert files_of(bag) == before and not (tmp_path / "out.yaml").exists()


@pytest.mark.fault
@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("name", COMMANDS)
def test_edited_metadata_is_named_and_refused(runs, tmp_path, capsys, name, field, fault):
    bag, expected = edited(runs, tmp_path, field)
    rc = cli.main(command(name, bag, tmp_path))
    err = capsys.readouterr().err.strip().splitlines()
    fault(f"`orthocal {name}` of a bag whose metadata.yaml's {field} was edited",
          "one field of metadata.yaml changed", f"exit {rc}, naming {expected[0]}",
          wrong_as_good=rc == 0)
    assert rc == 1 and len(err) == 1 and "refused" in err[0], err
    for phrase in expected:
        assert phrase in err[0], (phrase, err[0])
    assert "another bag's?" in err[0] and not (tmp_path / "out.yaml").exists()


def test_library_readers_refuse_too(runs, tmp_path):
    bag = swapped(runs, tmp_path)
    with pytest.raises(BagError, match="refused: metadata.yaml and the data file disagree"):
        BagReader(bag)
    c = check_consistency(bag)                       # says, does not refuse
    assert {m.split(":")[0] for m in c.mismatches} == {"data file", "time range", RUN_KEY,
                                                       RUN_ID_KEY}


def test_trusted_identify_reads_the_data_file_with_a_warning(runs, tmp_path, capsys):
    bag = swapped(runs, tmp_path)
    assert cli.main(command("identify", bag, tmp_path, "--trust-data-file")) == 0
    err = capsys.readouterr().err
    assert "warning: metadata.yaml and the data file disagree" in err and "--trust-data-file" in err
    res = load_result(tmp_path / "out.yaml")
    assert np.max(np.abs(parameters_array(res) - runs[2])) == 0     # run_b's data, as is
    assert any("disagree" in w for w in res["warnings"])
    assert "damaged" not in res["run"]["reason"]


@pytest.mark.parametrize("name", ["validate", "systematic"])
def test_trusted_readers_get_past_the_check_with_a_warning(runs, tmp_path, capsys, name):
    bag = swapped(runs, tmp_path)
    rc = cli.main(command(name, bag, tmp_path, "--trust-data-file"))
    err = capsys.readouterr().err
    assert "warning: metadata.yaml and the data file disagree" in err and "refused" not in err
    if name == "validate":                    # a calibration run: what validate then says
        assert rc == 1 and "not a validation run's bag" in err
    else:
        assert rc == 0 and "disagree" in YAML(typ="safe").load(
            (tmp_path / "out_nm.yaml").read_text())["orthocal_noise_model"]["systematic"][
            "estimate"]["warnings"][0]


@pytest.mark.fault
def test_trusted_recover_writes_a_consistent_bag_from_the_data_file(runs, tmp_path, capsys,
                                                                     fault):
    bag = swapped(runs, tmp_path)
    old = (bag / "metadata.yaml").read_text()
    assert cli.main(["recover", str(bag), "--trust-data-file"]) == 0
    err = capsys.readouterr().err
    c = check_consistency(bag)
    custom = metadata_of(bag)["rosbag2_bagfile_information"]["custom_data"]
    fault("`orthocal recover --trust-data-file` of a swapped bag", "run_b's .mcap in run_a",
          f"metadata rewritten from the data file: {len(c.mismatches)} mismatches left")
    assert "warning: metadata.yaml and the data file disagree" in err
    assert c.mismatches == () and custom[RUN_KEY] == "run_b" and custom[STATE_KEY] == "complete"
    assert custom[RUN_ID_KEY] == check_consistency(runs[1]).data_custom_data[RUN_ID_KEY]
    assert (bag / "metadata.yaml.orig").read_text() == old
    assert (bag / "run_a_0.mcap.orig").read_bytes() == (runs[1] / "run_b_0.mcap").read_bytes()
    assert np.max(np.abs(parameters_array(identify_bag(bag)) - runs[2])) == 0
    assert cli.main(["recover", str(bag)]) == 0                  # now nothing to do
    assert "nothing to recover" in capsys.readouterr().out


def test_killed_recording_checks_file_and_run_not_the_lagging_counts(tmp_path):
    a = rerecord(tmp_path / "k_a", "k_a", kill=True)
    b = rerecord(tmp_path / "k_b", "k_b", SHIFT_NS, kill=True)
    c = check_consistency(a)
    assert c.mismatches == () and "bag_state recording" in c.notes[0]
    shutil.copy(b / "k_b_0.mcap", a / "k_a_0.mcap")             # a killed run's journal swapped
    fields = {m.split(":")[0] for m in check_consistency(a).mismatches}
    assert fields == {"data file", RUN_KEY, RUN_ID_KEY}
    with pytest.raises(BagError, match="refused"):
        BagReader(a)
