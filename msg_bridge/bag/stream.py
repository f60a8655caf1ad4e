"""Record-by-record reading of MCAP files that may lack their summary and footer.

A recorder killed before close() leaves an unchunked journal without footer; a file cut
short may end inside a chunk. mcap's StreamReader reads front to back; everything up to
the first record that is not whole is kept and the rest is described in `problem`.
"""
from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import NamedTuple

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from zstandard import ZstdError

from orthocal_ros.errors import BagError

from .metadata import MCAP_MAGIC

FOOTER_LENGTH = 29 + 8              # footer record (opcode, length, 2 offsets, crc) + magic
FOOTER_OPCODE = b"\x02"

# What mcap's StreamReader raises on a record that is cut or damaged: EndOfFile,
# RecordLengthLimitExceeded, UnsupportedCompressionError (McapError); CRCValidationError and
# UnicodeDecodeError (ValueError); struct.error on a short field; lz4's RuntimeError and
# zstandard's ZstdError on a damaged compressed chunk.
DAMAGED_RECORD_ERRORS = (McapError, ValueError, struct.error, RuntimeError, ZstdError)


class StreamResult(NamedTuple):
    """What one MCAP file holds up to its first damaged record."""
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    channel_topics: dict[int, str]
    messages: list[Message]         # in file order
    complete: bool                  # reached the footer
    problem: str | None


def read_mcap_stream(path: Path) -> StreamResult:
    """Read an MCAP front to back, keeping every whole record before the first damaged one."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    complete, problem = False, None
    try:
        f = open(path, "rb")
    except OSError as err:
        raise BagError(f"cannot open {path}: {err}") from err
    with f:
        size = os.fstat(f.fileno()).st_size
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f"{path} is not an MCAP file (bad magic); is it a bag's data file?")
        f.seek(0)
        good_end = len(MCAP_MAGIC)
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                good_end = f.tell()
                if isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Footer):
                    complete = True
        except DAMAGED_RECORD_ERRORS as err:
            problem = _damage(path, err, complete, good_end, size, len(messages))
    if not complete and problem is None:
        problem = f"{path.name} has no footer after {len(messages)} messages"
    topics = {cid: ch.topic for cid, ch in channels.items()}
    return StreamResult(schemas, channels, topics, messages, complete, problem)


def _damage(path: Path, err: Exception, complete: bool, good_end: int, size: int,
            n_messages: int) -> str | None:
    """Say what a read that stopped at `err` lost (None: nothing of the bag was lost)."""
    if complete:
        return None     # bytes after the footer: ignored, as every MCAP reader does
    if good_end >= size:
        return (f"{path.name} stops after {n_messages} messages without an index or footer: "
                "the recorder was killed before close()")
    detail = f": {err}" if str(err) else ""
    return (f"{path.name}: {n_messages} whole messages, then {size - good_end} bytes from "
            f"offset {good_end} that are not a whole record ({type(err).__name__}{detail}): "
            "killed mid-write or cut short")


def has_footer(path: Path) -> bool:
    """True when the file ends with a footer record and the closing MCAP magic."""
    try:
        size = path.stat().st_size
        if size < len(MCAP_MAGIC) + FOOTER_LENGTH:
            return False
        with open(path, "rb") as f:
            f.seek(size - FOOTER_LENGTH)
            tail = f.read(FOOTER_LENGTH)
    except OSError:
        return False        # unreadable: the caller's stream read reports why
    return tail[:1] == FOOTER_OPCODE and tail[-len(MCAP_MAGIC):] == MCAP_MAGIC
