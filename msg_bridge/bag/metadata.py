"""metadata.yaml in rosbag2 Jazzy's layout (version 9), written and read with ruamel.yaml.

`ros2 bag info` reads only this file, so its keys, their order and the value types are the
ones rosbag2 Jazzy's YAML decoder (yaml.hpp, v9) reads: per-topic offered_qos_profiles as a
YAML list, type_description_hash RIHS01_..., custom_data, ros_distro jazzy.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from io import StringIO
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from ..errors import BagError

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS_DISTRO = "jazzy"
METADATA_VERSION = 9
STATE_KEY = "orthocal.bag_state"          # custom_data: recording | complete | recovered
RUN_KEY = "orthocal.run"                   # custom_data: the run's name (the calibrator's)
RUN_ID_KEY = "orthocal.run_id"             # custom_data: a random id, one per recorded bag
IDENTITY_KEYS = (RUN_KEY, RUN_ID_KEY)      # what metadata.yaml and the data file both record
IDENTITY_RECORD = "orthocal.bag"           # the data file's first MCAP Metadata record
TOP_KEY = "rosbag2_bagfile_information"


class TopicInfo(NamedTuple):
    """One topic of a bag: name, type, message count, recorded offers, RIHS01 hash."""
    name: str
    msgtype: str
    count: int
    qos: list[Qos]
    type_hash: str


def _yaml() -> YAML:
    y = YAML(typ="safe")
    y.default_flow_style = False
    y.width = 4096          # keep RIHS01 hashes on one line
    return y


def dump_yaml(obj: object) -> str:
    """Block-style YAML text, as rosbag2 and rosbags write it."""
    out = StringIO()
    _yaml().dump(obj, out)
    return out.getvalue()


def parse_yaml(text: str) -> object:
    """The data of YAML text (safe types only); raises YAMLError."""
    return _yaml().load(text)


def qos_text(qos: list[Qos]) -> str:
    """offered_qos_profiles as MCAP channel metadata holds it (a YAML list in a string)."""
    return dump_yaml(dump_qos_v9(list(qos))).strip()


def atomic_write(path: Path, text: str, *, fsync: bool = False) -> None:
    """Replace `path` by `text` so that a reader sees the old file or the new, never half."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf8") as f:
            f.write(text)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:                     # a full disk: no half-written .tmp left behind
        tmp.unlink(missing_ok=True)
        raise


def bag_information(name: str, topics: Mapping[str, TopicInfo], counts: Mapping[str, int],
                    start: int, end: int, custom_data: Mapping[str, str]) -> dict[str, Any]:
    """The `rosbag2_bagfile_information` mapping (same keys and order as rosbags writes).

    It is also what the MCAP file embeds as its rosbag2 metadata record. A bag without
    messages starts at 0, as rosbag2 writes it.
    """
    total = sum(counts.values())
    start = start if total else 0
    duration = max(0, end - start) if total else 0
    file_name = f"{name}_0.mcap"
    return {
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
    }


def identity_record(file_name: str, custom_data: Mapping[str, str]) -> dict[str, str]:
    """What a data file records about itself at its start (an MCAP Metadata record, before
    any message, so a journal or a file cut short keeps it): its own file name and the run
    name and id that metadata.yaml's custom_data holds too."""
    return {"file": file_name, **{k: str(custom_data[k]) for k in IDENTITY_KEYS
                                  if k in custom_data}}


def write_metadata(path: Path, information: Mapping[str, Any], *, fsync: bool = False) -> None:
    """Write metadata.yaml (atomically) from a `bag_information` mapping."""
    atomic_write(path, dump_yaml({TOP_KEY: dict(information)}), fsync=fsync)


def load_metadata(path: Path) -> dict[str, Any]:
    """The `rosbag2_bagfile_information` mapping of metadata.yaml; BagError if it is not one."""
    try:
        info = _yaml().load(path.read_text("utf8"))[TOP_KEY]
        list(info["relative_file_paths"])
        info.get("storage_identifier")
    except (YAMLError, OSError, UnicodeDecodeError, KeyError, TypeError, AttributeError) as err:
        raise BagError(f"{path} is not rosbag2 metadata ({type(err).__name__}: {err}); "
                       "delete it and run recover_bag() to rebuild it") from None
    return info


def metadata_topics(information: Mapping[str, Any]) -> dict[str, tuple[str, list[Qos], str]]:
    """topic -> (msg type, offered QoS list, type_description_hash) from metadata.yaml."""
    out = {}
    for entry in information.get("topics_with_message_count") or []:
        tm = entry["topic_metadata"]
        out[tm["name"]] = (tm["type"], parse_qos(tm.get("offered_qos_profiles")),
                           tm.get("type_description_hash", ""))
    return out
