"""Reading bags with integrity: CRCs checked, damaged chunks and undecodable messages counted.

Every data file is read with mcap's records (stream.read_mcap), not rosbags' Reader, which
checks no CRC: a chunk whose CRC fails is skipped with a warning that counts what it held.
"""
from __future__ import annotations

import heapq
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.serde import SerdeError

from ..errors import BagError

from .consistency import Consistency, compare
from .metadata import STATE_KEY, TopicInfo, load_metadata, metadata_topics
from .stream import StreamResult, read_mcap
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

    A complete bag is read through its chunk index with every chunk CRC checked: a damaged
    chunk is skipped (`skipped_chunks`, `skipped_messages`) and the rest is read. A bag whose
    data file has no footer (killed recorder, cut file) is read front to back up to the last
    whole record. Either way `truncated` is then True and `problem` and `warnings` say what
    was lost, unless strict=True, which raises BagError instead. messages(skip_undecodable=
    True) skips a message that does not decode and counts it in `undecodable` (and
    `warnings`). A type definition stored in the bag that does not parse is listed in
    `warnings`: that topic's messages are then read undecoded only. A data file whose
    chunks or summary carry no CRC (an older writer's, a recorder's journal) is read, and
    `unchecked` says that an edit in it cannot be detected. Anything that is not a readable
    bag raises BagError.

    A bag folder's metadata.yaml and data file(s) must agree (consistency.py: file names,
    topics, counts, time range, run name and id): else BagError naming every mismatch, or,
    with trust_data_file=True, the data file is read as it is (its topics, its custom_data)
    and `disagreement` says what metadata.yaml claimed. `consistency.notes` says what could
    not be compared.
    """

    def __init__(self, path: str | os.PathLike[str], *, strict: bool = False,
                 trust_data_file: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
        self.trust_data_file = trust_data_file
        self.consistency = Consistency((), ("no metadata.yaml: nothing to compare the data "
                                            "file with",), {})
        self.disagreement: str | None = None
        self.metadata: dict[str, Any] | None = None
        self.truncated = False
        self.problem: str | None = None
        self.warnings: list[str] = []
        self.message_count = 0
        self.start_ns = self.end_ns = 0
        self.skipped_chunks = self.skipped_messages = 0
        self.crc_checked = False
        self.unchecked: str | None = None               # why an edit would go unnoticed
        self.undecodable: dict[str, int] = {}
        self.lost_ranges: list[tuple[int, int]] = []     # log times (ns) of what was skipped
        self._damage: list[str] = []
        self._stream: list[StreamResult] = []
        self._topics: dict[str, TopicInfo] = {}
        if not self.path.exists():
            raise BagError(f"no bag at {self.path}")
        self.files = self._resolve()
        self._types = BagTypes()
        self._open()
        self.warnings = self._damage + list(self._types.problems)
        if self._types.problems:
            self.problem = "; ".join(filter(None, [self.problem, *self._types.problems]))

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
        results = [read_mcap(p) for p in self.files]
        problems = [r.problem for r in results if r.problem]
        self.truncated = any(not r.complete or r.problem for r in results)
        self.problem = "; ".join(problems) or None
        self.skipped_chunks = sum(r.skipped_chunks for r in results)
        self.skipped_messages = sum(r.skipped_messages for r in results)
        self.crc_checked = any(r.crc_checked for r in results)
        self.unchecked = _unchecked(self.path, self.files, results)
        self.lost_ranges = sorted(x for r in results for x in r.lost_ranges)
        if self.skipped_chunks:
            self._damage.append(f"{self.skipped_chunks} damaged chunk(s) skipped "
                                f"({self.skipped_messages} messages lost): {self.problem}")
        if self.truncated and self.strict:
            what = "damaged" if self.skipped_chunks else "truncated"
            raise BagError(f"bag {self.path} is {what}: {self.problem}. "
                           "Run `orthocal recover BAG` to rewrite what is readable as a "
                           "complete bag")
        self._stream = results
        if self.metadata is not None:
            self._check_consistency(results)
        topics = {}
        stored = (metadata_topics(self.metadata)
                  if self.metadata is not None and self.disagreement is None else {})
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

    def _check_consistency(self, results: list[StreamResult]) -> None:
        self.consistency = compare(self.metadata, self.files, results)
        if not self.consistency.mismatches:
            return
        text = f"metadata.yaml and the data file disagree: {self.consistency.text()}"
        if not self.trust_data_file:
            raise BagError(f"bag {self.path} refused: {text}. Is the data file another bag's? "
                           "To read the data file as it is: --trust-data-file")
        self.disagreement = f"{text} (read as the data file says: --trust-data-file)"

    # -- queries
    @property
    def custom_data(self) -> dict[str, str]:
        """metadata.yaml's custom_data, or the data file's own when it was trusted over a
        disagreeing metadata.yaml."""
        if self.disagreement is not None:
            return dict(self.consistency.data_custom_data)
        return {str(k): str(v) for k, v in ((self.metadata or {}).get("custom_data")
                                             or {}).items()}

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

    def messages(self, topics: str | Iterable[str] | None = None, *, decode: bool = True,
                 skip_undecodable: bool = False) -> Iterator[BagMessage]:
        """(topic, msgtype, log_time_ns, raw bytes, decoded msg or None) in log-time order.

        A message that does not decode raises BagError, or with skip_undecodable is left out,
        counted in `undecodable` and `lost_ranges` and described in `warnings` once the
        iteration ends.
        """
        wanted = None
        if topics is not None:
            wanted = {t if t.startswith("/") else "/" + t for t in
                      ([topics] if isinstance(topics, str) else topics)}
            unknown = wanted - set(self._topics)
            if unknown:
                raise BagError(f"bag {self.path} has no topic(s) {sorted(unknown)}; "
                               f"it has {sorted(self._topics)}")
        types = {k: v.msgtype for k, v in self._topics.items()}

        per_file = []
        for r in self._stream:
            items = [(m.log_time, i, r.channel_topics[m.channel_id], m.data)
                     for i, m in enumerate(r.messages)
                     if m.channel_id in r.channel_topics
                     and (wanted is None or r.channel_topics[m.channel_id] in wanted)]
            items.sort(key=lambda x: (x[0], x[1]))
            per_file.append(items)
        first_error: dict[str, str] = {}
        try:
            for log_time, _, topic, data in heapq.merge(*per_file, key=lambda x: (x[0], x[1])):
                data = bytes(data)
                msg = None
                if decode:
                    try:
                        msg = self.decode(types[topic], data)
                    except BagError as err:
                        if not skip_undecodable:
                            raise
                        self.undecodable[topic] = self.undecodable.get(topic, 0) + 1
                        self.lost_ranges.append((log_time, log_time))
                        first_error.setdefault(topic, str(err))
                        continue
                yield BagMessage(topic, types[topic], log_time, data, msg)
        finally:
            for topic, err in first_error.items():
                self.warnings.append(f"{self.undecodable[topic]} {topic} message(s) skipped: "
                                     f"they do not decode (first: {err})")

    __iter__ = messages

    def close(self) -> None:
        """Release the open files."""
        self._stream = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _unchecked(bag: Path, files: list[Path], results: list[StreamResult]) -> str | None:
    """The sentence saying which data files hold messages no CRC covers (None: every one is
    covered); with no CRC a flipped byte or an edited value reads as data."""
    parts = []
    for p, r in zip(files, results):
        lacks = [w for w, ok in (("chunk", r.crc_checked), ("summary", r.summary_crc)) if not ok]
        if r.messages and lacks:
            parts.append(f"{p.name} (no {' or '.join(lacks)} CRC)")
    if not parts:
        return None
    return (f"bag {bag} carries no CRC: {', '.join(parts)}; an edit in it cannot be detected "
            "(`orthocal recover BAG --out NEW` rewrites it with CRCs)")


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


def check_consistency(path: str | os.PathLike[str]) -> Consistency:
    """How a bag folder's metadata.yaml and data file(s) agree (consistency.py), without
    refusing: `mismatches` empty when they agree."""
    with BagReader(path, trust_data_file=True) as r:
        return r.consistency


def bag_info(path: str | os.PathLike[str], *, trust_data_file: bool = False) -> dict[str, Any]:
    """Summary like `ros2 bag info`: topics (type, count, qos), counts, times, truncation."""
    with BagReader(path, trust_data_file=trust_data_file) as r:
        return {"path": str(r.path), "files": [str(p) for p in r.files],
                "message_count": r.message_count, "start_ns": r.start_ns, "end_ns": r.end_ns,
                "duration_ns": r.duration_ns, "truncated": r.truncated, "problem": r.problem,
                "warnings": list(r.warnings), "skipped_chunks": r.skipped_chunks,
                "skipped_messages": r.skipped_messages, "crc_checked": r.crc_checked,
                "topics": {k: {"type": v.msgtype, "count": v.count, "type_hash": v.type_hash,
                               "qos": dump_qos_v9(list(v.qos))} for k, v in r.topics.items()},
                "state": r.custom_data.get(STATE_KEY), "disagreement": r.disagreement,
                "notes": list(r.consistency.notes)}
