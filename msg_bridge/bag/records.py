"""MCAP records in byte ranges: what a damaged record raises, whole records, Metadata records."""
from __future__ import annotations

import struct
from collections.abc import Iterator
from io import BytesIO
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.records import McapRecord, Metadata, MetadataIndex
from mcap.stream_reader import StreamReader
from zstandard import ZstdError

# What mcap's StreamReader raises on a record that is cut or damaged: EndOfFile,
# RecordLengthLimitExceeded, UnsupportedCompressionError (McapError); CRCValidationError and
# UnicodeDecodeError (ValueError); struct.error on a short field; lz4's RuntimeError and
# zstandard's ZstdError on a damaged compressed chunk.
DAMAGED_RECORD_ERRORS = (McapError, ValueError, struct.error, RuntimeError, ZstdError)


def records_in(raw: bytes) -> Iterator[McapRecord]:
    """The records of a byte range holding whole records only (no magic, no footer)."""
    stream = BytesIO(raw)
    records = StreamReader(stream, skip_magic=True).records
    while stream.tell() < len(raw):
        yield next(records)


def metadata_at(f: BinaryIO, indexes: list[MetadataIndex]) -> tuple:
    """(name, data) of the Metadata records a summary points at, in file order (a damaged
    one is left out: the data section CRC says so)."""
    out = []
    for mi in sorted(indexes, key=lambda m: m.offset):
        f.seek(mi.offset)
        try:
            record = next(records_in(f.read(mi.length)), None)
        except DAMAGED_RECORD_ERRORS:
            continue
        if isinstance(record, Metadata):
            out.append((record.name, dict(record.metadata)))
    return tuple(out)
