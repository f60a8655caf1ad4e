"""Recovery of bags killed or cut short: `ros2 bag reindex` plus the missing index and footer."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from orthocal_ros.errors import BagError

from .metadata import STATE_KEY
from .reader import BagReader
from .typesys import check_msgtype
from .writer import write_bag

RECOVERY_KEY = "orthocal.recovery"       # custom_data: what the damaged bag had lost
RECOVERY_NOTE_LENGTH = 500


def recover_bag(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None
                ) -> Path:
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
            check_msgtype(t.msgtype)
        messages = [(m.topic, m.log_time_ns, m.data) for m in reader.messages(decode=False)]
        custom = dict((reader.metadata or {}).get("custom_data") or {})
        custom[STATE_KEY] = "recovered" if reader.truncated else "complete"
        if reader.truncated:
            custom[RECOVERY_KEY] = (reader.problem or "")[:RECOVERY_NOTE_LENGTH]
        old_files = list(reader.files)
        truncated = reader.truncated
    finally:
        reader.close()
    if output is not None:
        dest = Path(output)
        if dest.exists():
            raise BagError(f"{dest} exists; recover_bag() does not overwrite")
        dest.mkdir(parents=True)
        write_bag(dest, topics, messages, custom)
        return dest
    dest = reader.path
    suffix = ".truncated" if truncated else ".orig"
    target = dest / f"{dest.name}_0.mcap"
    for p in old_files:                 # keep the originals: copy the one about to be replaced
        if p == target:
            shutil.copy2(p, p.with_name(p.name + suffix))
    write_bag(dest, topics, messages, custom)
    for p in old_files:
        if p != target:
            os.replace(p, p.with_name(p.name + suffix))
    return dest
