"""Reading MCAP files with integrity: CRCs checked, damaged chunks skipped and counted.

A complete file (footer and a summary whose CRC holds) is read chunk by chunk through its
chunk index: a chunk whose CRC fails, or that does not parse, is skipped and counted (its
message index says how many messages and which times were lost) and the chunks after it are
read. The data section CRC is checked too: a mismatch with every chunk intact means damage
outside the chunks (schemas, message indexes, the metadata record). A file without a usable
footer (a recorder killed before close(), a file cut short) is read front to back with
mcap's StreamReader: every whole record, and every chunk whose CRC holds, before the first
record that is not whole is kept, and the rest is described in `problem`.
"""
from __future__ import annotations

import os
import zlib
from io import BytesIO
from pathlib import Path
from typing import BinaryIO, NamedTuple

from mcap.exceptions import McapError
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
                          MessageIndex, Metadata, MetadataIndex, Schema, Statistics)
from mcap.stream_reader import StreamReader, breakup_chunk

from ..errors import BagError

from .metadata import MCAP_MAGIC
from .records import DAMAGED_RECORD_ERRORS, metadata_at, records_in
from .writer import LIBRARY as FINAL_LIBRARY

FOOTER_LENGTH = 29 + 8              # footer record (opcode, length, 2 offsets, crc) + magic
FOOTER_OPCODE = b"\x02"
DATA_END_LENGTH = 1 + 8 + 4         # data end record: opcode, length, data section crc
CRC_BLOCK = 1 << 20                 # bytes read at a time while checking the data CRC



class StreamResult(NamedTuple):
    """What one MCAP file holds, what was lost and why."""
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    channel_topics: dict[int, str]
    messages: list[Message]         # in file order
    complete: bool                  # the footer was reached / read
    problem: str | None             # everything lost, in one sentence per cause
    skipped_chunks: int = 0         # chunks whose CRC failed or that did not parse
    skipped_messages: int = 0       # messages in them (as their message index counts)
    crc_checked: bool = False       # at least one chunk carried a CRC and it was checked
    lost_ranges: tuple[tuple[int, int], ...] = ()   # log times (ns) of the skipped chunks
    metadata: tuple[tuple[str, dict[str, str]], ...] = ()   # (name, data) Metadata records
    summary_crc: bool = True        # read through an index: its summary carried a CRC


def read_mcap(path: Path) -> StreamResult:
    """Read an MCAP file, through its index when it has a sound one, else front to back."""
    try:
        f = open(path, "rb")
    except OSError as err:
        raise BagError(f"cannot open {path}: {err}") from err
    with f:
        size = os.fstat(f.fileno()).st_size
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f"{path} is not an MCAP file (bad magic); is it a bag's data file?")
        indexed = _read_indexed(f, path, size)
        if indexed is not None:
            return _orphans(indexed, path)
        f.seek(0)
        result = _read_stream(f, path, size)
        if result.complete and result.problem is None and _summary_damaged(f, size):
            result = result._replace(problem=f"{path.name}: its index (summary section) fails "
                                             "its CRC; read record by record instead")
        return _orphans(result, path)


def _orphans(result: StreamResult, path: Path) -> StreamResult:
    """Count the messages whose channel was defined only in a chunk that was lost."""
    orphans = sum(m.channel_id not in result.channels for m in result.messages)
    if not orphans:
        return result
    note = (f"{path.name}: {orphans} messages skipped: their channel was defined in a "
            "damaged or missing chunk")
    return result._replace(
        messages=[m for m in result.messages if m.channel_id in result.channels],
        problem="; ".join(filter(None, [result.problem, note])),
        skipped_messages=result.skipped_messages + orphans)


read_mcap_stream = read_mcap        # the recorder reads its journal with it


# ------------------------------------------------------------------ through the index
def _summary_damaged(f: BinaryIO, size: int) -> bool:
    """True when the file ends with a footer whose summary CRC fails."""
    return _footer(f, size, check_crc=False) is not None and _footer(f, size) is None


def _footer(f: BinaryIO, size: int, check_crc: bool = True) -> Footer | None:
    """The footer when the file ends with one whose summary CRC holds, else None."""
    if size < len(MCAP_MAGIC) + FOOTER_LENGTH:
        return None
    f.seek(size - FOOTER_LENGTH)
    tail = f.read(FOOTER_LENGTH)
    if tail[:1] != FOOTER_OPCODE or tail[-len(MCAP_MAGIC):] != MCAP_MAGIC:
        return None
    try:
        footer = next(iter(StreamReader(BytesIO(tail), skip_magic=True).records))
    except DAMAGED_RECORD_ERRORS:
        return None
    if not isinstance(footer, Footer) or footer.summary_start >= size:
        return None
    if check_crc and footer.summary_crc != 0:
        start = footer.summary_start or size - FOOTER_LENGTH
        f.seek(start)
        summary = f.read(size - len(MCAP_MAGIC) - 4 - start)
        if zlib.crc32(summary) != footer.summary_crc:
            return None     # the index itself is damaged: read record by record
    return footer


def _read_indexed(f: BinaryIO, path: Path, size: int) -> StreamResult | None:
    """Read chunk by chunk through a sound summary; None when there is none to use."""
    footer = _footer(f, size)
    if footer is None or footer.summary_start == 0:
        return None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    chunk_indexes: list[ChunkIndex] = []
    metadata_indexes: list[MetadataIndex] = []
    stats = None
    f.seek(footer.summary_start)
    try:
        for record in StreamReader(f, skip_magic=True).records:
            if isinstance(record, MetadataIndex):
                metadata_indexes.append(record)
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, ChunkIndex):
                chunk_indexes.append(record)
            elif isinstance(record, Statistics):
                stats = record
            elif isinstance(record, Footer):
                break
    except DAMAGED_RECORD_ERRORS:
        return None
    if stats is None or (stats.message_count and not chunk_indexes):
        return None         # unchunked (a closed journal): its messages are not indexed
    messages: list[Message] = []
    lost: list[str] = []
    skipped = skipped_msgs = 0
    crc_checked = False
    ranges: list[tuple[int, int]] = []
    for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
        try:
            chunk = _chunk_at(f, ci)
            crc_checked |= chunk.uncompressed_crc != 0
            records = breakup_chunk(chunk, validate_crc=True)
        except DAMAGED_RECORD_ERRORS as err:
            skipped += 1
            ranges.append((ci.message_start_time, ci.message_end_time))
            n = _indexed_count(f, ci)
            skipped_msgs += n or 0
            lost.append(f"chunk at offset {ci.chunk_start_offset} "
                        f"({'?' if n is None else n} messages, log time "
                        f"{ci.message_start_time}..{ci.message_end_time} ns, "
                        f"{(ci.message_end_time - ci.message_start_time) * 1e-9:.2f} s) "
                        f"skipped: {_err_text(err)}")
            continue
        _sort_records(records, messages, channels, schemas)
    if not skipped and stats.message_count != len(messages):
        lost.append(f"the index promises {stats.message_count} messages, "
                    f"the chunks hold {len(messages)}")
    data_crc = _data_crc_problem(f, footer, size)
    if data_crc and not skipped:
        lost.append(f"{data_crc} although every chunk's CRC holds: damage outside the "
                    "messages (schemas, message indexes or the metadata record)")
    problem = None
    if lost:
        problem = (f"{path.name}: {skipped} damaged chunk(s) skipped, {skipped_msgs} messages "
                   f"lost; read {len(messages)}. " + "; ".join(lost))
    topics = {cid: ch.topic for cid, ch in channels.items()}
    return StreamResult(schemas, channels, topics, messages, True, problem, skipped,
                        skipped_msgs, crc_checked, tuple(ranges),
                        metadata_at(f, metadata_indexes), footer.summary_crc != 0)


def _sort_records(records, messages: list, channels: dict, schemas: dict) -> bool:
    """Messages, channels and schemas of `records` into their containers (the first record of
    an id wins); True when a Footer was among them."""
    footer = False
    for r in records:
        if isinstance(r, Message):
            messages.append(r)
        elif isinstance(r, Channel):
            channels.setdefault(r.id, r)
        elif isinstance(r, Schema):
            schemas.setdefault(r.id, r)
        elif isinstance(r, Footer):
            footer = True
    return footer


def _chunk_at(f: BinaryIO, ci: ChunkIndex) -> Chunk:
    f.seek(ci.chunk_start_offset)
    raw = f.read(ci.chunk_length)
    record = next(iter(StreamReader(BytesIO(raw), skip_magic=True, emit_chunks=True).records))
    if not isinstance(record, Chunk):
        raise McapError(f"the index points at a {type(record).__name__}, not a chunk")
    return record


def _indexed_count(f: BinaryIO, ci: ChunkIndex) -> int | None:
    """Messages in a chunk as its message index records say (None if they are damaged)."""
    f.seek(ci.chunk_start_offset + ci.chunk_length)
    raw = f.read(ci.message_index_length)
    try:
        return sum(len(r.records) for r in records_in(raw) if isinstance(r, MessageIndex))
    except DAMAGED_RECORD_ERRORS:
        return None


def _data_crc_problem(f: BinaryIO, footer: Footer, size: int) -> str | None:
    """Say how the data section CRC fails (None: it holds or the file has none)."""
    end = (footer.summary_start or size - FOOTER_LENGTH) - DATA_END_LENGTH
    if end < len(MCAP_MAGIC):
        return "no data end record"
    f.seek(end)
    try:
        record = next(iter(StreamReader(BytesIO(f.read(DATA_END_LENGTH)),
                                        skip_magic=True).records))
    except DAMAGED_RECORD_ERRORS:
        return "the data end record is damaged"
    if not isinstance(record, DataEnd):
        return "no data end record before the summary"
    if record.data_section_crc == 0:
        return None
    f.seek(0)
    crc, left = 0, end
    while left:
        block = f.read(min(CRC_BLOCK, left))
        if not block:
            break
        crc, left = zlib.crc32(block, crc), left - len(block)
    return None if crc == record.data_section_crc else "the data section CRC fails"


# ------------------------------------------------------------------ front to back
def _read_stream(f: BinaryIO, path: Path, size: int) -> StreamResult:
    """Every whole record (and sound chunk) before the first record that is not whole."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[tuple[str, dict[str, str]]] = []
    complete, problem = False, None
    skipped = skipped_msgs = 0
    bad_chunks: list[str] = []
    ranges: list[tuple[int, int]] = []
    crc_checked = chunked = in_bad_chunk = data_end = False
    good_end = len(MCAP_MAGIC)
    try:
        for record in StreamReader(f, emit_chunks=True).records:
            start, good_end = good_end, f.tell()
            if isinstance(record, DataEnd):    # every message is before it
                data_end = True
                continue
            if isinstance(record, Header):     # our final writer's file: chunked
                chunked |= record.library == FINAL_LIBRARY
                continue
            if isinstance(record, Metadata):
                metadata.append((record.name, dict(record.metadata)))
                continue
            if isinstance(record, MessageIndex):
                if in_bad_chunk:        # the index after a skipped chunk counts its messages
                    skipped_msgs += len(record.records)
                continue
            if isinstance(record, Chunk):
                chunked, in_bad_chunk = True, False
                crc_checked |= record.uncompressed_crc != 0
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except DAMAGED_RECORD_ERRORS as err:
                    skipped, in_bad_chunk = skipped + 1, True
                    ranges.append((record.message_start_time, record.message_end_time))
                    bad_chunks.append(f"chunk at offset {start} (log time "
                                      f"{record.message_start_time}.."
                                      f"{record.message_end_time} ns) skipped: "
                                      f"{_err_text(err)}")
                    continue
            else:
                inner = [record]
            complete |= _sort_records(inner, messages, channels, schemas)
    except DAMAGED_RECORD_ERRORS as err:
        if data_end:
            complete, problem = True, (f"{path.name}: its index (summary section) is damaged "
                                       f"({_err_text(err)}); read record by record instead")
        else:
            problem = _damage(path, err, complete, good_end, size, len(messages), chunked)
    if not complete and problem is None:
        problem = _damage(path, None, complete, size, size, len(messages), chunked)
    if bad_chunks:
        problem = "; ".join(filter(None, [f"{path.name}: {skipped} damaged chunk(s) skipped, "
                                          f"{skipped_msgs} messages lost",
                                          *bad_chunks, problem]))
    topics = {cid: ch.topic for cid, ch in channels.items()}
    return StreamResult(schemas, channels, topics, messages, complete, problem, skipped,
                        skipped_msgs, crc_checked, tuple(ranges), tuple(metadata))


def _err_text(err: Exception) -> str:
    return f"{type(err).__name__}: {err}" if str(err) else type(err).__name__


def _damage(path: Path, err: Exception | None, complete: bool, good_end: int, size: int,
            n_messages: int, chunked: bool) -> str | None:
    """Say what a read that stopped at `err` lost (None: nothing of the bag was lost)."""
    if complete:
        return None     # bytes after the footer: ignored, as every MCAP reader does
    if good_end >= size or err is None:
        if chunked:     # a finished (chunked) file cut at a record boundary
            return (f"{path.name} ends after {n_messages} messages at a record boundary, "
                    "without index or footer: the file was cut short; what followed is lost")
        return (f"{path.name} stops after {n_messages} messages without an index or footer: "
                "the recorder was killed before close()")
    if chunked:
        return (f"{path.name} was cut short at byte {size}: {n_messages} messages in whole "
                f"chunks before the cut are kept; the {size - good_end} bytes from offset "
                f"{good_end} are not a whole record ({_err_text(err)}) and are lost, with "
                "everything the file held after them")
    return (f"{path.name}: {n_messages} whole messages, then {size - good_end} bytes from "
            f"offset {good_end} that are not a whole record ({_err_text(err)}): "
            "killed mid-write or cut short")
