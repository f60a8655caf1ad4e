"""rosbag2 bags in MCAP storage, on rosbags' Jazzy typestore: crash-safe recording and reading.

Layout (what Jazzy's `ros2 bag info` / `ros2 bag play` read): a directory NAME/ holding
metadata.yaml (version 9, storage_identifier mcap, per-topic offered_qos_profiles as a YAML list
and type_description_hash RIHS01_..., ros_distro jazzy) and NAME_0.mcap (profile ros2, one
schema + one cdr channel per topic, log times in ns).

Modules, split as rosbags splits its own rosbag2 package:
  metadata  metadata.yaml's layout, TopicInfo, constants;
  typesys   the Jazzy typestore, RIHS01 hashes, types a bag defines itself;
  recorder  BagRecorder: crash-safe journal while recording, complete bag on close();
  writer    the complete, indexed bag (mcap's Writer) swapped in atomically;
  stream    reading MCAP files with integrity: through the index, CRCs checked, or front
            to back when there is no footer;
  consistency  metadata.yaml against the data file: a swapped or edited file is refused;
  reader    BagReader, read_bag, bag_info, check_consistency;
  recovery  recover_bag, recover, `orthocal recover`.

Final bags carry chunk, data-section and summary CRCs in ~1 s (32 KiB) chunks. A chunk whose
CRC fails is skipped and counted (`skipped_chunks`, `skipped_messages`, `warnings`); a bag
killed before close() (a journal without summary/footer) or cut short is read up to its last
whole record (or chunk). Either way BagReader flags `truncated` and says what was lost in
`problem`; `strict=True` turns that into BagError. `recover_bag()` rewrites such a bag into a
complete one (the equivalent of `ros2 bag reindex`, plus the missing index and footer); the
damaged file is kept next to it as *.mcap.truncated (cut) or *.mcap.damaged (chunks lost).
Missing, empty, non-MCAP or unreadable bags raise BagError saying what is wrong.
"""
from .metadata import MCAP_MAGIC, METADATA_VERSION, ROS_DISTRO, STATE_KEY, TopicInfo
from .consistency import Consistency
from .reader import BagMessage, BagReader, bag_info, check_consistency, read_bag
from .recorder import BagRecorder
from .recovery import recover_bag
from .typesys import type_hash, typestore

__all__ = ["MCAP_MAGIC", "METADATA_VERSION", "ROS_DISTRO", "STATE_KEY", "BagMessage",
           "BagReader", "BagRecorder", "Consistency", "TopicInfo", "bag_info",
           "check_consistency", "read_bag", "recover_bag", "type_hash", "typestore"]
