"""Crash-safe recording: an unchunked MCAP journal while recording, a complete bag on close.

While recording, NAME_0.mcap is an *unchunked* MCAP journal (header, schemas and channels,
then one Message record per received message, flushed to the OS as it arrives: a SIGKILL
loses at most the message being written; no fsync, so not a power cut), and metadata.yaml
exists from the start (custom_data orthocal.bag_state: recording), refreshed every
`metadata_interval` seconds, so even a killed bag is listed by `ros2 bag info` with nearly
right counts. close() rewrites the journal as an indexed, chunked MCAP (writer.write_bag,
streamed: journal.py), swaps it in atomically and writes the final metadata.yaml (bag_state:
complete). Both files
record the bag's run id (custom_data orthocal.run_id, random unless given; the data file in
its first metadata record), so a data file swapped for another bag's is found
(consistency.py).
"""
from __future__ import annotations

import itertools
import os
import threading
import time
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from ..errors import BagError

from ..qos import to_rosbags_qos
from .metadata import (IDENTITY_RECORD, RUN_ID_KEY, STATE_KEY, TOP_KEY, TopicInfo, atomic_write,
                       bag_information, dump_yaml, identity_record, qos_text)
from .journal import journal_messages
from .typesys import check_msgtype, message_definition, type_hash
from .writer import chunk_size_for, write_bag

JOURNAL_LIBRARY = "orthocal msg_bridge journal"
_MARK = 7_311_000_000_000_000_000          # sentinel numbers in the metadata template


class BagRecorder:
    """Crash-safe, thread-safe rosbag2 (MCAP) recorder of raw CDR messages.

    `topics` maps topic name -> (msg type 'pkg/msg/Type', QoS description of the publisher:
    see msg_bridge.qos) or just the msg type. write() may be called from several executor
    threads at once.
    """

    def __init__(self, directory: str | os.PathLike[str], topics: Mapping[str, Any], *,
                 custom_data: Mapping[str, object] | None = None,
                 metadata_interval: float | None = 1.0) -> None:
        self.path = Path(directory)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path} exists and is not an empty folder; "
                           "choose a new bag folder (recordings are never overwritten)")
        self.name = self.path.name
        self.mcap_path = self.path / f"{self.name}_0.mcap"
        self.metadata_interval = metadata_interval
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.custom_data.setdefault(RUN_ID_KEY, uuid.uuid4().hex)  # this bag's, in both files
        self._lock = threading.Lock()
        self._topics: dict[str, TopicInfo] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._start, self._end = 2**63 - 1, 0
        self._last_meta = 0.0
        self._template = None            # (topic count, metadata.yaml text with sentinels)
        self.closed = False
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._file = open(self.mcap_path, "xb")
        except OSError as err:
            raise BagError(f"cannot create bag {self.path}: {err}") from err
        self._journal = McapWriter(self._file, use_chunking=False,
                                   compression=CompressionType.NONE)
        self._journal.start(profile="ros2", library=JOURNAL_LIBRARY)
        self._journal.add_metadata(IDENTITY_RECORD, identity_record(self.mcap_path.name,
                                                                    self.custom_data))
        with self._lock:
            for topic, spec in topics.items():
                self._add_topic_locked(topic, *_topic_spec(topic, spec))
            self._write_metadata_locked()

    # -- topics
    @property
    def topics(self) -> dict[str, TopicInfo]:
        """topic -> TopicInfo (counts so far)."""
        with self._lock:
            return {k: v._replace(count=self.counts[k]) for k, v in self._topics.items()}

    def add_topic(self, topic: str, msgtype: str, qos: object = None) -> None:
        """Declare one more topic (allowed while recording)."""
        with self._lock:
            self._check_open()
            self._add_topic_locked(topic, msgtype, qos)
            self._write_metadata_locked()

    def _add_topic_locked(self, topic: str, msgtype: str, qos: object) -> None:
        if not topic.startswith("/"):
            raise BagError(f"topic {topic!r} must be an absolute name (start with '/'), "
                           "as rosbag2 stores them")
        if topic in self._topics:
            raise BagError(f"topic {topic!r} is already recorded")
        check_msgtype(msgtype)
        info = TopicInfo(topic, msgtype, 0, to_rosbags_qos(qos), type_hash(msgtype))
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._journal.register_schema(
                name=msgtype, encoding="ros2msg", data=message_definition(msgtype).encode())
        self._channels[topic] = self._journal.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype],
            metadata={"offered_qos_profiles": qos_text(info.qos),
                      "topic_type_hash": info.type_hash})
        self._topics[topic] = info
        self.counts[topic] = 0

    # -- writing
    def write(self, topic: str, data: bytes | bytearray | memoryview, log_time_ns: int) -> None:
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

    def _write_metadata_locked(self) -> None:
        atomic_write(self.path / "metadata.yaml", self._metadata_text_locked())
        self._last_meta = time.monotonic()

    def _metadata_text_locked(self) -> str:
        """metadata.yaml while recording: what write_metadata writes, from a template dumped
        once per set of topics with sentinel numbers put in (ruamel takes ~0.1-0.2 s per
        dump of a run's 11 topics, a fifth of a core at one refresh a second)."""
        custom = {**self.custom_data, STATE_KEY: "recording"}
        real = bag_information(self.name, self._topics, self.counts, self._start, self._end,
                               custom)
        names = list(self._topics)
        if self._template is None or self._template[0] != len(names):
            marks = {t: _MARK + 3 + i for i, t in enumerate(names)}
            info = bag_information(self.name, self._topics, marks, _MARK, _MARK + _MARK // 2,
                                   custom)
            info["message_count"] = info["files"][0]["message_count"] = _MARK + 1
            info["duration"]["nanoseconds"] = info["files"][0]["duration"]["nanoseconds"] = (
                _MARK + 2)
            self._template = (len(names), dump_yaml({TOP_KEY: info}))
        text = self._template[1]
        numbers = {_MARK + 1: real["message_count"], _MARK + 2: real["duration"]["nanoseconds"],
                   _MARK: real["starting_time"]["nanoseconds_since_epoch"]}
        numbers.update({_MARK + 3 + i: e["message_count"]
                        for i, e in enumerate(real["topics_with_message_count"])})
        for mark in sorted(numbers, reverse=True):   # longer marks are never prefixes here
            text = text.replace(str(mark), str(numbers[mark]))
        return text

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f"bag {self.path} is closed")

    # -- closing
    def close(self, final: Iterable[tuple[str, bytes, int]] = ()) -> Path:
        """Finish the bag: rewrite the journal as an indexed MCAP, final metadata.yaml.

        `final`: (topic, raw CDR, log time ns) messages that go into the finished bag only,
        after the journal's: what a bag may say only once it is complete (a run's end). If
        finishing fails (OSError, e.g. a full disk), the file is closed anyway and the journal
        stays as written, without them: a prefix of the messages, which BagReader reads and
        `orthocal recover` rewrites as a complete bag."""
        final = [(str(t), bytes(d), int(ts)) for t, d, ts in final]
        with self._lock:
            if self.closed:
                return self.path
            for topic, _, _ in final:
                if topic not in self._channels:
                    raise BagError(f"topic {topic!r} was not declared; known: "
                                   f"{sorted(self._topics)}")
            self.closed = True
            try:
                self._journal.finish()  # the journal alone is now a valid (unchunked) MCAP
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError as err:
                self._close_file()
                raise BagError(f"cannot finish the journal of bag {self.path}: {err}; what "
                               f"was written stays (orthocal recover {self.path})") from err
            self._file.close()
            topics = dict(self._topics)
        messages = itertools.chain(      # streamed: the bag is never held in memory
            journal_messages(self.mcap_path), ((topic, ts, data) for topic, data, ts in final))
        write_bag(self.path, topics, messages, {**self.custom_data, STATE_KEY: "complete"},
                  chunk_size_for(self.mcap_path.stat().st_size))
        return self.path

    def abort(self) -> None:
        """Stop recording without finalising (after a failed write): the file is closed as it
        is, so the journal on disk keeps every message written before (readable, and
        recoverable with `orthocal recover`). Never raises; a no-op once closed."""
        with self._lock:
            if not self.closed:
                self.closed = True
                self._close_file()

    def _close_file(self) -> None:
        try:
            self._file.close()          # flushes what it can; closes the descriptor anyway
        except OSError:
            pass

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _topic_spec(topic: str, spec: object) -> tuple[str, object]:
    """(msg type, QoS description) of a `topics` entry: a msg type or a (type, QoS) pair."""
    if isinstance(spec, str):
        return spec, None
    try:
        msgtype, qos = spec         # type: ignore[misc]
    except (TypeError, ValueError):
        raise BagError(f"topic {topic!r}: expected (msg type, QoS), got {spec!r}") from None
    return msgtype, qos
