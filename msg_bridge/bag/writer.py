"""Complete bags: an indexed MCAP data file written with mcap's Writer, and metadata.yaml.

The data file has rosbag2 Jazzy's layout: profile ros2, one ros2msg schema per type, one cdr
channel per topic whose metadata holds offered_qos_profiles and topic_type_hash (where
Jazzy's mcap plugin reads a topic's QoS and type_description_hash from the data file),
uncompressed 32 KiB chunks with message indexes, a rosbag2 metadata record, then summary and
footer; right after the header an `orthocal.bag` metadata record names the file and its run
(metadata.identity_record), which a reader compares with metadata.yaml (consistency.py).
The rosbag2 metadata record is what Jazzy's plugin writes (rosbag2_storage_mcap,
MCAPStorage::update_metadata): name `rosbag2`, one key `serialized_metadata`, the YAML of the
bag's metadata (ros_distro jazzy inside). A separate `ROS_DISTRO` key is what Humble and Iron
wrote; Jazzy reads it only as a fallback for those bags, so it is not written here.

Every chunk carries its CRC, and the data section and the summary theirs, so a reader finds
a flipped byte or an edited value and skips just that chunk; a bag cut short loses the chunk
it was cut in: about one second of a run (measured ~26-37 kB/s: 100 Hz joint_states, 30-60 Hz
board_pose, statuses). rosbags' Writer cannot store the type hash in the channel or write any
ros_distro but 'rosbags', so mcap's public Writer writes it.
"""
from __future__ import annotations

import os
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import CompressionType, Writer

from ..errors import BagError

from .metadata import (IDENTITY_RECORD, TopicInfo, bag_information, dump_yaml, identity_record,
                       qos_text, write_metadata)
from .typesys import message_definition

CHUNK_SIZE = 32 * 1024     # ~1 s of a run; Jazzy's mcap plugin reads any size (default 768 KiB)
# the writer keeps one index entry per chunk until the summary (~0.6 kB each): a bag of more
# than this many CHUNK_SIZE chunks gets bigger chunks, so finalising any bag stays ~10 MB
MAX_CHUNKS = 16384


def chunk_size_for(data_bytes: int) -> int:
    """The chunk size of a bag of about `data_bytes` of messages: CHUNK_SIZE, or larger so
    that it has at most MAX_CHUNKS chunks."""
    return max(CHUNK_SIZE, -(-int(data_bytes) // MAX_CHUNKS))
LIBRARY = "orthocal msg_bridge"

# (topic, log time ns, raw CDR bytes)
RawMessage = tuple[str, int, bytes]


def register_topics(writer: Writer, topics: Mapping[str, TopicInfo]) -> dict[str, int]:
    """One schema per message type and one cdr channel per topic; topic -> channel id."""
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    for t in topics.values():
        if t.msgtype not in schemas:
            schemas[t.msgtype] = writer.register_schema(
                name=t.msgtype, encoding="ros2msg", data=message_definition(t.msgtype).encode())
        channels[t.name] = writer.register_channel(
            topic=t.name, message_encoding="cdr", schema_id=schemas[t.msgtype],
            metadata={"offered_qos_profiles": qos_text(t.qos), "topic_type_hash": t.type_hash})
    return channels


def write_mcap(stream: BinaryIO, name: str, topics: Mapping[str, TopicInfo],
               messages: Iterable[RawMessage], custom_data: Mapping[str, str],
               chunk_size: int = CHUNK_SIZE) -> dict[str, Any]:
    """Write bag `name`'s indexed data file to `stream`; returns its bag information.

    The returned mapping is what metadata.yaml holds (the file embeds the same).
    """
    writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.NONE,
                    enable_crcs=True, enable_data_crcs=True)
    writer.start(profile="ros2", library=LIBRARY)
    writer.add_metadata(IDENTITY_RECORD, identity_record(f"{name}_0.mcap", custom_data))
    channels = register_topics(writer, topics)
    counts = {t: 0 for t in topics}
    start, end = 2**63 - 1, 0
    for topic, log_time, data in messages:
        writer.add_message(channel_id=channels[topic], log_time=log_time, data=data,
                           publish_time=log_time)
        counts[topic] += 1
        start, end = min(start, log_time), max(end, log_time)
    information = bag_information(name, topics, counts, start, end, custom_data)
    writer.flush()                  # the last chunk first: the metadata record follows it
    writer.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(information).strip()})
    writer.finish()
    return information


def write_bag(bag_dir: Path, topics: Mapping[str, TopicInfo], messages: Iterable[RawMessage],
              custom_data: Mapping[str, str], chunk_size: int = CHUNK_SIZE) -> dict[str, int]:
    """Write a complete bag from `messages` and swap it into `bag_dir`; per-topic counts.

    NAME_0.mcap and metadata.yaml are written and fsynced in a hidden sibling folder first,
    then moved in with os.replace, so a crash here leaves the previous files in place.
    """
    name = bag_dir.name
    staging = bag_dir / f".{name}.finalize"
    data_file = f"{name}_0.mcap"
    try:
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir()
        with open(staging / data_file, "xb") as f:
            information = write_mcap(f, name, topics, messages, custom_data, chunk_size)
            f.flush()
            os.fsync(f.fileno())
        write_metadata(staging / "metadata.yaml", information, fsync=True)
        os.replace(staging / data_file, bag_dir / data_file)
        os.replace(staging / "metadata.yaml", bag_dir / "metadata.yaml")
    except OSError as err:
        raise BagError(f"could not write bag {bag_dir}: {err}") from err
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {e["topic_metadata"]["name"]: e["message_count"]
            for e in information["topics_with_message_count"]}
