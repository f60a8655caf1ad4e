"""Recovery of bags killed, cut short or damaged: `ros2 bag reindex` plus the lost index.

    orthocal recover BAG [--out DIR] [--trust-data-file]

Everything readable is kept (whole records before a cut, every chunk whose CRC holds around
a damaged one); what was lost is written into the new bag's custom_data and printed. A bag
whose metadata.yaml disagrees with its data file is refused (consistency.py), or with
--trust-data-file rewritten from the data file alone (its topics, run name and id), the
disagreeing metadata.yaml kept as metadata.yaml.orig: the result is self-consistent.
"""
from __future__ import annotations

import argparse
import errno
import os
import shutil
import sys
from pathlib import Path
from typing import Callable, Iterator, NamedTuple

from ..errors import BagError

from .metadata import STATE_KEY
from .reader import BagReader
from .typesys import check_msgtype
from .writer import RawMessage, write_bag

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
    disagreement: str | None = None      # what metadata.yaml claimed that the file did not


def recover(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None,
            progress: Callable[[int, int], None] | None = None, *,
            trust_data_file: bool = False) -> Recovery:
    """Rewrite a bag killed, cut short or damaged into a complete one; says what was kept.

    In place (output None): every readable message is kept, the damaged data file is renamed
    to *.mcap.truncated (cut) or *.mcap.damaged (chunks skipped) beside the new NAME_0.mcap
    and metadata.yaml. With `output`, a new bag folder is written and the original is left
    untouched. A complete bag is left as is (in place) or copied. Failing to write (a full
    disk) raises BagError and leaves neither a partial file nor an empty output folder.
    progress(done, total), if given, follows the work: each message read, then each written
    (total: twice the messages). A metadata.yaml that disagrees with the data file raises
    BagError, unless trust_data_file: the bag is then rewritten from the data file alone.
    """
    reader = BagReader(path, trust_data_file=trust_data_file)
    disagreement = reader.disagreement
    try:
        if reader.path.is_file():
            raise BagError(f"{reader.path}: recover wants the bag folder, not one file")
        topics = {k: v for k, v in reader.topics.items() if v.msgtype}
        for t in topics.values():
            check_msgtype(t.msgtype)
        lost = reader.problem if reader.truncated else None
        skipped = (reader.skipped_chunks, reader.skipped_messages)
        if (lost is None and reader.metadata is not None and output is None
                and disagreement is None):
            return Recovery(reader.path, {k: v.count for k, v in topics.items()}, None,
                            0, 0, None)
        messages = []
        total = 2 * reader.message_count
        for m in reader.messages(decode=False):
            messages.append((m.topic, m.log_time_ns, m.data))
            if progress is not None:
                progress(len(messages), total)
        if progress is not None:
            messages = _counted(messages, progress)
        custom = reader.custom_data      # the data file's own when it was trusted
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
        return Recovery(dest, counts, lost, *skipped, None, disagreement)
    dest = reader.path
    suffix = ".damaged" if skipped[0] else ".truncated" if lost else ".orig"
    target = dest / f"{dest.name}_0.mcap"
    kept = target.with_name(target.name + suffix)
    for p in old_files:                 # keep the originals: copy the one about to be replaced
        if p == target:
            _keep(p, kept)
    if disagreement is not None:        # keep what metadata.yaml claimed, for the record
        _keep(dest / "metadata.yaml", dest / "metadata.yaml.orig")
    counts = write_bag(dest, topics, messages, custom)
    for p in old_files:
        if p != target:
            os.replace(p, p.with_name(p.name + suffix))
    return Recovery(dest, counts, lost, *skipped, kept if target in old_files else None,
                    disagreement)


def _keep(path: Path, copy: Path) -> None:
    try:
        shutil.copy2(path, copy)
    except OSError as err:
        copy.unlink(missing_ok=True)
        raise BagError(f"cannot keep a copy of {path} as {copy.name} before recovering ({err}); "
                       f"{_advice(err)}") from err


def _counted(messages: list[RawMessage], progress: Callable[[int, int], None]
             ) -> Iterator[RawMessage]:
    """The messages, calling progress as each is taken (the writing half of recover's)."""
    n = len(messages)
    for k, m in enumerate(messages, 1):
        yield m
        progress(n + k, 2 * n)


def _advice(err: OSError) -> str:
    """What to do when the bag folder cannot take the recovered files."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return "free disk space and run recover again"
    return "recover into a new folder instead: orthocal recover BAG --out DIR"


def recover_bag(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None
                ) -> Path:
    """recover()'s bag folder (see there)."""
    return recover(path, output).path


def main(argv: list[str] | None = None,
         progress: Callable[[int, int], None] | None = None) -> int:
    """`orthocal recover BAG [--out DIR] [--trust-data-file]`: exit 0 when a complete,
    self-consistent bag was written (or was there); progress as recover()'s (the orthocal
    command shows it for a large bag)."""
    ap = argparse.ArgumentParser(prog="orthocal recover",
                                 description="Rewrite a killed, cut or damaged bag into a "
                                             "complete one, keeping every readable message.")
    ap.add_argument("bag", help="bag folder (metadata.yaml + NAME_0.mcap)")
    ap.add_argument("--out", metavar="DIR",
                    help="write the recovered bag here (default: in place, original kept)")
    ap.add_argument("--trust-data-file", action="store_true",
                    help="when metadata.yaml disagrees with the data file, rewrite the bag "
                         "from the data file (default: refuse)")
    a = ap.parse_args(argv)
    try:
        r = recover(a.bag, a.out, progress, trust_data_file=a.trust_data_file)
    except BagError as err:
        print(f"orthocal recover: {err}", file=sys.stderr)
        return 1
    total = sum(r.counts.values())
    if r.disagreement is not None:
        print(f"orthocal recover: warning: {r.disagreement}; metadata rewritten from the data "
              "file" + (" (the old one kept as metadata.yaml.orig)" if a.out is None else ""),
              file=sys.stderr)
    if r.lost is None and a.out is None and r.disagreement is None:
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
