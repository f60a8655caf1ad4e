"""Recovery of bags killed, cut short or damaged: `ros2 bag reindex` plus the lost index.

    orthocal recover BAG [--out DIR]

Everything readable is kept (whole records before a cut, every chunk whose CRC holds around
a damaged one); what was lost is written into the new bag's custom_data and printed.
"""
from __future__ import annotations

import argparse
import errno
import os
import shutil
import sys
from pathlib import Path
from typing import NamedTuple

from ..errors import BagError

from .metadata import STATE_KEY
from .reader import BagReader
from .typesys import check_msgtype
from .writer import write_bag

RECOVERY_KEY = "orthocal.recovery"       # custom_data: what the damaged bag had lost
RECOVERY_NOTE_LENGTH = 500


class Recovery(NamedTuple):
    """What recover() wrote: the bag folder, messages kept per topic, what was lost."""
    path: Path
    counts: dict[str, int]
    lost: str | None                     # None: the bag was complete
    skipped_chunks: int
    skipped_messages: int
    kept_original: Path | None           # the damaged data file, kept beside the new one


def recover(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None
            ) -> Recovery:
    """Rewrite a bag killed, cut short or damaged into a complete one; says what was kept.

    In place (output None): every readable message is kept, the damaged data file is renamed
    to *.mcap.truncated (cut) or *.mcap.damaged (chunks skipped) beside the new NAME_0.mcap
    and metadata.yaml. With `output`, a new bag folder is written and the original is left
    untouched. A complete bag is left as is (in place) or copied. Failing to write (a full
    disk) raises BagError and leaves neither a partial file nor an empty output folder.
    """
    reader = BagReader(path)
    try:
        if reader.path.is_file():
            raise BagError(f"{reader.path}: recover wants the bag folder, not one file")
        topics = {k: v for k, v in reader.topics.items() if v.msgtype}
        for t in topics.values():
            check_msgtype(t.msgtype)
        lost = reader.problem if reader.truncated else None
        skipped = (reader.skipped_chunks, reader.skipped_messages)
        if lost is None and reader.metadata is not None and output is None:
            return Recovery(reader.path, {k: v.count for k, v in topics.items()}, None,
                            0, 0, None)
        messages = [(m.topic, m.log_time_ns, m.data) for m in reader.messages(decode=False)]
        custom = dict((reader.metadata or {}).get("custom_data") or {})
        custom[STATE_KEY] = "recovered" if lost else "complete"
        if lost:
            custom[RECOVERY_KEY] = lost[:RECOVERY_NOTE_LENGTH]
        old_files = list(reader.files)
    finally:
        reader.close()
    if output is not None:
        dest = Path(output)
        if dest.exists():
            raise BagError(f"{dest} exists; recover does not overwrite: name a new folder")
        try:
            dest.mkdir(parents=True)
        except OSError as err:
            raise BagError(f"cannot create {dest}: {err}") from err
        try:
            counts = write_bag(dest, topics, messages, custom)
        except BagError:
            shutil.rmtree(dest, ignore_errors=True)
            raise
        return Recovery(dest, counts, lost, *skipped, None)
    dest = reader.path
    suffix = ".damaged" if skipped[0] else ".truncated" if lost else ".orig"
    target = dest / f"{dest.name}_0.mcap"
    kept = target.with_name(target.name + suffix)
    for p in old_files:                 # keep the originals: copy the one about to be replaced
        if p == target:
            try:
                shutil.copy2(p, kept)
            except OSError as err:
                kept.unlink(missing_ok=True)
                raise BagError(f"cannot keep a copy of {p} as {kept.name} before recovering "
                               f"({err}); {_advice(err)}") from err
    counts = write_bag(dest, topics, messages, custom)
    for p in old_files:
        if p != target:
            os.replace(p, p.with_name(p.name + suffix))
    return Recovery(dest, counts, lost, *skipped, kept if target in old_files else None)


def _advice(err: OSError) -> str:
    """What to do when the bag folder cannot take the recovered files."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return "free disk space and run recover again"
    return "recover into a new folder instead: orthocal recover BAG --out DIR"


def recover_bag(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None
                ) -> Path:
    """recover()'s bag folder (see there)."""
    return recover(path, output).path


def main(argv: list[str] | None = None) -> int:
    """`orthocal recover BAG [--out DIR]`: exit 0 when a complete bag was written."""
    ap = argparse.ArgumentParser(prog="orthocal recover",
                                 description="Rewrite a killed, cut or damaged bag into a "
                                             "complete one, keeping every readable message.")
    ap.add_argument("bag", help="bag folder (metadata.yaml + NAME_0.mcap)")
    ap.add_argument("--out", metavar="DIR",
                    help="write the recovered bag here (default: in place, original kept)")
    a = ap.parse_args(argv)
    try:
        r = recover(a.bag, a.out)
    except BagError as err:
        print(f"orthocal recover: {err}", file=sys.stderr)
        return 1
    total = sum(r.counts.values())
    if r.lost is None and a.out is None:
        print(f"{r.path}: complete, {total} messages; nothing to recover")
        return 0
    print(f"{r.path}: recovered {total} messages on {len(r.counts)} topics")
    for topic, n in sorted(r.counts.items()):
        print(f"  {topic}: {n}")
    if r.lost:
        chunks = (f"{r.skipped_chunks} damaged chunk(s), {r.skipped_messages} messages; "
                  if r.skipped_chunks else "")
        print(f"lost: {chunks}{r.lost}")
    if r.kept_original is not None:
        print(f"original kept as {r.kept_original}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
