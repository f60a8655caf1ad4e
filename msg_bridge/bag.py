"""rosbag2 bags in MCAP storage, on rosbags' Jazzy typestore: crash-safe recording and reading.

Layout (what Jazzy's `ros2 bag info` / `ros2 bag play` read): a directory NAME/ holding
metadata.yaml (version 9, storage_identifier mcap, per-topic offered_qos_profiles as a YAML list
and type_description_hash RIHS01_..., ros_distro jazzy) and NAME_0.mcap (profile ros2, one
schema + one cdr channel per topic, log times in ns).

Recording is crash safe in two stages:
  * while recording, NAME_0.mcap is an *unchunked* MCAP journal: header, schemas and channels,
    then one Message record per received message, flushed to the OS as it arrives (so a
    SIGKILL loses at most the message being written; no fsync, so not a power cut), and
    metadata.yaml exists from the start (custom_data orthocal.bag_state: recording) and is
    refreshed every `metadata_interval` seconds, so even a killed bag is listed by `ros2 bag
    info` with nearly right counts;
  * close() rewrites the journal with rosbags' Writer (version 9, MCAP, chunked and indexed,
    summary and footer, the exact layout DESIGN.md verified), swaps it in atomically and writes
    the final metadata.yaml (bag_state: complete).
A bag killed before close() has a journal without summary/footer. BagReader reads it anyway
(mcap's stream reader, up to the last whole record), flags `truncated` and says so in
`problem`; `strict=True` turns that into BagError. `recover_bag()` rewrites such a bag (or a
chunked one cut short) into a complete one (the equivalent of `ros2 bag reindex`, plus the
missing index and footer); the damaged file is kept next to it as *.mcap.truncated.
Missing, empty, non-MCAP or unreadable bags raise BagError saying what is wrong.
"""
from __future__ import annotations

import heapq
import os
import shutil
import threading
import time
from io import BytesIO, StringIO
from pathlib import Path
from typing import Iterator, Mapping, NamedTuple

from mcap.records import Channel as McapChannel
from mcap.records import Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapJournalWriter
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import ReaderError, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.storage_mcap import Channel as McapStorageChannel
from rosbags.rosbag2.storage_mcap import McapWriter, write_channel, write_string
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from orthocal_ros.errors import BagError

from .qos import to_rosbags_qos

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS_DISTRO = "jazzy"
METADATA_VERSION = 9
STATE_KEY = "orthocal.bag_state"          # custom_data: recording | complete | recovered
_TYPESTORE = None


def typestore():
    """The shared rosbags typestore of ROS 2 Jazzy's message definitions."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def type_hash(msgtype) -> str:
    """RIHS01 type description hash (what the graph announces for the type on Jazzy)."""
    return typestore().hash_rihs01(msgtype)


class TopicInfo(NamedTuple):
    """One topic of a bag: name, type, message count, recorded offers, RIHS01 hash."""
    name: str
    msgtype: str
    count: int
    qos: list
    type_hash: str


class BagMessage(NamedTuple):
    """One message read from a bag (msg is the rosbags-decoded message, or None)."""
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    msg: object


def _yaml():
    y = YAML(typ="safe")
    y.default_flow_style = False
    y.width = 4096          # keep RIHS01 hashes on one line
    return y


def _dump_yaml(obj) -> str:
    out = StringIO()
    _yaml().dump(obj, out)
    return out.getvalue()


def _atomic_write(path: Path, text: str, fsync=False):
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf8") as f:
        f.write(text)
        if fsync:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


def _check_msgtype(msgtype, store=None):
    store = store or typestore()
    if msgtype not in store.fielddefs:
        raise BagError(
            f"message type {msgtype!r} is not in the ROS 2 Jazzy typestore; "
            "spell it like 'sensor_msgs/msg/JointState'")


def _metadata_dict(name, topics, counts, start, end, custom_data):
    """metadata.yaml content in rosbag2 Jazzy's layout (same keys/order as rosbags writes)."""
    total = sum(counts.values())
    start = start if total else 0
    duration = max(0, end - start) if total else 0
    file_name = f"{name}_0.mcap"
    return {"rosbag2_bagfile_information": {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [file_name],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": dump_qos_v9(list(t.qos)),
                                "type_description_hash": t.type_hash},
             "message_count": counts.get(t.name, 0)}
            for t in topics.values()],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": total}],
        "custom_data": dict(custom_data) or None,
        "ros_distro": ROS_DISTRO,
    }}


# ------------------------------------------------------------------------------- writing
class _JazzyMcapStorage(McapWriter):
    """rosbags' MCAP storage, plus what rosbag2 Jazzy's own writer stores.

    Channel metadata gets `topic_type_hash` next to `offered_qos_profiles` (Jazzy's mcap
    plugin reads the hash from there), and the embedded rosbag2 metadata record says
    ros_distro jazzy. Records are still framed by rosbags' own helpers.
    """

    def add_connection(self, connection, offered_qos_profiles):
        metadata = BytesIO()
        for key, value in (("offered_qos_profiles", offered_qos_profiles),
                           ("topic_type_hash", connection.digest)):
            write_string(metadata, key)
            write_string(metadata, value)
        self.channels.append(McapStorageChannel(
            connection.id, connection.msgtype, connection.topic,
            connection.ext.serialization_format, metadata.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def close(self, version, metadata):
        try:
            meta = _yaml().load(metadata)
            meta["ros_distro"] = ROS_DISTRO
            metadata = _dump_yaml(meta).strip()
        except (YAMLError, TypeError):
            pass
        super().close(version, metadata)


class _JazzyWriter(Writer):
    """rosbags' rosbag2 Writer (v9, MCAP) whose metadata.yaml says ros_distro: jazzy."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _JazzyMcapStorage}

    def close(self):
        super().close()
        meta = _yaml().load(self.metapath.read_text("utf8"))
        info = meta["rosbag2_bagfile_information"]
        info["ros_distro"] = ROS_DISTRO
        if not info["message_count"]:           # no messages: start 0, not 2**63 - 1
            for entry in [info, *info["files"]]:
                entry["starting_time"]["nanoseconds_since_epoch"] = 0
        _atomic_write(self.metapath, _dump_yaml(meta), fsync=True)


def _write_final(bag_dir: Path, topics, messages, custom_data) -> dict:
    """Write a complete bag (rosbags Writer) from `messages` and swap it into `bag_dir`.

    `messages` yields (topic, log_time_ns, data). The new NAME_0.mcap and metadata.yaml are
    written in a hidden sibling folder first and moved in with os.replace, so a crash here
    leaves the previous files in place. Returns the per-topic counts written.
    """
    name = bag_dir.name
    staging = bag_dir / f".{name}.finalize"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    out = staging / f"{name}_0"          # rosbags names the file after the folder: NAME_0.mcap
    counts = {t: 0 for t in topics}
    try:
        writer = _JazzyWriter(out, version=METADATA_VERSION, storage_plugin=StoragePlugin.MCAP)
        for key, value in custom_data.items():
            writer.set_custom_data(key, value)
        with writer:
            conns = {t.name: writer.add_connection(t.name, t.msgtype, typestore=typestore(),
                                                   offered_qos_profiles=list(t.qos))
                     for t in topics.values()}
            for topic, log_time, data in messages:
                writer.write(conns[topic], log_time, data)
                counts[topic] += 1
        with open(out / f"{name}_0.mcap", "rb+") as f:
            os.fsync(f.fileno())
        os.replace(out / f"{name}_0.mcap", bag_dir / f"{name}_0.mcap")
        os.replace(out / "metadata.yaml", bag_dir / "metadata.yaml")
    except (WriterError, OSError) as err:
        raise BagError(f"could not write bag {bag_dir}: {err}") from err
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return counts


class BagRecorder:
    """Crash-safe, thread-safe rosbag2 (MCAP) recorder of raw CDR messages.

    `topics` maps topic name -> (msg type 'pkg/msg/Type', QoS description of the publisher:
    see msg_bridge.qos). write() may be called from several executor threads at once.
    """

    def __init__(self, directory, topics: Mapping[str, tuple], *, custom_data=None,
                 metadata_interval=1.0):
        self.path = Path(directory)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path} exists and is not an empty folder; "
                           "choose a new bag folder (recordings are never overwritten)")
        self.name = self.path.name
        self.mcap_path = self.path / f"{self.name}_0.mcap"
        self.metadata_interval = metadata_interval
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._lock = threading.Lock()
        self._topics: dict[str, TopicInfo] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._start, self._end = 2**63 - 1, 0
        self._last_meta = 0.0
        self.closed = False
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._file = open(self.mcap_path, "xb")
        except OSError as err:
            raise BagError(f"cannot create bag {self.path}: {err}") from err
        self._journal = McapJournalWriter(self._file, use_chunking=False,
                                          compression=CompressionType.NONE)
        self._journal.start(profile="ros2", library="orthocal msg_bridge journal")
        with self._lock:
            for topic, spec in topics.items():
                self._add_topic_locked(topic, *_topic_spec(topic, spec))
            self._write_metadata_locked()

    # -- topics
    @property
    def topics(self) -> dict:
        """topic -> TopicInfo (counts so far)."""
        with self._lock:
            return {k: v._replace(count=self.counts[k]) for k, v in self._topics.items()}

    def add_topic(self, topic, msgtype, qos=None):
        """Declare one more topic (allowed while recording)."""
        with self._lock:
            self._check_open()
            self._add_topic_locked(topic, msgtype, qos)
            self._write_metadata_locked()

    def _add_topic_locked(self, topic, msgtype, qos):
        if not topic.startswith("/"):
            raise BagError(f"topic {topic!r} must be an absolute name (start with '/'), "
                           "as rosbag2 stores them")
        if topic in self._topics:
            raise BagError(f"topic {topic!r} is already recorded")
        _check_msgtype(msgtype)
        qos_list = to_rosbags_qos(qos)
        info = TopicInfo(topic, msgtype, 0, qos_list, type_hash(msgtype))
        if msgtype not in self._schemas:
            msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self._journal.register_schema(
                name=msgtype, encoding="ros2msg", data=msgdef.encode())
        qos_text = _dump_yaml(dump_qos_v9(qos_list)).strip()
        self._channels[topic] = self._journal.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype],
            metadata={"offered_qos_profiles": qos_text, "topic_type_hash": info.type_hash})
        self._topics[topic] = info
        self.counts[topic] = 0

    # -- writing
    def write(self, topic, data, log_time_ns):
        """Append one raw CDR message (as received by a raw subscription) at log time ns."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise BagError(f"write({topic!r}) wants the raw CDR bytes, got {type(data).__name__}")
        log_time_ns = int(log_time_ns)
        if not 0 <= log_time_ns < 2**64:
            raise BagError(f"log time {log_time_ns} ns is out of range")
        with self._lock:
            self._check_open()
            channel = self._channels.get(topic)
            if channel is None:
                raise BagError(f"topic {topic!r} was not declared; known: {sorted(self._topics)}")
            self._journal.add_message(channel_id=channel, log_time=log_time_ns,
                                      data=bytes(data), publish_time=log_time_ns)
            self._file.flush()          # to the OS now: survives the process being killed
            self.counts[topic] += 1
            self._start = min(self._start, log_time_ns)
            self._end = max(self._end, log_time_ns)
            if (self.metadata_interval is not None
                    and time.monotonic() - self._last_meta >= self.metadata_interval):
                self._write_metadata_locked()

    def _write_metadata_locked(self):
        meta = _metadata_dict(self.name, self._topics, self.counts, self._start, self._end,
                              {**self.custom_data, STATE_KEY: "recording"})
        _atomic_write(self.path / "metadata.yaml", _dump_yaml(meta))
        self._last_meta = time.monotonic()

    def _check_open(self):
        if self.closed:
            raise BagError(f"bag {self.path} is closed")

    # -- closing
    def close(self) -> Path:
        """Finish the bag: rewrite the journal as an indexed MCAP, final metadata.yaml."""
        with self._lock:
            if self.closed:
                return self.path
            self.closed = True
            self._journal.finish()      # the journal alone is now a valid (unchunked) MCAP
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            topics = dict(self._topics)
        journal = _read_mcap_stream(self.mcap_path)
        if journal.problem:
            raise BagError(f"journal {self.mcap_path} is damaged: {journal.problem}")
        messages = ((journal.channel_topics[m.channel_id], m.log_time, m.data)
                    for m in journal.messages)
        _write_final(self.path, topics, messages, {**self.custom_data, STATE_KEY: "complete"})
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        return False


def _topic_spec(topic, spec):
    if isinstance(spec, str):
        return spec, None
    try:
        msgtype, qos = spec
    except (TypeError, ValueError):
        raise BagError(f"topic {topic!r}: expected (msg type, QoS), got {spec!r}") from None
    return msgtype, qos


# ------------------------------------------------------------------------------- reading
class _StreamResult(NamedTuple):
    schemas: dict          # id -> Schema
    channels: dict         # id -> mcap Channel
    channel_topics: dict   # id -> topic
    messages: list         # mcap Message in file order
    complete: bool         # reached the footer
    problem: str | None


def _read_mcap_stream(path: Path) -> _StreamResult:
    """Read an MCAP front to back, keeping every whole record before the first damaged one."""
    schemas, channels, messages = {}, {}, []
    complete, problem = False, None
    try:
        f = open(path, "rb")
    except OSError as err:
        raise BagError(f"cannot open {path}: {err}") from err
    with f:
        size = os.fstat(f.fileno()).st_size
        if f.read(8) != MCAP_MAGIC:
            raise BagError(f"{path} is not an MCAP file (bad magic); is it a bag's data file?")
        f.seek(0)
        good_end = 8
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                good_end = f.tell()
                if isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, McapChannel):
                    channels[record.id] = record
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Footer):
                    complete = True
        except Exception as err:  # noqa: BLE001 - EndOfFile, struct.error, zstd/lz4/CRC errors
            if complete:
                pass    # bytes after the footer: ignore them, as every MCAP reader does
            elif good_end >= size:
                problem = (f"{path.name} stops after {len(messages)} messages without an index "
                           "or footer: the recorder was killed before close()")
            else:
                kind = type(err).__name__
                problem = (f"{path.name}: {len(messages)} whole messages, then "
                           f"{size - good_end} bytes from offset {good_end} that are not a "
                           f"whole record ({kind}{': ' + str(err) if str(err) else ''}): "
                           "killed mid-write or cut short")
    if not complete and problem is None:
        problem = f"{path.name} has no footer after {len(messages)} messages"
    topics = {cid: ch.topic for cid, ch in channels.items()}
    return _StreamResult(schemas, channels, topics, messages, complete, problem)


def _has_footer(path: Path) -> bool:
    """True when the file ends with a footer record and the closing MCAP magic."""
    try:
        size = path.stat().st_size
        if size < 8 + 37:
            return False
        with open(path, "rb") as f:
            f.seek(size - 37)
            tail = f.read(37)
        return tail[:1] == b"\x02" and tail[-8:] == MCAP_MAGIC
    except OSError:
        return False


class BagReader:
    """Read a rosbag2 MCAP bag (a bag folder or one .mcap file) in log-time order.

    A complete bag is read with rosbags' Reader. A bag whose data file has no footer (killed
    recorder, cut file) is read with mcap's stream reader up to the last whole record:
    `truncated` is then True and `problem` says what was lost, unless strict=True, which
    raises BagError instead. Anything that is not a readable bag raises BagError.
    """

    def __init__(self, path, *, strict=False):
        self.path = Path(path)
        self.strict = strict
        self.metadata = None
        self.truncated = False
        self.problem = None
        self._stream = None      # list of _StreamResult when read by the fallback
        if not self.path.exists():
            raise BagError(f"no bag at {self.path}")
        self.files = self._resolve()
        self._store = typestore()
        self._open()

    # -- discovery
    def _resolve(self):
        if self.path.is_file():
            if self.path.name == "metadata.yaml":
                self.path = self.path.parent
                return self._resolve()
            if self.path.suffix != ".mcap":
                raise BagError(f"{self.path} is not a bag: expected a bag folder or a .mcap file")
            return [self.path]
        meta_path = self.path / "metadata.yaml"
        if meta_path.exists():
            try:
                doc = _yaml().load(meta_path.read_text("utf8"))
                self.metadata = doc["rosbag2_bagfile_information"]
                storage = self.metadata.get("storage_identifier")
                rel = list(self.metadata["relative_file_paths"])
            except (YAMLError, OSError, KeyError, TypeError) as err:
                raise BagError(f"{meta_path} is not rosbag2 metadata ({err}); "
                               "delete it and run recover_bag() to rebuild it") from None
            if storage != "mcap":
                raise BagError(f"{self.path} uses storage {storage!r}; only mcap is supported")
            files = [self.path / Path(p).name for p in rel]
            missing = [str(p) for p in files if not p.exists()]
            if missing:
                raise BagError(f"bag {self.path} lacks its data file(s) {missing}")
        else:
            files = sorted(self.path.glob("*.mcap"))
            if not files:
                raise BagError(f"{self.path} holds neither metadata.yaml nor a .mcap file: "
                               "not a bag")
        for p in files:
            if p.stat().st_size == 0:
                raise BagError(f"{p} is empty: the recorder died before writing anything")
        return files

    def _open(self):
        if self.metadata is not None or len(self.files) == 1:
            if all(_has_footer(p) for p in self.files):
                try:
                    target = self.path if self.metadata is not None else self.files[0]
                    self._reader = RosbagsReader(target)
                    self._reader.open()
                    self._topics = self._topics_from_rosbags()
                    self.message_count = self._reader.message_count
                    self.start_ns = self._reader.start_time if self.message_count else 0
                    self.end_ns = self._reader.end_time - 1 if self.message_count else 0
                    return
                except (ReaderError, KeyError, ValueError, OSError) as err:
                    self.problem = f"indexed read failed ({err}); read record by record"
                    self._reader = None
        self._reader = None
        self._open_stream()

    def _topics_from_rosbags(self):
        topics = {}
        for conn in self._reader.connections:
            prev = topics.get(conn.topic)
            qos = list(conn.ext.offered_qos_profiles)
            count = conn.msgcount + (prev.count if prev else 0)
            topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, qos,
                                           conn.digest or _safe_hash(conn.msgtype))
            self._register_schema(conn.msgtype, conn.msgdef.data)
        return topics

    def _open_stream(self):
        results = [_read_mcap_stream(p) for p in self.files]
        problems = [r.problem for r in results if r.problem]
        if self.problem:
            problems.insert(0, self.problem)
        self.truncated = any(not r.complete or r.problem for r in results)
        self.problem = "; ".join(problems) or None
        if self.truncated and self.strict:
            raise BagError(f"bag {self.path} is truncated: {self.problem}. "
                           "Run msg_bridge.bag.recover_bag() to rewrite a complete bag")
        self._stream = results
        topics = {}
        meta_topics = {}
        if self.metadata is not None:
            for entry in self.metadata.get("topics_with_message_count") or []:
                tm = entry["topic_metadata"]
                meta_topics[tm["name"]] = (tm["type"], parse_qos(tm.get("offered_qos_profiles")),
                                           tm.get("type_description_hash", ""))
        for name, (msgtype, qos, digest) in meta_topics.items():
            topics[name] = TopicInfo(name, msgtype, 0, qos, digest or _safe_hash(msgtype))
        counts = {}
        for r in results:
            for cid, ch in r.channels.items():
                schema = r.schemas.get(ch.schema_id)
                msgtype = schema.name if schema else ""
                if schema is not None:
                    self._register_schema(msgtype, schema.data.decode("utf8", "replace"))
                if ch.topic not in topics:
                    qos = parse_qos(ch.metadata.get("offered_qos_profiles", ""))
                    digest = ch.metadata.get("topic_type_hash") or _safe_hash(msgtype)
                    topics[ch.topic] = TopicInfo(ch.topic, msgtype, 0, qos, digest)
            for m in r.messages:
                t = r.channel_topics.get(m.channel_id)
                counts[t] = counts.get(t, 0) + 1
        self._topics = {k: v._replace(count=counts.get(k, 0)) for k, v in topics.items()}
        times = [m.log_time for r in results for m in r.messages]
        self.message_count = len(times)
        self.start_ns = min(times) if times else 0
        self.end_ns = max(times) if times else 0

    def _register_schema(self, msgtype, msgdef_text):
        """Teach the typestore a type it lacks from the definition stored in the bag."""
        if not msgtype or msgtype in self._store.fielddefs or not msgdef_text:
            return
        if self._store is _TYPESTORE:
            self._store = get_typestore(Stores.ROS2_JAZZY)
        try:
            self._store.register(get_types_from_msg(msgdef_text, msgtype))
        except Exception:  # an unparsable foreign definition: decoding that topic will fail
            pass

    # -- queries
    @property
    def topics(self) -> dict:
        """topic -> TopicInfo (name, msgtype, count, qos list, type_hash)."""
        return dict(self._topics)

    @property
    def duration_ns(self) -> int:
        """Time between the first and the last message."""
        return self.end_ns - self.start_ns if self.message_count else 0

    def decode(self, msgtype, data):
        """rosbags message of raw CDR bytes; BagError if they do not decode."""
        try:
            return self._store.deserialize_cdr(data, msgtype)
        except Exception as err:
            raise BagError(f"a {msgtype} message in {self.path} does not decode: {err}") from err

    def messages(self, topics=None, *, decode=True) -> Iterator[BagMessage]:
        """(topic, msgtype, log_time_ns, raw bytes, decoded msg or None) in log-time order."""
        wanted = None
        if topics is not None:
            wanted = {t if t.startswith("/") else "/" + t for t in
                      ([topics] if isinstance(topics, str) else topics)}
            unknown = wanted - set(self._topics)
            if unknown:
                raise BagError(f"bag {self.path} has no topic(s) {sorted(unknown)}; "
                               f"it has {sorted(self._topics)}")
        types = {k: v.msgtype for k, v in self._topics.items()}

        def make(topic, log_time, data):
            data = bytes(data)
            msg = self.decode(types[topic], data) if decode else None
            return BagMessage(topic, types[topic], log_time, data, msg)

        if self._reader is not None:
            conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
            if not conns:
                return
            try:
                for conn, log_time, data in self._reader.messages(connections=conns):
                    yield make(conn.topic, log_time, data)
            except ReaderError as err:
                raise BagError(f"bag {self.path} is damaged: {err}; "
                               "run msg_bridge.bag.recover_bag()") from err
            return
        per_file = []
        for r in self._stream:
            items = [(m.log_time, i, r.channel_topics[m.channel_id], m.data)
                     for i, m in enumerate(r.messages)
                     if m.channel_id in r.channel_topics
                     and (wanted is None or r.channel_topics[m.channel_id] in wanted)]
            items.sort(key=lambda x: (x[0], x[1]))
            per_file.append(items)
        for log_time, _, topic, data in heapq.merge(*per_file, key=lambda x: (x[0], x[1])):
            yield make(topic, log_time, data)

    __iter__ = messages

    def close(self):
        """Release the open files."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        self._stream = []

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        return False


def _safe_hash(msgtype):
    try:
        return type_hash(msgtype)
    except Exception:
        return ""


def read_bag(path, topics=None, *, decode=True, strict=False) -> Iterator[BagMessage]:
    """Iterate a bag's messages in log-time order (errors about the bag raise at once)."""
    reader = BagReader(path, strict=strict)

    def gen():
        try:
            yield from reader.messages(topics, decode=decode)
        finally:
            reader.close()

    return gen()


def bag_info(path) -> dict:
    """Summary like `ros2 bag info`: topics (type, count, qos), counts, times, truncation."""
    with BagReader(path) as r:
        return {"path": str(r.path), "files": [str(p) for p in r.files],
                "message_count": r.message_count, "start_ns": r.start_ns, "end_ns": r.end_ns,
                "duration_ns": r.duration_ns, "truncated": r.truncated, "problem": r.problem,
                "topics": {k: {"type": v.msgtype, "count": v.count, "type_hash": v.type_hash,
                               "qos": dump_qos_v9(list(v.qos))} for k, v in r.topics.items()},
                "state": ((r.metadata or {}).get("custom_data") or {}).get(STATE_KEY)}


def recover_bag(path, output=None) -> Path:
    """Rewrite a bag killed or cut short into a complete one; returns the bag folder.

    In place (output None): every whole message is kept, the damaged data file is renamed
    to *.mcap.truncated beside the new NAME_0.mcap and metadata.yaml. With `output`, a new
    bag folder is written and the original is left untouched. A complete bag is returned
    as is (in place) or copied.
    """
    reader = BagReader(path)
    try:
        if reader.path.is_file():
            raise BagError(f"{reader.path}: recover_bag() wants the bag folder")
        if not reader.truncated and reader.metadata is not None and output is None:
            return reader.path
        topics = {k: v for k, v in reader.topics.items() if v.msgtype}
        for t in topics.values():
            _check_msgtype(t.msgtype)
        messages = [(m.topic, m.log_time_ns, m.data) for m in reader.messages(decode=False)]
        custom = dict((reader.metadata or {}).get("custom_data") or {})
        custom[STATE_KEY] = "recovered" if reader.truncated else "complete"
        if reader.truncated:
            custom["orthocal.recovery"] = (reader.problem or "")[:500]
        old_files = list(reader.files)
        truncated = reader.truncated
    finally:
        reader.close()
    if output is not None:
        dest = Path(output)
        if dest.exists():
            raise BagError(f"{dest} exists; recover_bag() does not overwrite")
        dest.mkdir(parents=True)
        _write_final(dest, topics, iter(messages), custom)
        return dest
    dest = reader.path
    suffix = ".truncated" if truncated else ".orig"
    target = dest / f"{dest.name}_0.mcap"
    for p in old_files:                 # keep the originals: copy the one about to be replaced
        if p == target:
            shutil.copy2(p, p.with_name(p.name + suffix))
    _write_final(dest, topics, iter(messages), custom)
    for p in old_files:
        if p != target:
            os.replace(p, p.with_name(p.name + suffix))
    return dest
