"""A recorder's journal (an unchunked MCAP: recorder.py) read as a stream of messages, for
finalising a bag without holding it: memory stays one record (plus the final writer's one
chunk), whatever the bag's size (docs/faults.md has the measured peak)."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader

from ..errors import BagError
from .records import DAMAGED_RECORD_ERRORS


def journal_messages(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log time ns, raw CDR) of every message of the journal at `path`, in file order;
    BagError naming the damage if a record does not parse or the file ends without its
    footer (the caller's bag is then not swapped in: the journal stays)."""
    topics: dict[int, str] = {}
    complete = False
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Message):
                    topic = topics.get(record.channel_id)
                    if topic is None:
                        raise BagError(f"journal {path}: a message of unknown channel "
                                       f"{record.channel_id}")
                    yield topic, record.log_time, record.data
                elif isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Footer):
                    complete = True
    except DAMAGED_RECORD_ERRORS as err:
        raise BagError(f"journal {path} is damaged: {err}") from None
    except OSError as err:
        if isinstance(err, BagError):
            raise
        raise BagError(f"cannot read the journal {path}: {err}") from err
    if not complete:
        raise BagError(f"journal {path} is damaged: it ends before its footer")
