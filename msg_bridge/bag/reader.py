"""Reading bags: rosbags' Reader for complete bags, mcap's stream reader for cut ones."""
from __future__ import annotations

import heapq
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.serde import SerdeError

from orthocal_ros.errors import BagError

from .metadata import STATE_KEY, TopicInfo, load_metadata, metadata_topics
from .stream import StreamResult, has_footer, read_mcap_stream
from .typesys import BagTypes


class BagMessage(NamedTuple):
    """One message read from a bag (msg is the rosbags-decoded message, or None)."""
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    msg: object


class BagReader:
    """Read a rosbag2 MCAP bag (a bag folder or one .mcap file) in log-time order.

    A complete bag is read with rosbags' Reader. A bag whose data file has no footer (killed
    recorder, cut file) is read with mcap's stream reader up to the last whole record:
    `truncated` is then True and `problem` says what was lost, unless strict=True, which
    raises BagError instead. A type definition stored in the bag that does not parse is
    listed in `warnings` (and `problem`): that topic's messages are then read undecoded
    only. Anything that is not a readable bag raises BagError.
    """

    def __init__(self, path: str | os.PathLike[str], *, strict: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
        self.metadata: dict[str, Any] | None = None
        self.truncated = False
        self.problem: str | None = None
        self.warnings: list[str] = []
        self.message_count = 0
        self.start_ns = self.end_ns = 0
        self._reader: RosbagsReader | None = None
        self._stream: list[StreamResult] = []
        self._topics: dict[str, TopicInfo] = {}
        if not self.path.exists():
            raise BagError(f"no bag at {self.path}")
        self.files = self._resolve()
        self._types = BagTypes()
        self._open()
        self.warnings = list(self._types.problems)
        if self.warnings:
            self.problem = "; ".join(filter(None, [self.problem, *self.warnings]))

    # -- discovery
    def _resolve(self) -> list[Path]:
        if self.path.is_file():
            if self.path.name == "metadata.yaml":
                self.path = self.path.parent
                return self._resolve()
            if self.path.suffix != ".mcap":
                raise BagError(f"{self.path} is not a bag: expected a bag folder or a .mcap file")
            return [self.path]
        meta_path = self.path / "metadata.yaml"
        if meta_path.exists():
            self.metadata = load_metadata(meta_path)
            storage = self.metadata.get("storage_identifier")
            if storage != "mcap":
                raise BagError(f"{self.path} uses storage {storage!r}; only mcap is supported")
            files = [self.path / Path(p).name for p in self.metadata["relative_file_paths"]]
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

    def _open(self) -> None:
        if (self.metadata is not None or len(self.files) == 1) and all(map(has_footer,
                                                                              self.files)):
            target = self.path if self.metadata is not None else self.files[0]
            try:
                self._reader = RosbagsReader(target)
                self._reader.open()
                self._topics = self._topics_from_rosbags(self._reader)
                self.message_count = self._reader.message_count
                self.start_ns = self._reader.start_time if self.message_count else 0
                self.end_ns = self._reader.end_time - 1 if self.message_count else 0
                return
            except (ReaderError, KeyError, ValueError, OSError) as err:
                self.problem = f"indexed read failed ({err}); read record by record"
                self._reader = None
        self._open_stream()

    def _topics_from_rosbags(self, reader: RosbagsReader) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for conn in reader.connections:
            self._types.learn(conn.msgtype, conn.msgdef.data)
            prev = topics.get(conn.topic)
            count = conn.msgcount + (prev.count if prev else 0)
            topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count,
                                           list(conn.ext.offered_qos_profiles),
                                           conn.digest or self._types.hash(conn.msgtype))
        return topics

    def _open_stream(self) -> None:
        results = [read_mcap_stream(p) for p in self.files]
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
        stored = metadata_topics(self.metadata) if self.metadata is not None else {}
        for name, (msgtype, qos, digest) in stored.items():
            topics[name] = TopicInfo(name, msgtype, 0, qos, digest)
        for r in results:
            for ch in r.channels.values():
                schema = r.schemas.get(ch.schema_id)
                msgtype = schema.name if schema else ""
                if schema is not None:
                    self._types.learn(msgtype, schema.data.decode("utf8", "replace"))
                if ch.topic not in topics:
                    qos = parse_qos(ch.metadata.get("offered_qos_profiles", ""))
                    topics[ch.topic] = TopicInfo(ch.topic, msgtype, 0, qos,
                                                 ch.metadata.get("topic_type_hash", ""))
        counts: dict[str, int] = {}
        for r in results:
            for m in r.messages:
                t = r.channel_topics.get(m.channel_id, "")
                counts[t] = counts.get(t, 0) + 1
        self._topics = {k: v._replace(count=counts.get(k, 0),
                                      type_hash=v.type_hash or self._types.hash(v.msgtype))
                        for k, v in topics.items()}
        times = [m.log_time for r in results for m in r.messages]
        self.message_count = len(times)
        self.start_ns = min(times) if times else 0
        self.end_ns = max(times) if times else 0

    # -- queries
    @property
    def topics(self) -> dict[str, TopicInfo]:
        """topic -> TopicInfo (name, msgtype, count, qos list, type_hash)."""
        return dict(self._topics)

    @property
    def duration_ns(self) -> int:
        """Time between the first and the last message."""
        return self.end_ns - self.start_ns if self.message_count else 0

    def decode(self, msgtype: str, data: bytes) -> object:
        """rosbags message of raw CDR bytes; BagError if they do not decode."""
        try:
            return self._types.store.deserialize_cdr(data, msgtype)
        except SerdeError as err:
            raise BagError(f"a {msgtype} message in {self.path} does not decode: {err}") from err
        except KeyError as err:     # the type, or one it uses, has no (parsable) definition
            raise BagError(f"a {msgtype} message in {self.path} cannot be decoded: no "
                           f"definition of {err} (read it with decode=False)") from err

    def messages(self, topics: str | Iterable[str] | None = None, *,
                 decode: bool = True) -> Iterator[BagMessage]:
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

        def make(topic: str, log_time: int, data: bytes | memoryview) -> BagMessage:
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

    def close(self) -> None:
        """Release the open files."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        self._stream = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_bag(path: str | os.PathLike[str], topics: str | Iterable[str] | None = None, *,
             decode: bool = True, strict: bool = False) -> Iterator[BagMessage]:
    """Iterate a bag's messages in log-time order (errors about the bag raise at once)."""
    reader = BagReader(path, strict=strict)

    def gen() -> Iterator[BagMessage]:
        try:
            yield from reader.messages(topics, decode=decode)
        finally:
            reader.close()

    return gen()


def bag_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Summary like `ros2 bag info`: topics (type, count, qos), counts, times, truncation."""
    with BagReader(path) as r:
        return {"path": str(r.path), "files": [str(p) for p in r.files],
                "message_count": r.message_count, "start_ns": r.start_ns, "end_ns": r.end_ns,
                "duration_ns": r.duration_ns, "truncated": r.truncated, "problem": r.problem,
                "warnings": list(r.warnings),
                "topics": {k: {"type": v.msgtype, "count": v.count, "type_hash": v.type_hash,
                               "qos": dump_qos_v9(list(v.qos))} for k, v in r.topics.items()},
                "state": ((r.metadata or {}).get("custom_data") or {}).get(STATE_KEY)}
