"""msg_bridge.bag: rosbag2 MCAP bags that Jazzy's `ros2 bag info/play` accept, crash safety.

Writes with BagRecorder, reads back with our BagReader, rosbags' Reader and mcap +
mcap_ros2's decoder; checks metadata.yaml against what rosbag2 Jazzy's YAML decoder requires;
cuts files and kills a recording process with SIGKILL.
"""
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader as RosbagsReader
from ruamel.yaml import YAML

from msg_bridge import cdr, diagnostics, joints, messages, poses
from msg_bridge.bag import (STATE_KEY, BagReader, BagRecorder, bag_info, read_bag, recover_bag,
                            type_hash, typestore)
from msg_bridge.qos import make_qos, transient_local_qos
from orthocal_ros.errors import BagError

NS = "/orthocal/"
NAMES = ("x_axis", "y_axis", "z_axis")     # the Orthoglide's joints
STREAM = make_qos(depth=200)
LATCHED = transient_local_qos(1)
# DESIGN.md's interface table, as (type, offered QoS)
TOPICS = {
    NS + "joint_states": ("sensor_msgs/msg/JointState", STREAM),
    NS + "board_pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", STREAM),
    NS + "target": ("geometry_msgs/msg/PointStamped", make_qos()),
    NS + "sim/true_pose": ("geometry_msgs/msg/PoseStamped", STREAM),
    NS + "planned_poses": ("geometry_msgs/msg/PoseArray", LATCHED),
    NS + "calibration_status": ("diagnostic_msgs/msg/DiagnosticStatus", LATCHED),
    NS + "calibration": ("diagnostic_msgs/msg/DiagnosticStatus", LATCHED),
}
T0 = 1_718_000_000_000_000_000


def sample_messages(n_joint=200, seed=7):
    """(topic, log_time_ns, rclpy message) of a small calibration run, time ordered."""
    rng = np.random.default_rng(seed)
    out = [(NS + "planned_poses", T0, poses.pose_array_to_msg(rng.uniform(-.1, .1, (5, 3)), T0))]
    for i in range(n_joint):                                   # 1 kHz encoder
        t = T0 + 1_000_000 * (i + 1)
        out.append((NS + "joint_states", t,
                    joints.joint_state_to_msg(t, rng.normal(0, .05, 3), NAMES)))
        if i % 33 == 0:                                        # 30 Hz camera
            cov = np.diag(rng.uniform(1e-9, 1e-8, 6))
            out.append((NS + "board_pose", t + 1,
                        poses.pose_with_covariance_to_msg(t, rng.normal(0, .1, 3), covariance=cov)))
            out.append((NS + "sim/true_pose", t + 2,
                        poses.pose_stamped_to_msg(t, rng.normal(0, .1, 3))))
        if i % 50 == 0:
            out.append((NS + "target", t + 3, poses.point_stamped_to_msg(t, rng.normal(0, .1, 3))))
            out.append((NS + "calibration_status", t + 4, diagnostics.diagnostic_status_to_msg(
                0, "calibrator", "collecting", {"samples": i, "planned": n_joint})))
    out.append((NS + "calibration", T0 + 10**9, diagnostics.diagnostic_status_to_msg(
        0, "calibration", "done", {"x_axis.L": 0.31025, "rms": 1.5e-5})))
    return out


def record(path, messages, **kw):
    with BagRecorder(path, TOPICS, **kw) as rec:
        for topic, t, msg in messages:
            rec.write(topic, cdr.to_cdr(msg), t)
    return path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    msgs = sample_messages()
    path = record(tmp_path_factory.mktemp("bags") / "run_a", msgs,
                  custom_data={"orthocal.seed": "7"})
    return path, msgs


def counts_of(msgs):
    out = {t: 0 for t in TOPICS}
    for topic, _, _ in msgs:
        out[topic] += 1
    return out


# ------------------------------------------------------------------------- round trip
def test_round_trip_our_reader(recorded):
    path, msgs = recorded
    with BagReader(path, strict=True) as r:
        assert not r.truncated and r.problem is None
        assert {k: v.count for k, v in r.topics.items()} == counts_of(msgs)
        assert r.message_count == len(msgs)
        assert (r.start_ns, r.end_ns) == (msgs[0][1], max(t for _, t, _ in msgs))
        got = list(r.messages())
    assert [m.log_time_ns for m in got] == sorted(m.log_time_ns for m in got)
    assert len(got) == len(msgs)
    for m, (topic, t, msg) in zip(got, msgs):
        assert (m.topic, m.log_time_ns, m.msgtype) == (topic, t, TOPICS[topic][0])
        assert messages.to_plain(m.msg) == messages.to_plain(msg)          # decoded, not bytes
    js = [m for m in read_bag(path, topics=["orthocal/joint_states"])]
    assert len(js) == counts_of(msgs)[NS + "joint_states"]
    s = joints.joint_state_from_msg(js[0].msg, NAMES)       # the bridge reads bag messages too
    np.testing.assert_array_equal(s.positions,
                                  joints.joint_state_from_msg(msgs[1][2], NAMES).positions)


def test_round_trip_rosbags_reader(recorded):
    path, msgs = recorded
    store = typestore()
    with RosbagsReader(path) as r:
        assert r.ros_distro == "jazzy"
        assert {x.topic: x.msgcount for x in r.connections} == counts_of(msgs)
        assert {x.topic: x.digest for x in r.connections} == {
            t: type_hash(ty) for t, (ty, _) in TOPICS.items()}
        got = [(conn.topic, t, store.deserialize_cdr(data, conn.msgtype))
               for conn, t, data in r.messages()]
    assert sorted((t, topic) for topic, t, _ in got) == sorted((t, topic) for topic, t, _ in msgs)
    by_key = {(topic, t): msg for topic, t, msg in got}
    for topic, t, msg in msgs:
        assert messages.to_plain(by_key[topic, t]) == messages.to_plain(msg)


def test_round_trip_mcap_ros2_decoder(recorded):
    path, msgs = recorded
    with open(path / "run_a_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = [(ch.topic, m.log_time, dec) for _, ch, m, dec in
               reader.iter_decoded_messages(log_time_order=True)]
    assert len(got) == len(msgs)
    for (topic, t, dec), (topic0, t0, msg) in zip(got, msgs):
        assert (topic, t) == (topic0, t0)
        assert messages.to_plain(dec) == messages.to_plain(msg)


# ------------------------------------------------------------------ metadata / layout
RMW_HISTORY = {"system_default", "keep_last", "keep_all", "unknown"}
RMW_RELIABILITY = {"system_default", "reliable", "best_effort", "unknown", "best_available"}
RMW_DURABILITY = {"system_default", "transient_local", "volatile", "unknown", "best_available"}
RMW_LIVELINESS = {"system_default", "automatic", "manual_by_topic", "unknown", "best_available"}


def check_jazzy_metadata(info, name, counts):
    """The keys and value types rosbag2 Jazzy's YAML decoder (yaml.hpp, v9) reads."""
    assert set(info) >= {"version", "storage_identifier", "duration", "starting_time",
                         "message_count", "topics_with_message_count", "compression_format",
                         "compression_mode", "relative_file_paths", "files", "custom_data",
                         "ros_distro"}
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == [f"{name}_0.mcap"]
    assert isinstance(info["duration"]["nanoseconds"], int)
    assert isinstance(info["starting_time"]["nanoseconds_since_epoch"], int)
    assert info["message_count"] == sum(counts.values())
    (f,) = info["files"]
    assert f["path"] == f"{name}_0.mcap" and f["message_count"] == info["message_count"]
    seen = {}
    for entry in info["topics_with_message_count"]:
        tm = entry["topic_metadata"]
        seen[tm["name"]] = entry["message_count"]
        assert tm["type"] == TOPICS[tm["name"]][0] and tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"] == type_hash(tm["type"])
        assert tm["type_description_hash"].startswith("RIHS01_")
        profiles = tm["offered_qos_profiles"]
        assert isinstance(profiles, list) and len(profiles) == 1       # v9: a YAML list
        (p,) = profiles
        assert p["history"] in RMW_HISTORY and p["reliability"] in RMW_RELIABILITY
        assert p["durability"] in RMW_DURABILITY and p["liveliness"] in RMW_LIVELINESS
        assert isinstance(p["depth"], int)
        assert isinstance(p["avoid_ros_namespace_conventions"], bool)
        for k in ("deadline", "lifespan", "liveliness_lease_duration"):
            assert set(p[k]) == {"sec", "nsec"}
        latched = TOPICS[tm["name"]][1].durability.name.lower()
        assert p["durability"] == latched
    assert seen == counts


def test_metadata_yaml_is_jazzy_v9(recorded):
    path, msgs = recorded
    text = (path / "metadata.yaml").read_text()
    doc = YAML(typ="safe").load(text)
    info = doc["rosbag2_bagfile_information"]
    check_jazzy_metadata(info, "run_a", counts_of(msgs))
    run_id = info["custom_data"].pop("orthocal.run_id")     # the recorder's, one per bag
    assert info["custom_data"] == {"orthocal.seed": "7", STATE_KEY: "complete"}
    assert len(run_id) == 32 and int(run_id, 16) >= 0
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == 10**9
    latched = {e["topic_metadata"]["name"] for e in info["topics_with_message_count"]
               if e["topic_metadata"]["offered_qos_profiles"][0]["durability"]
               == "transient_local"}
    assert latched == {NS + "planned_poses", NS + "calibration_status", NS + "calibration"}
    assert "RIHS01_" in text and "\n      RIHS01" not in text       # one line per hash
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "run_a_0.mcap"]


def test_mcap_layout_for_ros2_bag_play(recorded):
    """One schema per type, one cdr channel per topic, chunk + message indexes, stats."""
    path, msgs = recorded
    with open(path / "run_a_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        metas = list(reader.iter_metadata())
    assert {s.name for s in summary.schemas.values()} == {t for t, _ in TOPICS.values()}
    assert all(s.encoding == "ros2msg" and s.data for s in summary.schemas.values())
    chans = {ch.topic: ch for ch in summary.channels.values()}
    assert set(chans) == set(TOPICS)
    for topic, ch in chans.items():
        assert ch.message_encoding == "cdr"
        assert summary.schemas[ch.schema_id].name == TOPICS[topic][0]
        assert ch.metadata["topic_type_hash"] == type_hash(TOPICS[topic][0])
        assert "durability:" in ch.metadata["offered_qos_profiles"]
    assert summary.statistics.message_count == len(msgs)
    assert summary.chunk_indexes and all(ci.message_index_offsets for ci in summary.chunk_indexes)
    (meta,) = [m for m in metas if m.name == "rosbag2"]
    embedded = YAML(typ="safe").load(meta.metadata["serialized_metadata"])
    assert embedded["ros_distro"] == "jazzy" and embedded["version"] == 9


def test_metadata_record_is_what_jazzys_mcap_plugin_writes(tmp_path):
    """rosbag2 Jazzy's MCAPStorage::update_metadata writes one metadata record named rosbag2
    with the single key serialized_metadata (the BagMetadata YAML, ros_distro inside); the
    separate ROS_DISTRO key is Humble's and Iron's, which Jazzy reads only when present. Our
    own record (orthocal.bag: the file's name and run, first) is one Jazzy's plugin skips."""
    record(tmp_path / "run", sample_messages(20))
    with open(tmp_path / "run" / "run_0.mcap", "rb") as f:
        own, *metas = list(make_reader(f).iter_metadata())
    assert [m.name for m in metas] == ["rosbag2"]
    assert own.name == "orthocal.bag" and own.metadata["file"] == "run_0.mcap"
    assert set(metas[0].metadata) == {"serialized_metadata"}
    embedded = YAML(typ="safe").load(metas[0].metadata["serialized_metadata"])
    assert own.metadata["orthocal.run_id"] == embedded["custom_data"]["orthocal.run_id"]
    on_disk = YAML(typ="safe").load((tmp_path / "run" / "metadata.yaml").read_text())
    assert embedded == on_disk["rosbag2_bagfile_information"]
    # Jazzy's read_metadata: ros_distro from serialized_metadata, overridden by ROS_DISTRO if any
    assert metas[0].metadata.get("ROS_DISTRO", embedded["ros_distro"]) == "jazzy"


def test_out_of_order_arrivals_read_in_time_order(tmp_path):
    msgs = sample_messages(60)
    order = np.random.default_rng(3).permutation(len(msgs))   # threads deliver out of order
    record(tmp_path / "shuffled", [msgs[i] for i in order])
    for times in ([m.log_time_ns for m in read_bag(tmp_path / "shuffled", decode=False)],
                  [t for _, t, _ in RosbagsReader(tmp_path / "shuffled").__enter__().messages()]):
        assert times == sorted(t for _, t, _ in msgs)


def test_bag_info(recorded):
    path, msgs = recorded
    info = bag_info(path)
    assert info["message_count"] == len(msgs) and not info["truncated"]
    assert info["state"] == "complete"
    assert info["topics"][NS + "calibration"]["qos"][0]["durability"] == "transient_local"


# ----------------------------------------------------------------- truncation / errors
@pytest.fixture(scope="module")
def recorded_big(tmp_path_factory):
    """A bag of several 1 MiB chunks: small messages between 120 kB pose sets."""
    msgs = [(topic, t, cdr.to_cdr(msg)) for topic, t, msg in sample_messages(300)]
    big = cdr.to_cdr(poses.pose_array_to_msg(
        np.random.default_rng(5).uniform(-.1, .1, (2500, 3)), T0))
    msgs += [(NS + "planned_poses", T0 + 1_000_003 * k, big) for k in range(1, 31)]
    msgs.sort(key=lambda m: m[1])
    path = tmp_path_factory.mktemp("bags") / "run_a"
    with BagRecorder(path, TOPICS) as rec:
        for topic, t, data in msgs:
            rec.write(topic, data, t)
    return path, msgs


@pytest.mark.parametrize("fraction", [0.02, 0.3, 0.75, 0.999])
def test_cut_bag_reads_prefix_strict_raises_and_recovers(tmp_path, recorded_big, fraction):
    src, msgs = recorded_big
    path = tmp_path / "run_a"
    shutil.copytree(src, path)
    data = path / "run_a_0.mcap"
    size = data.stat().st_size
    with open(data, "r+b") as f:
        f.truncate(int(size * fraction))
    with pytest.raises(BagError, match="truncated"):
        BagReader(path, strict=True)
    with BagReader(path) as r:
        assert r.truncated and "run_a_0.mcap" in r.problem
        partial = list(r.messages(decode=False))
    if fraction < 0.9:                                   # cut inside the chunks
        assert len(partial) < len(msgs)
    times = [m.log_time_ns for m in partial]
    assert times == sorted(times)
    whole = {(topic, t): data for topic, t, data in msgs}
    for m in partial:                                   # what survived is intact
        assert m.data == whole[m.topic, m.log_time_ns]   # (bytes we wrote ourselves)
    out = recover_bag(path)
    assert out == path and (path / "run_a_0.mcap.truncated").exists()
    with RosbagsReader(path) as rr:                     # now a complete, indexed bag
        assert rr.message_count == len(partial)
    with BagReader(path, strict=True) as r:
        assert [m.log_time_ns for m in r.messages(decode=False)] == times
        assert r.metadata["custom_data"][STATE_KEY] == "recovered"
        assert set(r.topics) == set(TOPICS)             # topics without messages kept too


def test_journal_cut_mid_record(tmp_path):
    """A recorder killed during a write leaves a partial last record: it is dropped."""
    msgs = sample_messages(30)
    rec = BagRecorder(tmp_path / "j", TOPICS)
    for topic, t, msg in msgs:
        rec.write(topic, cdr.to_cdr(msg), t)
    data = tmp_path / "j" / "j_0.mcap"
    full = data.stat().st_size
    for cut in (1, 7, 30):
        with open(data, "r+b") as f:
            f.truncate(full - cut)
        with BagReader(tmp_path / "j") as r:
            assert r.truncated and r.message_count == len(msgs) - 1
            assert "not a whole record" in r.problem
        full -= cut


def test_bad_bags_raise_bag_error(tmp_path, recorded):
    with pytest.raises(BagError, match="no bag"):
        BagReader(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="not a bag"):
        BagReader(tmp_path / "empty")
    (tmp_path / "zero").mkdir()
    (tmp_path / "zero" / "zero_0.mcap").write_bytes(b"")
    with pytest.raises(BagError, match="empty"):
        BagReader(tmp_path / "zero")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk_0.mcap").write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(BagError, match="not an MCAP"):
        BagReader(tmp_path / "junk")
    src, _ = recorded
    shutil.copytree(src, tmp_path / "nodata")
    (tmp_path / "nodata" / "run_a_0.mcap").unlink()
    with pytest.raises(BagError, match="lacks its data file"):
        BagReader(tmp_path / "nodata")
    shutil.copytree(src, tmp_path / "sqlite")
    meta = tmp_path / "sqlite" / "metadata.yaml"
    meta.write_text(meta.read_text().replace("storage_identifier: mcap",
                                             "storage_identifier: sqlite3"))
    with pytest.raises(BagError, match="sqlite3"):
        BagReader(tmp_path / "sqlite")
    (tmp_path / "badyaml").mkdir()
    (tmp_path / "badyaml" / "metadata.yaml").write_text("{{{ not yaml")
    with pytest.raises(BagError, match="not rosbag2 metadata"):
        BagReader(tmp_path / "badyaml")
    with pytest.raises(BagError, match="no topic"):
        list(read_bag(src, topics=["/nope"]))


def test_bag_without_metadata_is_read_from_the_mcap(tmp_path, recorded):
    src, msgs = recorded
    shutil.copytree(src, tmp_path / "nometa")
    (tmp_path / "nometa" / "metadata.yaml").unlink()
    assert len(list(read_bag(tmp_path / "nometa"))) == len(msgs)
    assert len(list(read_bag(tmp_path / "nometa" / "run_a_0.mcap"))) == len(msgs)
    recover_bag(tmp_path / "nometa")                      # rebuilds metadata.yaml
    doc = YAML(typ="safe").load((tmp_path / "nometa" / "metadata.yaml").read_text())
    check_jazzy_metadata(doc["rosbag2_bagfile_information"], "nometa", counts_of(msgs))


def test_recorder_refuses_misuse(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(BagError, match="not an empty folder"):
        BagRecorder(tmp_path / "full", TOPICS)
    with pytest.raises(BagError, match="Jazzy typestore"):
        BagRecorder(tmp_path / "a", {"/t": ("sensor_msgs/msg/Nope", None)})
    with pytest.raises(BagError, match="absolute"):
        BagRecorder(tmp_path / "b", {"t": ("sensor_msgs/msg/JointState", None)})
    rec = BagRecorder(tmp_path / "c", TOPICS)
    with pytest.raises(BagError, match="not declared"):
        rec.write("/other", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagError, match="raw CDR bytes"):
        rec.write(NS + "joint_states", joints.joint_state_to_msg(1, [0, 0, 0], NAMES), 1)
    rec.add_topic("/late", "std_msgs/msg/String")
    rec.close()
    assert "/late" in BagReader(tmp_path / "c").topics
    with pytest.raises(BagError, match="closed"):
        rec.write(NS + "joint_states", b"", 1)


def test_metadata_exists_while_recording(tmp_path):
    rec = BagRecorder(tmp_path / "live", TOPICS, metadata_interval=0.0)
    msgs = sample_messages(4)
    for topic, t, msg in msgs:
        rec.write(topic, cdr.to_cdr(msg), t)
    info = YAML(typ="safe").load((tmp_path / "live" / "metadata.yaml").read_text())
    info = info["rosbag2_bagfile_information"]
    check_jazzy_metadata(info, "live", counts_of(msgs))     # `ros2 bag info` works mid-run
    assert info["custom_data"][STATE_KEY] == "recording"
    with BagReader(tmp_path / "live") as r:                 # readable before close()
        assert r.truncated and r.message_count == len(msgs)
    rec.close()


def test_thread_safe_writes(tmp_path):
    """Four executor-like threads writing at once: nothing lost, nothing interleaved."""
    n, threads = 600, 4
    rec = BagRecorder(tmp_path / "mt", TOPICS)
    payloads = [[cdr.to_cdr(joints.joint_state_to_msg(k * 10**6 + i, [k, i, 0], NAMES))
                 for i in range(n)]
                for k in range(threads)]
    barrier = threading.Barrier(threads)

    def work(k):
        barrier.wait()
        for i, data in enumerate(payloads[k]):
            rec.write(NS + "joint_states", data, T0 + i * threads + k)

    ts = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert rec.counts[NS + "joint_states"] == n * threads
    rec.close()
    got = list(read_bag(tmp_path / "mt", strict=True))
    assert len(got) == n * threads
    for m in got:
        i, k = divmod(m.log_time_ns - T0, threads)
        assert list(m.msg.position) == [k, i, 0]


KILL_SCRIPT = textwrap.dedent("""
    import sys, time
    from msg_bridge import cdr, joints
    from msg_bridge.bag import BagRecorder
    from msg_bridge.qos import transient_local_qos
    T0, NAMES = {t0}, ("x_axis", "y_axis", "z_axis")
    rec = BagRecorder(sys.argv[1], {{
        "/orthocal/joint_states": ("sensor_msgs/msg/JointState", None),
        "/orthocal/calibration": ("diagnostic_msgs/msg/DiagnosticStatus", transient_local_qos())}},
        metadata_interval=0.05)
    for i in range(10**7):
        data = cdr.to_cdr(joints.joint_state_to_msg(T0 + i, [i, 0, 0], NAMES))
        rec.write("/orthocal/joint_states", data, T0 + i)
        if i % 100 == 0:
            print(i + 1, flush=True)          # this many are written and flushed
        time.sleep(0.0002)
""")


def test_sigkill_midway_leaves_a_readable_bag(tmp_path):
    script = tmp_path / "recorder.py"
    script.write_text(KILL_SCRIPT.format(t0=T0))
    bag = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, str(script), str(bag)], stdout=subprocess.PIPE,
                            text=True)
    written = 0
    deadline = time.monotonic() + 20
    try:
        while written < 501 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            written = int(line)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL and written >= 501
    assert (bag / "metadata.yaml").exists()
    with BagReader(bag) as r:
        assert r.truncated
        got = list(r.messages())
    assert len(got) >= written                              # everything flushed survives
    assert [m.msg.position[0] for m in got] == list(range(len(got)))   # a clean prefix
    recover_bag(bag)
    with RosbagsReader(bag) as rr:
        assert rr.message_count == len(got)


# ------------------------------------------------------- damage the readers must report
def chunk_indexes(data):
    with open(data, "rb") as f:
        return sorted(make_reader(f).get_summary().chunk_indexes,
                      key=lambda ci: ci.chunk_start_offset)


def flip(data, offset, n=1):
    with open(data, "r+b") as f:
        f.seek(offset)
        raw = f.read(n)
        f.seek(offset)
        f.write(bytes(b ^ 0xFF for b in raw))


@pytest.mark.parametrize("footer", [True, False], ids=["indexed", "stream"])
def test_damaged_chunk_is_skipped_counted_and_the_rest_read(tmp_path, recorded_big, footer):
    """16 flipped bytes in one chunk: that chunk is skipped with a count, the others read."""
    src, msgs = recorded_big
    path = tmp_path / "run_a"
    shutil.copytree(src, path)
    data = path / "run_a_0.mcap"
    chunks = chunk_indexes(data)
    assert len(chunks) >= 3
    second = chunks[1]
    flip(data, second.chunk_start_offset + second.chunk_length // 2, 16)
    if not footer:
        with open(data, "r+b") as f:
            f.truncate(chunks[-1].chunk_start_offset)     # no footer: read record by record
    with pytest.raises(BagError, match="damaged: .*CRCValidationError"):
        BagReader(path, strict=True)
    with BagReader(path) as r:
        assert r.truncated and r.skipped_chunks == 1 and r.skipped_messages > 0
        assert f"chunk at offset {second.chunk_start_offset} " in r.problem
        (warning,) = r.warnings
        assert warning.startswith(f"1 damaged chunk(s) skipped ({r.skipped_messages} messages "
                                  "lost)") and "CRCValidationError" in warning
        partial = list(r.messages(decode=False))
    lost_end = chunks[-1].message_start_time if not footer else msgs[-1][1] + 1
    expected = [m for m in msgs if not second.message_start_time <= m[1] <= second.message_end_time
                and m[1] < lost_end]
    assert len(partial) == len(expected) and len(partial) + r.skipped_messages <= len(msgs)
    assert any(m.log_time_ns > second.message_end_time for m in partial)   # read past it
    whole = {(topic, t): d for topic, t, d in msgs}
    assert all(m.data == whole[m.topic, m.log_time_ns] for m in partial)
    assert bag_info(path)["skipped_chunks"] == 1
    recover_bag(path)
    with BagReader(path, strict=True) as r:
        assert r.message_count == len(partial) and r.crc_checked


def test_undecodable_message_raises_bag_error(tmp_path):
    rec = BagRecorder(tmp_path / "bad", TOPICS)
    rec.write(NS + "joint_states", b"\x00\x01\x00\x00\x07", T0)    # CDR header, then junk
    rec.close()
    with pytest.raises(BagError, match="JointState message .* does not decode"):
        list(read_bag(tmp_path / "bad"))
    (m,) = read_bag(tmp_path / "bad", decode=False)
    assert m.data == b"\x00\x01\x00\x00\x07" and m.msg is None


def foreign_bag(path, *, footer=True):
    """A bag (one .mcap, no metadata.yaml) of a type Jazzy lacks and one whose text is broken."""
    from mcap.writer import CompressionType, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    good_def, broken_def = "float64 value\nstring label\n", "string[ label\n"
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(good_def, "my_pkg/msg/Reading"))
    reading = store.types["my_pkg/msg/Reading"]
    path.mkdir()
    with open(path / f"{path.name}_0.mcap", "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="test")
        channels = {}
        for topic, name, text in (("/reading", "my_pkg/msg/Reading", good_def),
                                  ("/broken", "my_pkg/msg/Broken", broken_def)):
            sid = w.register_schema(name=name, encoding="ros2msg", data=text.encode())
            channels[topic] = w.register_channel(topic=topic, message_encoding="cdr",
                                                 schema_id=sid)
        for i in range(3):
            data = store.serialize_cdr(reading(value=0.5 * i, label=f"r{i}"), "my_pkg/msg/Reading")
            w.add_message(channels["/reading"], T0 + 2 * i, bytes(data), T0 + 2 * i)
            w.add_message(channels["/broken"], T0 + 2 * i + 1, b"\x00\x01\x00\x00", T0)
        if footer:
            w.finish()
        else:
            w.flush()           # one whole chunk on disk, then neither summary nor footer
    return path


@pytest.mark.parametrize("footer", [True, False], ids=["indexed", "stream"])
def test_foreign_definitions_decode_or_are_reported(tmp_path, footer):
    path = foreign_bag(tmp_path / "foreign", footer=footer)
    with BagReader(path) as r:
        assert r.truncated is not footer
        (warning,) = r.warnings
        assert "my_pkg/msg/Broken" in warning and "does not parse" in warning
        assert warning in r.problem
        topics = r.topics
        readings = list(r.messages("/reading"))
        raw = list(r.messages("/broken", decode=False))
        with pytest.raises(BagError, match="my_pkg/msg/Broken message .* no definition"):
            list(r.messages("/broken"))
    assert [(m.msg.value, m.msg.label) for m in readings] == [(0.0, "r0"), (0.5, "r1"),
                                                              (1.0, "r2")]
    assert topics["/reading"].type_hash.startswith("RIHS01_")
    assert topics["/broken"].type_hash == ""
    assert len(raw) == 3 and all(m.data == b"\x00\x01\x00\x00" for m in raw)
    assert "my_pkg/msg/Reading" not in typestore().fielddefs     # the shared store is untouched
    assert bag_info(path)["warnings"] == [warning]


def test_empty_bag_reads_with_all_three_readers(tmp_path):
    BagRecorder(tmp_path / "empty", TOPICS).close()
    with BagReader(tmp_path / "empty", strict=True) as r:
        assert r.message_count == 0 and (r.start_ns, r.end_ns) == (0, 0)
        assert {k: v.count for k, v in r.topics.items()} == {t: 0 for t in TOPICS}
    with RosbagsReader(tmp_path / "empty") as rr:
        assert rr.message_count == 0 and {x.topic for x in rr.connections} == set(TOPICS)
        assert rr.ros_distro == "jazzy"
    with open(tmp_path / "empty" / "empty_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {ch.topic for ch in summary.channels.values()} == set(TOPICS)
        assert list(reader.iter_decoded_messages()) == []
        (meta,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    embedded = YAML(typ="safe").load(meta.metadata["serialized_metadata"])
    on_disk = YAML(typ="safe").load((tmp_path / "empty" / "metadata.yaml").read_text())
    assert embedded == on_disk["rosbag2_bagfile_information"]
    assert embedded["starting_time"]["nanoseconds_since_epoch"] == 0


# ------------------------------------------------------------------------- load test
@pytest.mark.ros
@pytest.mark.slow
def test_recorder_under_load_loses_nothing():
    sys.path.insert(0, str(Path(__file__).parent.parent / "scripts"))
    import bench_recorder

    result = bench_recorder.run(3.0)
    for topic, r in result["topics"].items():
        assert r["sent"] > 0, topic
        assert r["lost"] == 0, result
        assert r["recorded"] == r["sent"], result
    assert result["topics"]["/orthocal/joint_states"]["sent"] >= 2500      # ~1 kHz for 3 s


FILLING = textwrap.dedent("""
    import resource, signal, sys
    sys.path.insert(0, sys.argv[2])
    from test_bag import TOPICS, sample_messages
    from msg_bridge import cdr
    from msg_bridge.bag import BagRecorder
    rec = BagRecorder(sys.argv[1], TOPICS, metadata_interval=None)
    msgs = sample_messages(40)
    for topic, t, msg in msgs[:30]:
        rec.write(topic, cdr.to_cdr(msg), t)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)     # a write past the limit: EFBIG
    size = rec.mcap_path.stat().st_size
    resource.setrlimit(resource.RLIMIT_FSIZE, (size + 60, size + 60))
    try:
        for topic, t, msg in msgs[30:]:
            rec.write(topic, cdr.to_cdr(msg), t)
    except OSError as err:
        print(err)
    try:
        rec.close()
    except OSError as err:
        print(err)
    rec.abort()                                       # idempotent, never raises
""")


def test_a_write_failure_while_recording_keeps_the_journal_readable(tmp_path):
    """A write that fails (the file may not grow: as a full disk) raises; close() then fails
    too and closes the file as it is: every message written before is read back, and
    `recover` makes a complete bag of them."""
    r = subprocess.run([sys.executable, "-c", FILLING, str(tmp_path / "full"),
                        str(Path(__file__).parent)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    first, second = r.stdout.splitlines()
    assert "File too large" in first
    assert second.startswith(f"cannot finish the journal of bag {tmp_path / 'full'}")
    with BagReader(tmp_path / "full") as rd:
        assert rd.truncated and rd.message_count == 30
    recover_bag(tmp_path / "full", tmp_path / "rebuilt")
    with BagReader(tmp_path / "rebuilt") as rd:
        assert not rd.truncated and rd.message_count == 30


def test_final_messages_are_only_in_the_finished_bag(tmp_path, monkeypatch):
    """close(final=...) appends them to the finished bag; if finishing fails, the journal is
    left without them (a bag whose end failed never says it ended), and the file is closed."""
    from msg_bridge.bag import recorder
    msgs = sample_messages(10)
    topic, t, last = msgs[-1]
    rec = BagRecorder(tmp_path / "ok", TOPICS)
    for tp, ts, msg in msgs[:-1]:
        rec.write(tp, cdr.to_cdr(msg), ts)
    rec.close(final=[(topic, cdr.to_cdr(last), t)])
    with BagReader(tmp_path / "ok") as r:
        assert not r.truncated and r.message_count == len(msgs)
    rec = BagRecorder(tmp_path / "fails", TOPICS)
    for tp, ts, msg in msgs[:-1]:
        rec.write(tp, cdr.to_cdr(msg), ts)

    def full(*a, **k):
        raise BagError("could not write bag: [Errno 28] No space left on device")
    monkeypatch.setattr(recorder, "write_bag", full)
    with pytest.raises(OSError, match="No space left"):
        rec.close(final=[(topic, cdr.to_cdr(last), t)])
    assert rec.closed and rec._file.closed
    with BagReader(tmp_path / "fails") as r:
        assert r.message_count == len(msgs) - 1
    with pytest.raises(BagError, match="was not declared"):
        BagRecorder(tmp_path / "x", TOPICS).close(final=[("/nope", b"", 0)])
