"""Issue 22: `identify --bag` / `validate --bag` results carry the live result's `refused`
counts, read from the bag's final calibration_status (a refused message is not recorded, so
the status is its only trace), and `--compare` includes them."""
import copy

import pytest
import yaml

from cell_bags import SAMPLE
from msg_bridge.bag import BagReader
from msg_bridge.bag.typesys import typestore
from msg_bridge.bag.writer import write_bag
from orthocal_ros.records import offline
from orthocal_ros.records.results import refused_mismatch, refused_of_status

REFUSED = {"board_pose": {"frame": 3, "position_nonfinite": 1},
           "joint_states": {"stamp_backwards": 2}}
STATUS = "diagnostic_msgs/msg/DiagnosticStatus"


def with_refusals(dest, counts, src=SAMPLE):
    """`src` with `counts` as refused.<topic>.<reason> values on its run statuses (what a
    calibrator that refused messages publishes); the bag folder `dest`."""
    ts = typestore()
    KV = ts.types["diagnostic_msgs/msg/KeyValue"]
    extra = [KV(key=f"refused.{t}.{r}", value=str(n)) for t, rs in counts.items()
             for r, n in rs.items()]
    with BagReader(src) as r:
        topics, custom, messages = dict(r.topics), r.custom_data, []
        for m in r.messages(decode=False):
            data = m.data
            if r.topics[m.topic].msgtype == STATUS and m.topic.endswith("calibration_status"):
                msg = ts.deserialize_cdr(data, STATUS)
                if any(kv.key == "setting.configuration" for kv in msg.values):
                    msg.values = list(msg.values) + extra
                    data = bytes(ts.serialize_cdr(msg, STATUS))
            messages.append((m.topic, m.log_time_ns, data))
    dest.mkdir(parents=True)
    write_bag(dest, topics, messages, custom)
    return dest


@pytest.fixture(scope="module")
def refused_bag(tmp_path_factory):
    return with_refusals(tmp_path_factory.mktemp("refused") / "run", REFUSED)


def test_refused_of_status_reads_every_count_and_nothing_else():
    values = {"refused.board_pose.frame": "3", "refused.joint_states.stamp_zero": "1",
              "messages_lost.board_pose": "4", "refused": "x", "state": "done"}
    assert refused_of_status(values) == {"board_pose": {"frame": 3},
                                         "joint_states": {"stamp_zero": 1}}
    assert refused_of_status({}) == {}


@pytest.mark.parametrize("src", ["sample", "refused"])
def test_the_offline_result_carries_the_final_status_counts(refused_bag, src):
    bag = SAMPLE if src == "sample" else refused_bag
    res = offline.identify_bag(bag)
    assert res["refused"] == ({} if src == "sample" else REFUSED)


def _live(tmp_path, refused):
    doc = yaml.safe_load((SAMPLE / "result.yaml").read_text())
    if refused is not None:
        doc["refused"] = copy.deepcopy(refused)
    path = tmp_path / "live.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


CASES = {                              # live file's refused -> (exit status, said)
    "equal": (REFUSED, 0, None),
    "a count differs": ({**REFUSED, "joint_states": {"stamp_backwards": 5}}, 3,
                        "refused counts differ"),
    "a reason missing": ({"board_pose": {"frame": 3}, "joint_states": {"stamp_backwards": 2}},
                         3, "refused counts differ"),
    "none live": ({}, 3, "refused counts differ"),
    "a file from before the counts": (None, 0, None),
}


@pytest.mark.parametrize("case", CASES)
def test_identify_compare_includes_the_refused_counts(refused_bag, tmp_path, capsys, case):
    refused, status, said = CASES[case]
    rc = offline.main(["--bag", str(refused_bag), "--compare", str(_live(tmp_path, refused))])
    out = capsys.readouterr().out
    assert rc == status, out
    assert "max |offline - live| = 0" in out
    assert (said in out) if said else ("refused counts" not in out), out


def test_refused_mismatch_names_both():
    text = refused_mismatch({"refused": {"a": {"b": 1}}}, {"refused": {}})
    assert text == "refused counts differ: offline {'a': {'b': 1}}, live {}"
    assert refused_mismatch({"refused": {}}, {"refused": None}) == ""
    assert refused_mismatch({"refused": {}}, {}) == ""

